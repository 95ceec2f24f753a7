from glob import glob

from setuptools import find_packages, setup

package_name = "tdcr_sim"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*")),
    ],
    install_requires=["setuptools"],
    extras_require={"test": ["pytest"]},
    zip_safe=True,
    maintainer="TDCR control maintainers",
    maintainer_email="maintainers@tdcr-control.org",
    description="Simulated TDCR: MuJoCo plant, simulated mocap, PLC simulator, plant evidence.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "plc_simulator = tdcr_sim.plc_simulator:main",
            "plant_evidence = tdcr_sim.evidence:main",
        ],
    },
)
