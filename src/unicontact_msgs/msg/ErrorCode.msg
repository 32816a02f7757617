# Signed result codes, MoveIt style: 1 = success, negative = a named failure.
# The Python core maps its exceptions to these once (unicontact_perception/errors.py).
int32 SUCCESS = 1
int32 INVALID_INPUT = -1
int32 INFEASIBLE_WRENCH = -2
int32 NO_IK_SOLUTION = -3
int32 OPTIMIZATION_FAILED = -4
int32 TIMED_OUT = -5
int32 UNKNOWN_ROBOT = -6
int32 SENSOR_STALE = -7
int32 ROBOT_STATE_STALE = -8
int32 LIMIT_VIOLATION = -9
int32 START_STATE_MISMATCH = -10
int32 TRACKING_ERROR = -11
int32 PREEMPTED = -12
int32 CANCELED = -13
int32 STOPPED = -14
int32 OBJECT_NOT_FOUND = -15
int32 WRONG_FRAME = -16
int32 SERVICE_UNAVAILABLE = -17
int32 BUSY = -18              # the request queue is full; retry later (message: when)
int32 SCENE_COLLISION = -19   # a planned approach / retreat passes through the scene
int32 INTERNAL_ERROR = -99

int32 val
