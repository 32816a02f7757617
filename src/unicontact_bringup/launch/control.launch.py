"""MOVO control: joint_command_node (+ sim_arm_driver with sim:=true), params from
config/control.yaml; `namespace:=/robot2` puts both nodes and their (relative) names under
/robot2. Thin on purpose; the tests start the executables directly."""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    params = os.path.join(get_package_share_directory("unicontact_bringup"), "config",
                          "control.yaml")
    namespace = LaunchConfiguration("namespace")
    return LaunchDescription([
        DeclareLaunchArgument("namespace", default_value="",
                              description="namespace of the nodes (empty: the root one)"),
        DeclareLaunchArgument("sim", default_value="false",
                              description="start sim_arm_driver instead of the real arms"),
        Node(package="unicontact_control", executable="sim_arm_driver", name="sim_arm_driver",
             namespace=namespace, parameters=[params], output="screen",
             condition=IfCondition(LaunchConfiguration("sim"))),
        Node(package="unicontact_control", executable="joint_command_node",
             name="joint_command_node", namespace=namespace, parameters=[params],
             output="screen"),
    ])
