from glob import glob

from setuptools import find_packages, setup

PACKAGE = "spray_core"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={PACKAGE: ["urdf/*.urdf", "robot.yaml", "robot_two_arms.yaml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        ("share/" + PACKAGE + "/config", sorted(glob("config/*.yaml") + glob("config/*.xml"))),
        ("share/" + PACKAGE + "/urdf", glob("spray_core/urdf/*.urdf")),
    ],
    install_requires=["setuptools"],
    extras_require={"test": ["pytest"]},  # colcon test runs test/ with pytest
    zip_safe=False,
    maintainer="Spray arm maintainers",
    maintainer_email="maintainers@spray-arm.dev",
    description="Algorithm core shared by every spray package: camera, image moments, interaction matrix, "
    "arm model (no rclpy).",
    license="Apache-2.0",
    entry_points={"console_scripts": []},
)
