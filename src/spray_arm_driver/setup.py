from glob import glob

from setuptools import find_packages, setup

PACKAGE = "spray_arm_driver"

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
    description="Arm velocity driver: camera twist to safe joint velocities, with limits and a watchdog.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "velocity_driver = spray_arm_driver.driver_node:main",
            "arm_guard = spray_arm_driver.arm_guard:main",
            "serial_device = spray_arm_driver.serial_device:main",
            "serial_device_hil = spray_arm_driver.serial_device_node:main",
        ]
    },
)
