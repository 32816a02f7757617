"""The whole UniContact graph: perception, planner and control launch files, included with
one namespace. `namespace:=/robot2` (default: the root namespace, the names of
interfaces.md §3), `mode:=distributed|in_process` (planner), `sim:=true` (control: the
simulated arms)."""

from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, IncludeLaunchDescription
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import LaunchConfiguration


def generate_launch_description() -> LaunchDescription:
    launch_dir = Path(get_package_share_directory("unicontact_bringup")) / "launch"

    def include(name: str, *forwarded: str) -> IncludeLaunchDescription:
        return IncludeLaunchDescription(
            PythonLaunchDescriptionSource(str(launch_dir / name)),
            launch_arguments={arg: LaunchConfiguration(arg) for arg in forwarded}.items())

    return LaunchDescription([
        DeclareLaunchArgument("namespace", default_value="",
                              description="namespace of every node (empty: the root one)"),
        DeclareLaunchArgument("mode", default_value="distributed",
                              choices=["distributed", "in_process"]),
        DeclareLaunchArgument("sim", default_value="false",
                              description="start sim_arm_driver instead of the real arms"),
        include("perception.launch.py", "namespace"),
        include("planner.launch.py", "namespace", "mode"),
        include("control.launch.py", "namespace", "sim"),
    ])
