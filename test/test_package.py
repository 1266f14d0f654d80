"""The repository is one ament_python package; ``colcon build`` installs it with its executables."""

from __future__ import annotations

import configparser
import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
import zipfile
from email import message_from_string
from importlib.metadata import version
from pathlib import Path

import pytest
import tomllib
from packaging.requirements import Requirement

from servo_sil.cli.exec import executables

REPO = Path(__file__).resolve().parents[1]
PACKAGE = "servo_sil"
PACKAGE_FILES = ("package.xml", "pyproject.toml", "setup.py", "setup.cfg")
PACKAGE_DIRS = ("resource", "config", "servo_sim", "servo_control", "servo_sil")
NODE_EXECUTABLES = ("servo_simulator", "smc_controller", "asmc_controller", "reference_generator")
COLCON = Path(sys.executable).with_name("colcon")


def test_package_xml_is_format_3_ament_python() -> None:
    root = ET.parse(REPO / "package.xml").getroot()
    assert root.tag == "package"
    assert root.get("format") == "3"
    assert root.findtext("name") == PACKAGE
    assert root.findtext("export/build_type") == "ament_python"
    assert "rclpy" in [e.text for e in root.findall("exec_depend")]
    assert (REPO / "resource" / PACKAGE).is_file()


def package_copy(source: Path) -> Path:
    """The package's files (what colcon and pip build from) copied to ``source``."""
    source.mkdir(parents=True)
    for name in PACKAGE_FILES:
        shutil.copy2(REPO / name, source / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for name in PACKAGE_DIRS:
        shutil.copytree(REPO / name, source / name, ignore=ignore)
    return source


@pytest.fixture(scope="module")
def colcon_install(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``colcon build`` of a copy of the package files; the install prefix of the package."""
    assert COLCON.is_file(), f"colcon is not installed next to {sys.executable} (requirements-dev)"
    workspace = tmp_path_factory.mktemp("colcon_ws")
    package_copy(workspace / "src" / PACKAGE)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("AMENT_", "COLCON_"))}
    done = subprocess.run(
        [str(COLCON), "build", "--base-paths", "src"],
        cwd=workspace,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    return workspace / "install" / PACKAGE


@pytest.mark.slow
def test_colcon_installs_the_node_executables(colcon_install: Path) -> None:
    lib = colcon_install / "lib" / PACKAGE
    for name in NODE_EXECUTABLES:
        assert (lib / name).is_file(), name
        assert os.access(lib / name, os.X_OK), name


@pytest.mark.slow
def test_colcon_installs_package_xml_config_and_the_index_marker(colcon_install: Path) -> None:
    share = colcon_install / "share" / PACKAGE
    assert (share / "package.xml").read_bytes() == (REPO / "package.xml").read_bytes()
    installed = sorted(p.name for p in (share / "config").glob("*.yaml"))
    assert installed == sorted(p.name for p in (REPO / "config").glob("*.yaml"))
    marker = colcon_install / "share" / "ament_index" / "resource_index" / "packages" / PACKAGE
    assert marker.is_file()


@pytest.mark.slow
def test_installed_command_finds_its_installed_config(colcon_install: Path, tmp_path: Path) -> None:
    site = next((colcon_install / "lib").glob("python3*/site-packages"))
    env = {k: v for k, v in os.environ.items() if k not in ("SERVO_SIL_CONFIG_DIR", "PYTHONPATH")}
    env["PYTHONPATH"] = str(site)
    env["AMENT_PREFIX_PATH"] = str(colcon_install)
    done = subprocess.run(
        [str(colcon_install / "lib" / PACKAGE / "servo-sil"), "simulate", "--duration", "0.01"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr


def test_setup_py_holds_the_fields_colcon_and_older_setuptools_cannot_read_from_pyproject() -> None:
    """colcon fails on ``requires-python`` in pyproject.toml (test below), setuptools 68.1 on a
    license string; both are ``dynamic`` there and given in setup.py."""
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    assert {"requires-python", "license"} <= set(project["dynamic"])
    assert not {"requires-python", "license"} & set(project)
    setup_py = (REPO / "setup.py").read_text()
    assert 'python_requires=">=3.10"' in setup_py and 'license="Apache-2.0"' in setup_py


@pytest.mark.slow
def test_the_wheel_holds_the_code_the_config_every_executable_and_the_dependencies(
    tmp_path: Path,
) -> None:
    """What ``pip install .`` installs: a run from any folder finds its config under the prefix."""
    source = package_copy(tmp_path / "src")
    done = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation",
         "--wheel-dir", str(tmp_path / "dist"), str(source)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    (wheel,) = (tmp_path / "dist").glob("servo_sil-*.whl")
    with zipfile.ZipFile(wheel) as archive:
        names = set(archive.namelist())
        (entry_points,) = (n for n in names if n.endswith(".dist-info/entry_points.txt"))
        scripts = configparser.ConfigParser()
        scripts.read_string(archive.read(entry_points).decode())
        (metadata,) = (n for n in names if n.endswith(".dist-info/METADATA"))
        requires = message_from_string(archive.read(metadata).decode()).get_all("Requires-Dist")
    data = f"servo_sil-{version('servo_sil')}.data/data/"
    share = data + f"share/{PACKAGE}/"
    assert {
        share + "package.xml",
        data + f"share/ament_index/resource_index/packages/{PACKAGE}",
    } <= names
    config = {share + f"config/{p.name}" for p in (REPO / "config").iterdir()}
    assert config <= names
    assert {"servo_sil/cli/__init__.py", "servo_sim/plant.py", "servo_control/base.py"} <= names
    assert {"servo-sil", "live_bridge", *executables()} == set(scripts["console_scripts"])
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    extras = project["optional-dependencies"]
    in_extras = [f'{r}; extra == "{e}"' for e, names in extras.items() for r in names]
    normal = [str(Requirement(r)) for r in [*project["dependencies"], *in_extras]]
    assert sorted(str(Requirement(r)) for r in requires) == sorted(normal)


#: What ``colcon test`` runs: one pure test file of each part (the physics, a law, the CLI's
#: parameter checks, the CDR codec). The point is that ``colcon test`` finds, runs and reports
#: the package's tests, not to run the suite a second time (``./sil test`` runs all of them).
COLCON_TESTS = (
    "test/servo_sim/test_plant.py",
    "test/servo_control/test_sliding_mode.py",
    "test/servo_sil/graph/test_overrides.py",
    "test/servo_sil/ros/test_cdr.py",
)


def collected(paths: tuple[str, ...]) -> int:
    """How many tests pytest collects from ``paths`` under ``-m "not ros and not slow"``."""
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "--collect-only",
            "-q",
            "-m",
            "not ros and not slow",
            *paths,
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    tail = [line for line in done.stdout.splitlines() if " selected" in line or "collected" in line]
    return int(tail[-1].split("/")[0].split()[0])


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_colcon_test_passes(colcon_install: Path) -> None:
    """``colcon test`` of the built package runs its tests (a representative subset, see
    :data:`COLCON_TESTS`) and reports every one of them as passed."""
    workspace = colcon_install.parents[1]
    source = workspace / "src" / PACKAGE
    shutil.copytree(
        REPO / "test", source / "test", ignore=shutil.ignore_patterns("__pycache__", "*.pyc")
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith(("AMENT_", "COLCON_"))}
    done = subprocess.run(
        [
            str(COLCON),
            "test",
            "--base-paths",
            "src",
            "--return-code-on-test-failure",
            "--pytest-args",
            "-m",
            "not ros and not slow",
            "-q",
            *COLCON_TESTS,
        ],
        cwd=workspace,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    results = subprocess.run(
        [str(COLCON), "test-result", "--test-result-base", "build", "--all"],
        cwd=workspace,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    summary = results.stdout.strip().splitlines()[-1]
    assert "0 errors, 0 failures" in summary, results.stdout
    tests = int(summary.split("Summary:")[1].split("tests")[0])
    assert tests == collected(COLCON_TESTS) > 40, summary  # every test of the subset ran
