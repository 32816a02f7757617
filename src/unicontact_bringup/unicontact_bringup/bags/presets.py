"""Named table-top scenes for `unicontact bags generate --preset NAME`, the fixtures and the
demo bag.

The Kinect sees one side of an object; the planner must make contacts on what it sees. A
ball (r = 3 cm) can be pinched at its silhouette by two KG-3 fingers, so `ball_lift`
asks for K = 2 and a 0.1 kg lift. A box shows only faces whose inward normals point away
from the camera, so a lift of a box seen from one side has no feasible force set; the box
preset asks for a push away from the robot instead. Objects stand where MOVO's right arm
reaches with the torso down (x 0.72 m, y -0.22 m, table top 0.72 m); a distractor stands on
the left. The head tilts down 0.6 rad so the table fills the view. Each task allows 6
synthesis attempts (seeds 0..5; ball_lift, which executes, 20): the pipeline is
stochastic and some seeds fail on these partial views (in-process trials: about half of
the seeds of ball_lift without the scene, all of ball_lift_sd at 0.2 kg). ball_lift plans
with the scene (plan_with_scene: the table and clutter go with the request), so its plans
keep the hand clear of the table the controller checks against: 6 of seeds 0..19 give
a plan then, each one the controller executes (docs/benchmarks.md); without the scene its
plans put the idle finger up to 2.5 cm into the table.
"""

from __future__ import annotations

from unicontact_perception import kinect_model as km

from .scene_bag import SceneBagSpec, TaskRequest

BALL_RADIUS = (0.03,)  # [m]
# [N] hold 0.1 kg against gravity: the squeeze this needs stays inside the joint command
# node's max_squeeze_offset (0.3 rad) for the solutions seen on these scenes
LIFT_100G = (0.0, 0.0, 0.1 * 9.80665, 0.0, 0.0, 0.0)
# [N] most a KG-3 fingertip presses in a plan joint_command_node executes: its squeeze
# limit (max_squeeze_offset 0.3 rad at finger_stiffness 2 N m/rad: 0.6 N m on the coupled
# finger DOF) shared by two fingertips ~7 cm from the finger joints is ~4 N each
KG3_PRESS = 3.0
PUSH_1N = (1.0, 0.0, 0.0, 0.0, 0.0, 0.0)             # [N] push along +x (away from MOVO)
TARGET_XY = (0.72, -0.22)
SD_BALL_RADIUS, SD_TARGET_XY = (0.025,), (0.78, -0.30)


def _spec(target: km.SceneItem, distractor: km.SceneItem, task: TaskRequest,
          **kwargs) -> SceneBagSpec:
    scene = km.TableScene(items=(target, distractor))
    return SceneBagSpec(scene=scene, tasks=((0.3, task),), **kwargs)


def _target_point(item: km.SceneItem) -> tuple[float, float, float]:
    return (*item.xy, round(0.72 + item.half_height(), 4))


def ball_lift(**kwargs) -> SceneBagSpec:
    """QHD, one frame; a 3 cm ball, a cylinder on the left; lift 0.1 kg with 2 fingers."""
    target = km.SceneItem("sphere", BALL_RADIUS, TARGET_XY, rgb=(220, 90, 30))
    other = km.SceneItem("cylinder", (0.04, 0.15), (0.95, 0.25), rgb=(40, 80, 200))
    task = TaskRequest(id="ball_lift", robot="movo_right", contacts=2, wrench=LIFT_100G,
                       target_point=_target_point(target), execute=True,
                       attempts=20, max_normal_force=KG3_PRESS, plan_with_scene=True)
    kwargs.setdefault("frames", 1)
    return _spec(target, other, task, **kwargs)


def ball_lift_sd(**kwargs) -> SceneBagSpec:
    """SD (IR optical frame), one frame; a 2.5 cm ball a little further right, a box on
    the left; plan only."""
    target = km.SceneItem("sphere", SD_BALL_RADIUS, SD_TARGET_XY, rgb=(220, 90, 30))
    other = km.SceneItem("box", (0.12, 0.08, 0.10), (0.95, 0.25), yaw=0.4, rgb=(200, 180, 40))
    # Plan only: solutions here can need large squeeze forces (up to ~8 N at 0.2 kg) that
    # the joint command node refuses (max_squeeze_offset); ball_lift covers execution.
    task = TaskRequest(id="ball_lift_sd", robot="movo_right", contacts=2, wrench=LIFT_100G,
                       target_point=_target_point(target), execute=False,
                       attempts=6)
    kwargs.setdefault("resolution", "sd")
    kwargs.setdefault("frames", 1)
    return _spec(target, other, task, **kwargs)


def box_push(**kwargs) -> SceneBagSpec:
    """QHD, one frame; a 10 cm box; push it away with 1 N (front face contacts)."""
    target = km.SceneItem("box", (0.10, 0.10, 0.12), TARGET_XY, rgb=(200, 60, 40))
    other = km.SceneItem("cylinder", (0.04, 0.15), (0.95, 0.25), rgb=(40, 80, 200))
    task = TaskRequest(id="box_push", robot="movo_right", contacts=2, wrench=PUSH_1N,
                       target_point=_target_point(target), execute=False,
                       attempts=6)
    kwargs.setdefault("frames", 1)
    return _spec(target, other, task, **kwargs)


PRESETS = {"ball_lift": ball_lift, "ball_lift_sd": ball_lift_sd, "box_push": box_push}
