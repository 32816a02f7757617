"""Start the planner nodes with config/planner.yaml (robot use; tests start the
executables with unicontact_bringup.graph). `mode:=in_process` runs only synthesis_node
with the pipeline inside it; the default `distributed` also starts inference_node,
refinement_node and ik_node, which synthesis_node calls. `namespace:=/robot2` puts every
node and its (relative) service names under /robot2."""

from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import LaunchConfigurationEquals
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description() -> LaunchDescription:
    params = str(Path(get_package_share_directory("unicontact_bringup")) / "config" / "planner.yaml")
    mode = LaunchConfiguration("mode")
    namespace = LaunchConfiguration("namespace")
    distributed = LaunchConfigurationEquals("mode", "distributed")
    stages = [Node(package="unicontact_planner", executable=name, name=name,
                   namespace=namespace, output="screen", parameters=[params],
                   condition=distributed)
              for name in ("inference_node", "refinement_node", "ik_node")]
    return LaunchDescription([
        DeclareLaunchArgument("namespace", default_value="",
                              description="namespace of the nodes (empty: the root one)"),
        DeclareLaunchArgument("mode", default_value="distributed",
                              choices=["distributed", "in_process"]),
        Node(package="unicontact_planner", executable="synthesis_node", name="synthesis_node",
             namespace=namespace, output="screen", parameters=[params, {"mode": mode}]),
        *stages,
    ])
