from glob import glob

from setuptools import find_packages, setup

PACKAGE = "spray_perception"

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
    description="Scene-camera crop localization and eye-in-hand image-moment extraction.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "moment_extractor = spray_perception.moment_extractor_node:main",
            "scene_localizer = spray_perception.scene_localizer_node:main",
        ],
    },
)
