from setuptools import find_packages, setup

package_name = "unicontact_planner"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={package_name: ["robots/data/*", "robots/data/*/*", "learning/weights/*"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        # `unicontact` on PATH as well as under lib/<package> (where `ros2 run` looks).
        ("bin", ["scripts/unicontact"]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="UniContact developers",
    maintainer_email="dev@unicontact.dev",
    description="Contact selection, refinement, collision-free IK and the synthesis pipeline.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "unicontact = unicontact_planner.cli:main",
            "inference_node = unicontact_planner.nodes.inference_node:main",
            "refinement_node = unicontact_planner.nodes.refinement_node:main",
            "ik_node = unicontact_planner.nodes.ik_node:main",
            "synthesis_node = unicontact_planner.nodes.synthesis_node:main",
        ],
    },
)
