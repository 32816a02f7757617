# On the MOVO's computer: docker compose -f docker/compose.yaml up
services:
  unicontact:
    image: unicontact:jazzy
    build:
      context: ..
      dockerfile: docker/Dockerfile
    network_mode: host      # DDS discovery with the robot's other ROS 2 processes
    ipc: host               # Fast DDS shared-memory transport
    environment:
      - ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-0}
      - RMW_IMPLEMENTATION=rmw_fastrtps_cpp
    command: ["ros2", "launch", "unicontact_bringup", "movo.launch.py"]
    restart: unless-stopped
