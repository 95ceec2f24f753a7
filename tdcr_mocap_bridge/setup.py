from glob import glob

from setuptools import find_packages, setup

package_name = "tdcr_mocap_bridge"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*")),
        ("share/" + package_name + "/launch", glob("launch/*.launch.py")),
    ],
    install_requires=["setuptools"],
    extras_require={"test": ["pytest"]},
    zip_safe=True,
    maintainer="TDCR control maintainers",
    maintainer_email="maintainers@tdcr-control.org",
    description="Mocap bridge: 120 Hz motion-capture poses in, one tip pose per 50 Hz control tick out, in tdcr_base.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "mocap_bridge = tdcr_mocap_bridge.bridge_node:main",
        ],
    },
)
