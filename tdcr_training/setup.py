from glob import glob

from setuptools import find_packages, setup

package_name = "tdcr_training"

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
    description="Data campaign, dataset, dynamics and policy learning, export and evaluation for the TDCR.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "campaign = tdcr_training.campaign:main",
            "build_dataset = tdcr_training.dataset:main",
            "train_dynamics = tdcr_training.train_dynamics:main",
            "evaluate_dynamics = tdcr_training.evaluate_dynamics:main",
            "train_policy = tdcr_training.train_policy:main",
            "evaluate_tracking = tdcr_training.evaluate_tracking:main",
            "reproduce = tdcr_training.reproduce:main",
        ],
    },
)
