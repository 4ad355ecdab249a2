from glob import glob

from setuptools import find_packages, setup

package_name = "fadm_core"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml") + glob("config/*.xml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="FADM developers",
    maintainer_email="fadm@example.com",
    description="FADM core: configuration loader, shared model, actuator model, codecs, node runtime",
    license="Apache-2.0",
)
