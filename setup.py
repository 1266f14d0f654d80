"""Build script of the servo_sil ament_python package (pip and colcon both use it)."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "servo_sil"

NODE_EXECUTABLES = [
    "servo_simulator = servo_sim.nodes.simulator:main",
    "reference_generator = servo_sim.nodes.reference:main",
    "smc_controller = servo_control.nodes.smc:main",
    "asmc_controller = servo_control.nodes.asmc:main",
    "dsmc_controller = servo_control.nodes.dsmc:main",
    "bag_recorder = servo_sil.bag.recorder_node:main",
    "live_bridge = servo_sil.live.bridge_node:main",
]

setup(
    name=PACKAGE,
    version="0.1.0",
    description="Software-in-the-loop ROS 2 graph of a DC servo with friction under SMC and ASMC.",
    license="Apache-2.0",
    python_requires=">=3.10",
    packages=find_packages(include=["servo_sim*", "servo_control*", "servo_sil*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml") + glob("config/*.xml")),
    ],
    install_requires=["numpy", "pyyaml"],
    zip_safe=True,
    tests_require=["pytest"],
    entry_points={
        "console_scripts": ["servo-sil = servo_sil.cli:main", *NODE_EXECUTABLES],
    },
)
