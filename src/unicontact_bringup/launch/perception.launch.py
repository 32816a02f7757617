"""Start segmentation_node with config/perception.yaml (robot use; tests start the
executable directly). `cloud_topic:=...` overrides the Kinect topic; `namespace:=/robot2`
puts the node and its (relative) topic and service names under /robot2."""

from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description() -> LaunchDescription:
    params = Path(get_package_share_directory("unicontact_bringup")) / "config" / "perception.yaml"
    cloud_topic = LaunchConfiguration("cloud_topic")
    return LaunchDescription([
        DeclareLaunchArgument("namespace", default_value="",
                              description="namespace of the node (empty: the root one)"),
        DeclareLaunchArgument("cloud_topic", default_value="movo_camera/point_cloud/points",
                              description="Kinect PointCloud2 topic (relative: in the namespace)"),
        Node(package="unicontact_perception", executable="segmentation_node",
             name="segmentation_node", namespace=LaunchConfiguration("namespace"),
             output="screen", parameters=[str(params), {"cloud_topic": cloud_topic}]),
    ])
