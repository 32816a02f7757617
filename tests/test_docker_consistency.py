"""The robot image installs the same versions as ros_ws/env."""

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _pins(path: Path) -> dict[str, str]:
    pins = {}
    for line in path.read_text().splitlines():
        match = re.match(r"^([A-Za-z0-9_.\-]+)(\[[^\]]*\])?==([^\s#]+)", line.strip())
        if match:
            pins[match.group(1).lower()] = match.group(3)
    return pins


def test_robot_requirements_match_environment_pins():
    env_pins = _pins(REPO / "ros_ws" / "requirements.txt")
    robot_pins = _pins(REPO / "docker" / "requirements-robot.txt")
    assert robot_pins, "no pins found in docker/requirements-robot.txt"
    for name, version in robot_pins.items():
        assert env_pins.get(name) == version, f"{name}: docker {version} vs ros_ws {env_pins.get(name)}"


def test_dockerfile_builds_from_official_jazzy_image():
    text = (REPO / "docker" / "Dockerfile").read_text()
    assert re.search(r"^FROM ros:jazzy-ros-base\b", text, re.M)
