from setuptools import find_packages, setup

package_name = "unicontact_perception"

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
    description="Object extraction, contact-aware segmentation, feasible region sets.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "segmentation_node = unicontact_perception.nodes.segmentation_node:main",
        ],
    },
)
