from setuptools import find_packages, setup

package_name = "tdcr_testing"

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
    maintainer="TDCR control maintainers",
    maintainer_email="maintainers@tdcr-control.org",
    description="Test helpers of the TDCR packages: isolated ROS graphs, observers, a tiny model, episodes.",
    license="Apache-2.0",
)
