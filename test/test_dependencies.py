"""Declared dependencies against the imports: pyproject.toml, package.xml and requirements.lock.

pyproject.toml is the one list of what the package needs (``dependencies``, the ``live`` extra,
the ``test`` extra of what the tests import, the ``dev`` group of tools); package.xml holds the
same with rosdep keys for rosdep and colcon; requirements.lock pins all of it (``./sil lock``).
The imports are read from the source as written (AST, the ones inside functions included) and
mapped to the installed distributions that provide them.
"""

from __future__ import annotations

import ast
import importlib.metadata
import re
import sys
import xml.etree.ElementTree as ET
from collections.abc import Iterable
from functools import cache
from pathlib import Path

import tomllib
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

REPO = Path(__file__).resolve().parents[1]
SOURCES = ("servo_sim", "servo_control", "servo_sil")
LOCK = REPO / "requirements.lock"

#: Extras and the one folder whose modules may import them (inside functions only, so that the
#: package imports and runs without them).
EXTRA_FOLDERS = {"live": "servo_sil/live"}

#: Declared but never imported: rcl loads the RMW implementation by name at run time.
NOT_IMPORTED = {"ros-jazzy-rmw-fastrtps-cpp"}

#: What the test suite needs beside its imports: pytest plugins named in pyproject's addopts
#: (pytest-timeout) and by ./sil test with SIL_TEST_WORKERS (pytest-xdist).
TEST_PLUGINS = {"pytest-timeout", "pytest-xdist"}

#: PyPI name -> rosdep key (rosdistro's rosdep/python.yaml); None: rosdep has no key for it, and
#: package.xml names it in a comment. A ROS package's key is its own name (ros-jazzy-<name>).
ROSDEP_KEYS: dict[str, str | None] = {
    "numpy": "python3-numpy",
    "pyyaml": "python3-yaml",
    "typing-extensions": "python3-typing-extensions",
    "rosbags": "python3-rosbags-pip",
    "mcap": None,
    "zstandard": None,
    "lz4": None,
    "matplotlib": "python3-matplotlib",
    "pillow": "python3-pil",
    "scipy": "python3-scipy",
    "foxglove-sdk": None,
    "websockets": "python3-websockets",
    "pytest": "python3-pytest",
    "pytest-timeout": "python3-pytest-timeout",
    "pytest-xdist": "python3-pytest-xdist",
    "hypothesis": "python3-hypothesis",
    "packaging": "python3-packaging",
    "mcap-ros2-support": "mcap-ros2-support",
}
ROS_PREFIX = "ros-jazzy-"


def pyproject() -> dict:
    """pyproject.toml, parsed."""
    return tomllib.loads((REPO / "pyproject.toml").read_text())


def requirements(texts: Iterable[str]) -> dict[str, Requirement]:
    """Canonical name -> requirement."""
    parsed = (Requirement(t) for t in texts)
    return {canonicalize_name(r.name): r for r in parsed}


def runtime() -> dict[str, Requirement]:
    """``[project] dependencies``."""
    return requirements(pyproject()["project"]["dependencies"])


def extra(name: str) -> dict[str, Requirement]:
    """One ``[project.optional-dependencies]`` list."""
    return requirements(pyproject()["project"]["optional-dependencies"][name])


def dev_group() -> dict[str, Requirement]:
    """The ``dev`` dependency group."""
    return requirements(pyproject()["dependency-groups"]["dev"])


def third_party_imports(folder: Path, local: set[str]) -> dict[str, dict[Path, bool]]:
    """Top-level module -> {file: imported at module level} of every import outside ``local``."""
    found: dict[str, dict[Path, bool]] = {}
    for path in sorted(folder.rglob("*.py")):
        tree = ast.parse(path.read_text(), filename=str(path))
        nested = {
            id(node)
            for function in ast.walk(tree)
            if isinstance(function, ast.FunctionDef | ast.AsyncFunctionDef)
            for node in ast.walk(function)
        }
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.partition(".")[0]
                if top in sys.stdlib_module_names or top in local:
                    continue
                files = found.setdefault(top, {})
                files[path] = files.get(path, False) or id(node) not in nested
    return found


def source_imports() -> dict[str, dict[Path, bool]]:
    """Third-party imports of the package's source."""
    found: dict[str, dict[Path, bool]] = {}
    for package in SOURCES:
        for module, files in third_party_imports(REPO / package, set(SOURCES)).items():
            found.setdefault(module, {}).update(files)
    return found


@cache
def providers(module: str) -> set[str]:
    """Installed distributions that provide the top-level ``module`` (canonical names)."""
    names = importlib.metadata.packages_distributions().get(module, [])
    return {canonicalize_name(n) for n in names}


def provided_by(requirement: str) -> set[str]:
    """Distributions a declared requirement installs that may hold its modules.

    A ``ros-jazzy-<name>`` wheel is the distribution's pin of the ``ros-<name>`` wheel that holds
    the code (checked here from its metadata).
    """
    if not requirement.startswith(ROS_PREFIX):
        return {requirement}
    inner = "ros-" + requirement.removeprefix(ROS_PREFIX)
    requires = importlib.metadata.requires(requirement) or []
    assert inner in {canonicalize_name(Requirement(r).name) for r in requires}, requirement
    return {requirement, inner}


def declaring(module: str, declared: Iterable[str]) -> list[str]:
    """The declared requirements whose distributions provide ``module``."""
    return [name for name in declared if provided_by(name) & providers(module)]


def relative(files: Iterable[Path]) -> list[str]:
    """Repository-relative paths."""
    return sorted(str(f.relative_to(REPO)) for f in files)


def test_every_import_of_the_source_is_a_declared_dependency() -> None:
    core = runtime()
    extra_names = {name: set(extra(name)) for name in EXTRA_FOLDERS}
    problems = []
    for module, files in sorted(source_imports().items()):
        if not providers(module):
            problems.append(f"{module}: no installed distribution provides it ({relative(files)})")
        elif declaring(module, core):
            continue
        elif owners := [e for e, names in extra_names.items() if declaring(module, names)]:
            (name,) = owners
            folder = REPO / EXTRA_FOLDERS[name]
            outside = [f for f in files if folder not in f.parents]
            top_level = [f for f, at_top in files.items() if at_top]
            if outside or top_level:
                problems.append(
                    f"{module} (extra {name}) imported outside {EXTRA_FOLDERS[name]}/ or at module"
                    f" level: {relative(set(outside) | set(top_level))}"
                )
        else:
            problems.append(f"{module} ({sorted(providers(module))}) is not in pyproject.toml's"
                            f" dependencies: imported by {relative(files)}")  # fmt: skip
    assert not problems, "\n".join(problems)


def test_the_live_commands_check_for_exactly_the_live_extra() -> None:
    from servo_sil.live import LIVE_EXTRA

    assert set(LIVE_EXTRA) == set(extra("live"))
    for name, module in LIVE_EXTRA.items():
        assert name in providers(module), (name, module)


def test_every_declared_dependency_is_imported() -> None:
    imported = set(source_imports())
    declared = {**runtime(), **{n: r for e in EXTRA_FOLDERS for n, r in extra(e).items()}}
    unused = [
        name
        for name in declared
        if name not in NOT_IMPORTED and not any(provided_by(name) & providers(m) for m in imported)
    ]
    assert not unused, f"declared in pyproject.toml but imported nowhere: {unused}"


def imports_of_the_tests() -> dict[str, dict[Path, bool]]:
    """Third-party imports of the tests (their own helper modules left out)."""
    local = {p.stem for p in (REPO / "test").rglob("*.py")} | set(SOURCES)
    return third_party_imports(REPO / "test", local)


def test_the_test_extra_is_what_the_tests_import_beyond_the_runtime() -> None:
    imported = imports_of_the_tests()
    missing = {
        module: relative(files)
        for module, files in imported.items()
        if not declaring(module, [*runtime(), *extra("live"), *extra("test")])
    }
    assert not missing, f"imported by the tests, not in pyproject.toml's test extra: {missing}"
    unused = {n for n in extra("test") if not any(declaring(m, [n]) for m in imported)}
    assert unused == TEST_PLUGINS, f"in the test extra, imported by no test: {unused}"


def rosdep_key(name: str) -> str | None:
    """The rosdep key of a declared PyPI requirement."""
    if name.startswith(ROS_PREFIX):
        return name.removeprefix(ROS_PREFIX).replace("-", "_")
    assert name in ROSDEP_KEYS, f"{name}: add its rosdep key (or None) to ROSDEP_KEYS"
    return ROSDEP_KEYS[name]


def package_xml() -> tuple[ET.Element, list[str]]:
    """package.xml's root and its comments."""
    text = (REPO / "package.xml").read_text()
    return ET.fromstring(text), re.findall(r"<!--(.*?)-->", text, flags=re.DOTALL)


def check_rosdep_entries(declared: Iterable[str], tag: str) -> None:
    """``<tag>`` entries are the keys of ``declared``; the ones without a key are in a comment."""
    root, comments = package_xml()
    listed = sorted(e.text or "" for e in root.findall(tag))
    keys = {name: rosdep_key(name) for name in declared}
    assert listed == sorted(k for k in keys.values() if k is not None)
    for name in (n for n, k in keys.items() if k is None):
        assert any(f"{name} (PyPI)" in c and "no rosdep key" in c for c in comments), (
            f"package.xml: say in a comment that {name} (PyPI) has no rosdep key"
        )


def test_package_xml_lists_every_runtime_dependency_by_its_rosdep_key() -> None:
    check_rosdep_entries([*runtime(), *extra("live")], "exec_depend")


def test_package_xml_lists_the_test_extra_by_its_rosdep_key() -> None:
    check_rosdep_entries(extra("test"), "test_depend")


def test_package_xml_and_pyproject_have_one_version() -> None:
    root, _ = package_xml()
    assert root.findtext("version") == pyproject()["project"]["version"]


def lock_entries() -> dict[str, tuple[str, str]]:
    """requirements.lock: canonical name -> (pinned version, the entry's text)."""
    entries: dict[str, tuple[str, str]] = {}
    for block in re.split(r"\n(?=[A-Za-z])", LOCK.read_text()):
        match = re.match(r"([A-Za-z0-9._-]+)==([^\s;\\]+)", block)
        if match:
            entries[canonicalize_name(match[1])] = (match[2], block)
    return entries


def test_the_lock_pins_exactly_what_pyproject_declares() -> None:
    extras = pyproject()["project"]["optional-dependencies"]
    declared = {**runtime(), **{n: r for e in extras for n, r in extra(e).items()}, **dev_group()}
    entries = lock_entries()
    direct = {n for n, (_, text) in entries.items() if "servo-sil (pyproject.toml" in text}
    assert direct == set(declared), (
        f"requirements.lock is stale: run ./sil lock (declared, not pinned directly:"
        f" {sorted(set(declared) - direct)}; pinned, no longer declared: "
        f"{sorted(direct - set(declared))})"
    )
    for name, requirement in declared.items():
        version = entries[name][0]
        assert requirement.specifier.contains(version, prereleases=True), (
            f"requirements.lock pins {name}=={version}, pyproject.toml asks {requirement}:"
            " run ./sil lock"
        )


def test_the_lock_is_made_by_sil_lock_with_a_hash_for_every_pin() -> None:
    text = LOCK.read_text()
    assert text.splitlines()[1].strip() == "#    ./sil lock"
    for name, (version, entry) in lock_entries().items():
        assert "--hash=sha256:" in entry, f"{name}=={version} has no hash"
