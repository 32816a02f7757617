from setuptools import find_packages, setup

package_name = "unicontact_control"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="UniContact developers",
    maintainer_email="dev@unicontact.dev",
    description="Safe dual-arm joint commands for Kinova MOVO.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "joint_command_node = unicontact_control.nodes.joint_command_node:main",
            "sim_arm_driver = unicontact_control.nodes.sim_arm_driver:main",
        ],
    },
)
