"""Session-wide test settings.

ROS traffic of the tests stays on this machine and on a private domain, so parallel runs
and a robot on the same network never see each other. Set before anything imports rclpy;
node processes started by the tests inherit it.
"""

import os
import sys
from pathlib import Path

os.environ.setdefault("ROS_DOMAIN_ID", str(10 + os.getpid() % 80))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")

# tests/helpers is importable as `helpers` from every test module.
sys.path.insert(0, str(Path(__file__).resolve().parent))
