from setuptools import find_packages, setup

package_name = "fadm_sim"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="FADM developers",
    maintainer_email="fadm@example.com",
    description="FADM kinematic simulator: power-dissipation contact mechanics, actuators, camera",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "sim = fadm_sim.sim_node:main",
            "conveyor_sim = fadm_sim.conveyor_sim_node:main",
        ],
    },
)
