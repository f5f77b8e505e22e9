"""ament_python package setup, in the style of ros2/demos demo_nodes_py.

Data files are globbed, so a config or launch file that does not exist yet never breaks the build.
"""

import os
from glob import glob

from setuptools import find_packages, setup

package_name = "labcl_ros"


def files(*patterns: str) -> list[str]:
    """Regular files matching any pattern, sorted; a folder or a missing file is left out."""
    return sorted(path for pattern in patterns for path in glob(pattern) if os.path.isfile(path))


setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    # The shipped model travels inside the Python package, so importlib.resources finds it
    # after `pip install` as well as after `colcon build`.
    package_data={package_name: ["models/*.pt"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", files("config/*.yaml", "config/*.xml")),
        ("share/" + package_name + "/launch", files("launch/*")),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="labcl_ros maintainers",
    maintainer_email="labcl-ros@example.com",
    description="LaB-CL parking-slot detection for ROS 2 (around-view images, DMPR-PS slot rules).",
    license="Apache-2.0",
    python_requires=">=3.10",
    entry_points={
        "console_scripts": [
            "labcl_node = labcl_ros.tools.node:main",
            "labcl_lifecycle_node = labcl_ros.tools.lifecycle_node:main",
            "labcl_train = labcl_ros.tools.train:main",
            "labcl_eval = labcl_ros.tools.eval:main",
            "labcl_replay = labcl_ros.tools.replay:main",
            "labcl_synth = labcl_ros.tools.synth:main",
            "labcl_bench = labcl_ros.tools.bench:main",
            "labcl_export = labcl_ros.tools.export:main",
        ],
    },
)
