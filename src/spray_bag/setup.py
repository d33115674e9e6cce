from setuptools import find_packages, setup

PACKAGE = "spray_bag"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    extras_require={"test": ["pytest"]},  # colcon test runs test/ with pytest
    zip_safe=True,
    maintainer="Spray arm maintainers",
    maintainer_email="maintainers@spray-arm.dev",
    description="rosbag2-compatible MCAP recorder, player, info and recover tools (the rosbag2 stand-in).",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "bag = spray_bag.cli:main",
            "record = spray_bag.cli:record_main",
            "play = spray_bag.cli:play_main",
            "info = spray_bag.cli:info_main",
            "recover = spray_bag.cli:recover_main",
        ]
    },
)
