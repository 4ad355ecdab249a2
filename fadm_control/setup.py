from glob import glob

from setuptools import find_packages, setup

package_name = "fadm_control"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/launch", glob("launch/*.launch.py")),
        ("share/" + package_name + "/rviz", glob("rviz/*.rviz")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="FADM developers",
    maintainer_email="fadm@example.com",
    description="FADM controller node and control law",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "controller = fadm_control.controller_node:main",
            "conveyor = fadm_control.conveyor:main",
            "conveyor_controller = fadm_control.conveyor_controller_node:main",
            "pose_filter = fadm_control.pose_filter_node:main",
            "fadm = fadm_control.tools.cli:main",
        ],
    },
)
