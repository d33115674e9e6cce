from glob import glob

from setuptools import find_packages, setup

PACKAGE = "spray_launch"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        ("share/" + PACKAGE + "/config", glob("config/*.yaml")),
        ("share/" + PACKAGE + "/launch", glob("launch/*.launch.py")),
    ],
    install_requires=["setuptools"],
    extras_require={"test": ["pytest"]},  # colcon test runs test/ with pytest
    zip_safe=True,
    maintainer="Spray arm maintainers",
    maintainer_email="maintainers@spray-arm.dev",
    description="Launcher and supervisor of the spray graph: one YAML file, per-node logs, arm stop on a "
    "node's death, clean shutdown.",
    license="Apache-2.0",
    entry_points={"console_scripts": ["launch = spray_launch.cli:main", "container = spray_launch.container:main"]},
)
