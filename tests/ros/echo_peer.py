"""A separate-process peer for the DDS round-trip test (tests/ros/test_dds_roundtrip.py).

Serves SynthesizeContacts and ExecuteContacts under /roundtrip/. It checks that what
arrived equals the deterministically filled message the client sent (every field), and
answers with filled messages of its own, so the client can check the way back.
A client drops feedback that arrives after the result, so the goal succeeds only once
the client says (on /roundtrip/feedback_seen) it has every feedback: an event, not a
sleep (issue #23); after a generous timeout it succeeds anyway and the test fails.
"""

import sys
import threading
from pathlib import Path

import rclpy
from rclpy.action import ActionServer
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import UInt32

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from helpers.ros_messages import filled  # noqa: E402
from unicontact_msgs.action import ExecuteContacts  # noqa: E402
from unicontact_msgs.srv import SynthesizeContacts  # noqa: E402

REQUEST_SEED, RESPONSE_SEED, GOAL_SEED, FEEDBACK_SEED, RESULT_SEED = 1, 2, 3, 10, 5
NUM_FEEDBACK = 3
CONFIRM_TIMEOUT_S = 60.0


class EchoPeer(Node):
    def __init__(self) -> None:
        super().__init__("roundtrip_peer")
        self.create_service(SynthesizeContacts, "/roundtrip/synthesize_contacts", self.on_request)
        group = ReentrantCallbackGroup()
        self._action = ActionServer(self, ExecuteContacts, "/roundtrip/execute_contacts",
                                    self.on_goal, callback_group=group)
        self._seen = threading.Condition()
        self._seen_count = 0
        self.create_subscription(UInt32, "/roundtrip/feedback_seen", self.on_seen, 10,
                                 callback_group=group)
        self.get_logger().info("ready")

    def on_seen(self, msg):
        with self._seen:
            self._seen_count = max(self._seen_count, int(msg.data))
            self._seen.notify_all()

    def on_request(self, request, response):
        expected = filled(SynthesizeContacts.Request, REQUEST_SEED)
        answer = filled(SynthesizeContacts.Response, RESPONSE_SEED)
        answer.failed_stage = "request-intact" if request == expected else "request-corrupted"
        return answer

    def on_goal(self, goal_handle):
        intact = goal_handle.request == filled(ExecuteContacts.Goal, GOAL_SEED)
        for i in range(NUM_FEEDBACK):
            goal_handle.publish_feedback(filled(ExecuteContacts.Feedback, FEEDBACK_SEED + i))
        with self._seen:  # until the client has every feedback (module doc)
            self._seen.wait_for(lambda: self._seen_count >= NUM_FEEDBACK, CONFIRM_TIMEOUT_S)
        goal_handle.succeed()
        result = filled(ExecuteContacts.Result, RESULT_SEED)
        result.failed_phase = "goal-intact" if intact else "goal-corrupted"
        return result


def main() -> None:
    rclpy.init()
    node = EchoPeer()
    try:
        executor = MultiThreadedExecutor(num_threads=4)
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
