"""Two processes exchange SynthesizeContacts and ExecuteContacts over Fast DDS.

Every field of every message is filled with distinct values; both directions are checked
field by field (message equality after CDR serialization through the middleware). The
peer ends the goal once this client reports every feedback received (an event, no sleep).
"""

import signal
import subprocess
import sys
from pathlib import Path

import pytest

rclpy = pytest.importorskip("rclpy")
from rclpy.action import ActionClient  # noqa: E402
from std_msgs.msg import UInt32  # noqa: E402

from helpers.ros_messages import count_leaf_fields, filled  # noqa: E402
from unicontact_msgs.action import ExecuteContacts  # noqa: E402
from unicontact_msgs.srv import SynthesizeContacts  # noqa: E402

PEER = Path(__file__).with_name("echo_peer.py")
REQUEST_SEED, RESPONSE_SEED, GOAL_SEED, FEEDBACK_SEED, RESULT_SEED = 1, 2, 3, 10, 5


def _wait(node, future, timeout_s: float):
    rclpy.spin_until_future_complete(node, future, timeout_sec=timeout_s)
    assert future.done(), f"no answer within {timeout_s} s"
    return future.result()


@pytest.fixture(scope="module")
def peer_node():
    peer = subprocess.Popen([sys.executable, str(PEER)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    rclpy.init()
    node = rclpy.create_node("roundtrip_client")
    yield node
    node.destroy_node()
    rclpy.try_shutdown()
    peer.send_signal(signal.SIGINT)
    try:
        peer.wait(timeout=5)
    except subprocess.TimeoutExpired:
        peer.kill()


def test_synthesize_contacts_round_trip(peer_node):
    client = peer_node.create_client(SynthesizeContacts, "/roundtrip/synthesize_contacts")
    assert client.wait_for_service(timeout_sec=20.0), "peer service did not appear"
    request = filled(SynthesizeContacts.Request, REQUEST_SEED)
    assert count_leaf_fields(request) > 30  # the fill reached the nested cloud and wrench
    response = _wait(peer_node, client.call_async(request), 30.0)
    assert response.failed_stage == "request-intact"
    expected = filled(SynthesizeContacts.Response, RESPONSE_SEED)
    expected.failed_stage = "request-intact"
    assert response == expected
    assert len(response.solution.contacts) == 3 and response.solution.contacts[2].link


def test_execute_contacts_goal_feedback_result(peer_node):
    client = ActionClient(peer_node, ExecuteContacts, "/roundtrip/execute_contacts")
    assert client.wait_for_server(timeout_sec=20.0), "peer action server did not appear"
    seen = peer_node.create_publisher(UInt32, "/roundtrip/feedback_seen", 10)
    feedback = []

    def report():  # again and again: the peer may match this publisher late
        seen.publish(UInt32(data=len(feedback)))  # it succeeds once it has them all

    timer = peer_node.create_timer(0.1, report)
    goal_future = client.send_goal_async(filled(ExecuteContacts.Goal, GOAL_SEED),
                                         feedback_callback=lambda m: feedback.append(m.feedback))
    goal_handle = _wait(peer_node, goal_future, 30.0)
    assert goal_handle.accepted
    result = _wait(peer_node, goal_handle.get_result_async(), 90.0).result
    peer_node.destroy_timer(timer)
    assert result.failed_phase == "goal-intact"
    expected = filled(ExecuteContacts.Result, RESULT_SEED)
    expected.failed_phase = "goal-intact"
    assert result == expected
    assert feedback == [filled(ExecuteContacts.Feedback, FEEDBACK_SEED + i) for i in range(3)]
