from glob import glob

from setuptools import find_packages, setup

PACKAGE = "spray_eval"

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
    description="Evaluation of spray runs against the simulator ground truth, the spray run and the benchmark.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "spray_evaluator = spray_eval.evaluator_node:main",
            "spray_run = spray_eval.spray_run:main",
            "spray_benchmark = spray_eval.benchmark:main",
            "paper_simulation = spray_eval.paper_simulation:main",
            "spray_ablation = spray_eval.ablation:main",
        ]
    },
)
