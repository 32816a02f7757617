import os
from glob import glob

from setuptools import find_packages, setup

package_name = "unicontact_bringup"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
        ("share/" + package_name + "/launch", glob("launch/*.py")),
        # Bundled bags (the demo's): share/unicontact_bringup/bags/<name>/{metadata.yaml,*.mcap}
        *[("share/" + package_name + "/" + d, [f for f in glob(d + "/*") if os.path.isfile(f)])
          for d in sorted(glob("bags/*"))],
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="UniContact developers",
    maintainer_email="dev@unicontact.dev",
    description="Launch files and parameter files of the UniContact node graph.",
    license="Apache-2.0",
)
