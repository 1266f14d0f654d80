"""Build script of the servo_sil ament_python package (pip and colcon both use it).

The metadata, dependencies and executables are in pyproject.toml; this file adds the data files
colcon and a ROS install need (the ament index marker, package.xml, config/) and the two fields
that pyproject.toml cannot hold for them.
"""

from glob import glob

from setuptools import setup

PACKAGE = "servo_sil"

setup(
    # Here, not in pyproject.toml: from there setuptools keeps python_requires as a SpecifierSet
    # object, on whose repr colcon's reading of setup.py (colcon-python-setup-py) fails, and the
    # setuptools 68.1 (Ubuntu 24.04's, what colcon uses on a Jazzy install) refuses a license
    # string in pyproject.toml.
    python_requires=">=3.10",
    license="Apache-2.0",
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml") + glob("config/*.xml")),
    ],
)
