"""The Python error hierarchy and the ROS ErrorCode message name the same codes."""

import re
from pathlib import Path

import pytest

from unicontact_perception import errors

MSG = Path(__file__).resolve().parents[1] / "src" / "unicontact_msgs" / "msg" / "ErrorCode.msg"


def test_error_code_msg_matches_python_table():
    constants = dict(re.findall(r"^int32 ([A-Z_]+) = (-?\d+)", MSG.read_text(), re.M))
    assert {k: int(v) for k, v in constants.items()} == errors.ERROR_CODES
    assert errors.ERROR_CODES["SUCCESS"] == 1
    assert all(v < 0 for k, v in errors.ERROR_CODES.items() if k != "SUCCESS")


def test_generated_message_carries_the_constants():
    msg = pytest.importorskip("unicontact_msgs.msg")
    for name, value in errors.ERROR_CODES.items():
        assert getattr(msg.ErrorCode, name) == value


def test_every_exception_maps_to_a_known_status():
    for cls in vars(errors).values():
        if isinstance(cls, type) and issubclass(cls, errors.UniContactError):
            exc = cls("boom", detail=1)
            assert exc.status in errors.ERROR_CODES and exc.code == errors.ERROR_CODES[exc.status]
            assert errors.status_of(exc) == exc.status and exc.details == {"detail": 1}
    assert errors.status_of(RuntimeError("x")) == "INTERNAL_ERROR"
