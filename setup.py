"""Build script of the servo_sil ament_python package (pip and colcon both use it).

The metadata, dependencies and executables are in pyproject.toml; this file adds what colcon and
a ROS install need beside the Python packages: the ament index marker, package.xml and config/.
"""

from glob import glob

from setuptools import setup

PACKAGE = "servo_sil"

setup(
    # Here, not in pyproject.toml: from there setuptools keeps it as a SpecifierSet object, and
    # colcon's reading of setup.py (colcon-python-setup-py) fails on its repr.
    python_requires=">=3.10",
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml") + glob("config/*.xml")),
    ],
)
