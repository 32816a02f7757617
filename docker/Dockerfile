# UniContact node graph for the MOVO's computer. Build from the repository root:
#   docker build -f docker/Dockerfile -t unicontact:jazzy .
# ROS 2 comes from the official image (apt); the rest matches ros_ws/requirements.txt.
FROM ros:jazzy-ros-base

RUN apt-get update && apt-get install -y --no-install-recommends \
        python3-venv python3-pip libusb-1.0-0 \
        ros-jazzy-sensor-msgs-py ros-jazzy-common-interfaces \
    && rm -rf /var/lib/apt/lists/*

# A venv over the system site-packages, so apt's rclpy stays visible.
COPY docker/requirements-robot.txt /tmp/requirements-robot.txt
RUN python3 -m venv --system-site-packages /opt/unicontact-venv \
    && /opt/unicontact-venv/bin/pip install --no-cache-dir \
         --extra-index-url https://download.pytorch.org/whl/cpu -r /tmp/requirements-robot.txt

WORKDIR /ws
COPY src/ src/
RUN . /opt/ros/jazzy/setup.sh && . /opt/unicontact-venv/bin/activate \
    && colcon build --base-paths src --cmake-args -DBUILD_TESTING=OFF

COPY docker/entrypoint.sh /entrypoint.sh
ENTRYPOINT ["/entrypoint.sh"]
CMD ["ros2", "launch", "unicontact_bringup", "movo.launch.py"]
