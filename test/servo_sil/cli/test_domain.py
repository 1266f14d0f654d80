"""ROS_DOMAIN_ID as every ROS tool reads it: ``servo-sil run`` (and demo, bench) use an exported
one, a free one only when it is not set (and say so), and refuse one another run holds; ``./sil``
leaves it to them."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from servo_sil.errors import SilError
from servo_sil.graph.processes import exported_domain_id, fresh_domain_id
from servo_sil.locks import DomainLock

REPO = Path(__file__).resolve().parents[3]
QUICK_RUN = ["--controller", "asmc", "--duration", "0.05", "--no-bag"]


def environment(tmp_path: Path, domain: int | None) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "ROS_DOMAIN_ID"}
    env.update(SERVO_SIL_RUNS_ROOT=str(tmp_path / "runs"), ROS_LOG_DIR=str(tmp_path / "log"))
    if domain is not None:
        env["ROS_DOMAIN_ID"] = str(domain)
    return env


def servo_sil(tmp_path: Path, domain: int | None, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "servo_sil", *args],
        env=environment(tmp_path, domain),
        capture_output=True,
        text=True,
        timeout=180,
    )


@pytest.mark.parametrize(("text", "value"), [("", None), (" ", None), ("7", 7), ("0", 0)])
def test_the_exported_domain_is_read_as_ros_reads_it(
    monkeypatch: pytest.MonkeyPatch, text: str, value: int | None
) -> None:
    monkeypatch.setenv("ROS_DOMAIN_ID", text)
    assert exported_domain_id() == value


@pytest.mark.parametrize("text", ["x", "-1", "233", "1.5"])
def test_an_exported_domain_that_is_not_one_is_refused(
    monkeypatch: pytest.MonkeyPatch, text: str
) -> None:
    monkeypatch.setenv("ROS_DOMAIN_ID", text)
    with pytest.raises(SilError, match=f"ROS_DOMAIN_ID='{text}' is not a ROS domain id"):
        exported_domain_id()


@pytest.mark.ros
@pytest.mark.timeout(240)
def test_run_uses_the_exported_domain_and_a_free_one_only_without(tmp_path: Path) -> None:
    domain = fresh_domain_id()
    exported = servo_sil(tmp_path, domain, "run", *QUICK_RUN, "--name", "exported")
    assert exported.returncode == 0, exported.stdout + exported.stderr
    first = exported.stdout.splitlines()[0]
    assert f"ROS_DOMAIN_ID={domain}," in first and "a free one" not in first
    unset = servo_sil(tmp_path, None, "run", *QUICK_RUN, "--name", "unset")
    assert unset.returncode == 0, unset.stdout + unset.stderr
    assert "(a free one: ROS_DOMAIN_ID is not set)" in unset.stdout.splitlines()[0]


@pytest.mark.ros
def test_an_exported_domain_in_use_is_refused_before_anything_starts(tmp_path: Path) -> None:
    domain = fresh_domain_id()
    with DomainLock(domain).acquire("holder"):
        refused = servo_sil(tmp_path, domain, "run", *QUICK_RUN, "--name", "refused")
    assert refused.returncode == 2
    assert f"ROS_DOMAIN_ID={domain} is in use by run holder" in refused.stderr
    assert "unset ROS_DOMAIN_ID to get a free one" in refused.stderr
    assert not (tmp_path / "runs" / "refused" / "logs").exists()
    bad = servo_sil(tmp_path, None, "run", *QUICK_RUN, "--name", "bad", "--namespace", "1x")
    assert bad.returncode == 2 and "--namespace: namespace '1x'" in bad.stderr


@pytest.mark.ros
@pytest.mark.timeout(240)
def test_sil_leaves_the_domain_of_graph_commands_to_them(tmp_path: Path) -> None:
    env = environment(tmp_path, None) | {"SIL_VENV": sys.prefix}

    def sil(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            ["bash", str(REPO / "sil"), *args], env=env, capture_output=True, text=True, timeout=180
        )

    joined = sil("exec", "asmc_controller", "--dry-run")  # no domain: it must ask for the run's
    assert joined.returncode == 2 and "give --domain-id N" in joined.stderr
    run = sil("run", *QUICK_RUN, "--name", "sil_free")
    assert run.returncode == 0, run.stdout + run.stderr
    assert "(a free one: ROS_DOMAIN_ID is not set)" in run.stdout.splitlines()[0]
