"""A separate-process peer for the DDS round-trip test (tests/ros/test_dds_roundtrip.py).

Serves SynthesizeContacts and ExecuteContacts under /roundtrip/. It checks that what
arrived equals the deterministically filled message the client sent (every field), and
answers with filled messages of its own, so the client can check the way back.
"""

import sys
import time
from pathlib import Path

import rclpy
from rclpy.action import ActionServer
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from helpers.ros_messages import filled  # noqa: E402
from unicontact_msgs.action import ExecuteContacts  # noqa: E402
from unicontact_msgs.srv import SynthesizeContacts  # noqa: E402

REQUEST_SEED, RESPONSE_SEED, GOAL_SEED, FEEDBACK_SEED, RESULT_SEED = 1, 2, 3, 10, 5
NUM_FEEDBACK = 3


class EchoPeer(Node):
    def __init__(self) -> None:
        super().__init__("roundtrip_peer")
        self.create_service(SynthesizeContacts, "/roundtrip/synthesize_contacts", self.on_request)
        self._action = ActionServer(self, ExecuteContacts, "/roundtrip/execute_contacts", self.on_goal)
        self.get_logger().info("ready")

    def on_request(self, request, response):
        expected = filled(SynthesizeContacts.Request, REQUEST_SEED)
        answer = filled(SynthesizeContacts.Response, RESPONSE_SEED)
        answer.failed_stage = "request-intact" if request == expected else "request-corrupted"
        return answer

    def on_goal(self, goal_handle):
        intact = goal_handle.request == filled(ExecuteContacts.Goal, GOAL_SEED)
        for i in range(NUM_FEEDBACK):
            goal_handle.publish_feedback(filled(ExecuteContacts.Feedback, FEEDBACK_SEED + i))
            time.sleep(0.05)
        # A client drops feedback that arrives after the result: let the last one land first.
        time.sleep(0.3)
        goal_handle.succeed()
        result = filled(ExecuteContacts.Result, RESULT_SEED)
        result.failed_phase = "goal-intact" if intact else "goal-corrupted"
        return result


def main() -> None:
    rclpy.init()
    node = EchoPeer()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
