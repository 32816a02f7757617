"""`ros_ws/env` (interfaces.md §1): idempotent, reinstalls nothing when nothing changed,
exit status of CMD. How fast a warm start is, is a benchmark (`unicontact bench env`), not
an assertion: it depends on the machine's load (issue #23)."""

import os
import subprocess
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
ENV = REPO / "ros_ws" / "env"


def _run(*cmd: str, cwd: str = "/") -> tuple[subprocess.CompletedProcess, float]:
    start = time.monotonic()
    done = subprocess.run([str(ENV), *cmd], cwd=cwd, capture_output=True, text=True, timeout=600,
                          env={k: v for k, v in os.environ.items() if k != "VIRTUAL_ENV"})
    return done, time.monotonic() - start


def test_second_call_reinstalls_nothing():
    _run("true")  # bring the environment up to date, whatever the state
    done, seconds = _run("python", "-c",
                         "import rclpy, torch, pinocchio, coal, proxsuite, open3d, unicontact_msgs.srv")
    assert done.returncode == 0, done.stderr
    assert "creating/updating" not in done.stderr and "building" not in done.stderr, done.stderr
    print(f"\nwarm start {seconds:.1f} s (benchmark: unicontact bench env)")


def test_exit_status_and_any_working_directory(tmp_path):
    done, _ = _run("python", "-c", "import sys, os; print(os.getcwd()); sys.exit(7)", cwd=str(tmp_path))
    assert done.returncode == 7
    assert done.stdout.strip() == str(tmp_path)


def test_unicontact_help_lists_commands():
    done, _ = _run("unicontact", "--help")
    assert done.returncode == 0, done.stderr
    for command in ("robots", "bench"):
        assert command in done.stdout
