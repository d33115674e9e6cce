from glob import glob

from setuptools import find_packages, setup

PACKAGE = "spray_live_view"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        ("share/" + PACKAGE + "/config", glob("config/*.yaml")),
        ("share/" + PACKAGE + "/layouts", glob("layouts/*.json")),
    ],
    install_requires=["setuptools"],
    extras_require={"test": ["pytest"]},  # colcon test runs test/ with pytest
    zip_safe=True,
    maintainer="Spray arm maintainers",
    maintainer_email="maintainers@spray-arm.dev",
    description="The live view of the spray graph over the Foxglove WebSocket protocol, read-only.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "live_view = spray_live_view.live_view_node:main",
        ]
    },
)
