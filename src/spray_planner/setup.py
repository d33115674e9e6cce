from glob import glob

from setuptools import find_packages, setup

PACKAGE = "spray_planner"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        ("share/" + PACKAGE + "/config", glob("config/*.yaml")),
    ],
    install_requires=["setuptools"],
    extras_require={"test": ["pytest"]},  # colcon test runs test/ with pytest
    zip_safe=True,
    maintainer="Spray arm maintainers",
    maintainer_email="maintainers@spray-arm.dev",
    description=(
        "Improved potential-field planner with image-based visual servoing, the image-moment "
        "baseline, the spray task, and the teach-in of s*."
    ),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "planner = spray_planner.planner_node:main",
            "spray_teach_teleop = spray_planner.teach_node:main",
            "crop_scheduler = spray_planner.scheduler_node:main",
        ]
    },
)
