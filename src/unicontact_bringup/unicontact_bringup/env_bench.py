"""`unicontact bench env [--calls N] [--json OUT]`: warm start of `ros_ws/env`.

The timing half of tests/test_env.py's former timed test (issue #23: a 5 s assertion
failed on a loaded fresh clone): after one call that brings the environment up to date,
N calls of `ros_ws/env python -c "import rclpy, torch, pinocchio, coal, proxsuite,
open3d, unicontact_msgs.srv"` from / are timed (wall clock, process start to exit).
p50_ms / p95_ms: those times; "reinstalled": calls whose stderr shows a venv update or
a workspace build (must be 0; the test keeps asserting that part).
"""

from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path

import numpy as np

IMPORTS = "import rclpy, torch, pinocchio, coal, proxsuite, open3d, unicontact_msgs.srv"


def add_arguments(parser) -> None:
    parser.add_argument("--calls", type=int, default=5, help="warm calls timed (default 5)")


def env_script() -> Path:
    root = os.environ.get("UNICONTACT_REPO")
    path = Path(root) / "ros_ws" / "env" if root else \
        Path(__file__).resolve().parents[3] / "ros_ws" / "env"
    if not path.is_file():
        raise FileNotFoundError(f"ros_ws/env not found at {path}")
    return path


def _call(env: Path, *cmd: str) -> tuple[subprocess.CompletedProcess, float]:
    start = time.monotonic()
    done = subprocess.run([str(env), *cmd], cwd="/", capture_output=True, text=True,
                          timeout=900, env={k: v for k, v in os.environ.items()
                                            if k != "VIRTUAL_ENV"})
    return done, time.monotonic() - start


def run(args) -> dict:
    env = env_script()
    _call(env, "true")  # up to date, whatever the state
    seconds, reinstalled, failed = [], 0, 0
    for _ in range(max(1, args.calls)):
        done, s = _call(env, "python", "-c", IMPORTS)
        seconds.append(s)
        failed += done.returncode != 0
        reinstalled += "creating/updating" in done.stderr or "building" in done.stderr
    ms = np.asarray(seconds) * 1e3
    figures = {"p50_ms": float(np.percentile(ms, 50)), "p95_ms": float(np.percentile(ms, 95)),
               "calls": len(seconds), "reinstalled": int(reinstalled), "failed": int(failed)}
    figures["lines"] = [f"ros_ws/env warm start ({IMPORTS.split(' ', 1)[1]}): "
                        f"{len(seconds)} calls, {reinstalled} reinstalled, {failed} failed"]
    return figures
