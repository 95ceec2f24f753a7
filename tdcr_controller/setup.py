from glob import glob

from setuptools import find_packages, setup

package_name = "tdcr_controller"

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
    description="TDCR constraint, reference trajectories, Jacobian baseline and neural controller nodes.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "reference_node = tdcr_controller.reference_node:main",
            "jacobian_controller = tdcr_controller.jacobian_node:main",
            "neural_controller = tdcr_controller.neural_node:main",
        ],
    },
)
