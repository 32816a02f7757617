#!/usr/bin/env bash
set -e
source /opt/ros/jazzy/setup.bash
source /opt/unicontact-venv/bin/activate
source /ws/install/setup.bash
exec "$@"
