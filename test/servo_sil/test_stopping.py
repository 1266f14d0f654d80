"""``demo``, ``sweep``, ``tune`` and ``bench`` under a stop signal (a real process, a real signal):
they stop, say what they finished, keep it and exit with 128 + the signal; their output folder
and options are checked before the work starts."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from servo_sil.cli import main
from servo_sil.graph.params_file import read_params_file

pytestmark = [pytest.mark.timeout(300)]


def start(tmp_path: Path, *args: str) -> tuple[subprocess.Popen[str], Path]:
    """``servo-sil ARGS`` in its own session (stdout and stderr to one log file)."""
    log = tmp_path / "output.log"
    env = dict(os.environ, SERVO_SIL_RUNS_ROOT=str(tmp_path / "runs"),
               SERVO_SIL_BAGS_ROOT=str(tmp_path / "bags"))  # fmt: skip
    with open(log, "w") as stream:
        proc = subprocess.Popen(
            [sys.executable, "-m", "servo_sil", *args], stdout=stream, stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL, env=env, start_new_session=True, text=True,
        )  # fmt: skip
    return proc, log


def signal_when(proc: subprocess.Popen[str], log: Path, text: str, sig: int) -> str:
    """Send ``sig`` once ``text`` is in the output; returns the whole output after the exit."""
    deadline = time.monotonic() + 200
    try:
        while text not in log.read_text():
            assert proc.poll() is None, f"ended before {text!r}:\n{log.read_text()}"
            assert time.monotonic() < deadline, log.read_text()
            time.sleep(0.02)
        proc.send_signal(sig)
        proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return log.read_text().replace("\r", "\n")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_sweep_keeps_the_controllers_it_finished(tmp_path: Path, sig: int) -> None:
    out = tmp_path / "sweep"
    proc, log = start(tmp_path, "sweep", "--controller", "smc", "--controller", "asmc",
                      "--samples", "3000", "--duration", "1", "--out", str(out))  # fmt: skip
    output = signal_when(proc, log, "sweep asmc:", sig)  # smc finished, asmc under way
    name = signal.Signals(sig).name
    assert proc.returncode == 128 + sig, output
    assert (
        f"sweep: stopped by {name} during asmc (1 of 2 controllers finished; kept: smc)" in output
    )
    assert f"Partial sweep, stopped by {name}: smc finished, asmc not run." in output
    document = json.loads((out / "sweep.json").read_text())
    assert document["partial"] is True and list(document["controllers"]) == ["smc"]
    assert document["samples"] == 3000 and (out / "sweep.png").is_file()
    assert "Traceback" not in output


def test_tune_keeps_the_best_gains_so_far(tmp_path: Path) -> None:
    out = tmp_path / "tune"
    proc, log = start(tmp_path, "tune", "--controller", "dsmc", "--samples", "300",
                      "--iterations", "40", "--out", str(out))  # fmt: skip
    output = signal_when(proc, log, "generation 1/40", signal.SIGTERM)
    assert proc.returncode == 128 + signal.SIGTERM, output
    assert "tune: stopped by SIGTERM after generation" in output and "Traceback" not in output
    gains = read_params_file(out / "dsmc_partial.yaml")  # a valid --params-file
    history = json.loads((out / "tune_partial.json").read_text())
    assert history["partial"] is True and history["stopped_by"] == "SIGTERM"
    assert gains == {"dsmc": history["generations"][-1]["gains"]}
    assert not (out / "dsmc_tuned.yaml").exists()


@pytest.mark.ros
def test_demo_stops_and_keeps_the_finished_runs(tmp_path: Path) -> None:
    demo = ["demo", "--controllers", "smc", "asmc", "dsmc", "--cases", "nominal", "--clock",
            "realtime", "--duration", "4", "--name", "d"]  # fmt: skip
    proc, log = start(tmp_path, *demo)
    output = signal_when(proc, log, "== asmc on nominal parameters ==", signal.SIGINT)
    assert proc.returncode == 130, output
    assert "demo: stopped by SIGINT: 1 of 3 runs finished and kept (smc nominal)" in output, output
    assert "== dsmc on nominal" not in output  # no run starts after the stop
    assert (tmp_path / "bags" / "d" / "smc_nominal" / "metadata.yaml").is_file()
    assert (tmp_path / "runs" / "d" / "figures" / "metrics.md").is_file()
    assert "Traceback" not in output


def test_bench_keeps_the_sections_it_finished(tmp_path: Path) -> None:
    report = tmp_path / "bench.json"
    # Not --quick: its sweep (100 plants) can end before the signal is sent.
    proc, log = start(tmp_path, "bench", "--repeat", "1", "--only", "core", "sweep", "--json",
                      str(report))  # fmt: skip
    output = signal_when(proc, log, "[2/2] sweep", signal.SIGINT)
    assert proc.returncode == 130, output
    assert "benchmark stopped by SIGINT during sweep; sections finished and kept: offline core" in (
        output
    )
    document = json.loads(report.read_text())
    assert document["partial"] is True and document["sections_done"] == ["offline core"]
    assert document["figures"] and "Partial benchmark (stopped during sweep)" in output


@pytest.mark.parametrize(
    "command",
    [
        ["sweep", "--controller", "smc", "--samples", "2", "--duration", "0.1"],
        ["tune", "--controller", "dsmc", "--quick"],
        ["bench", "--quick", "--only", "core"],
    ],
)
def test_an_unwritable_output_is_refused_before_the_work(
    tmp_path: Path, command: list[str], capsys
) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    option = "--json" if command[0] == "bench" else "--out"
    target = blocker / "sub" / ("b.json" if option == "--json" else "out")
    assert main([*command, option, str(target)]) == 2
    captured = capsys.readouterr()
    assert "cannot write" in captured.err or "does not exist" in captured.err, captured.err
    assert "%" not in captured.err and "generation" not in captured.err  # no work was done


def test_a_bad_substep_is_refused_before_any_node_starts(
    tmp_path: Path, capsys, monkeypatch
) -> None:
    monkeypatch.setenv("SERVO_SIL_RUNS_ROOT", str(tmp_path / "runs"))
    args = ["run", "--no-bag", "--duration", "0.1", "--substep", "0.0003", "--name", "s"]
    assert main(args) == 2
    assert "control_period / substep must be an integer" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


def test_the_first_signal_stops_the_work_later_ones_wait_for_the_results(capfd) -> None:
    from servo_sil.cli.stopping import StopRequestedError, WorkSignals

    previous = signal.getsignal(signal.SIGTERM)
    with WorkSignals() as signals:
        with pytest.raises(StopRequestedError) as stop:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5)  # interrupted by the handler
        assert stop.value.status == 143
        os.kill(os.getpid(), signal.SIGINT)  # while writing: remembered, not raised
        time.sleep(0.05)
        assert signals.first == signal.SIGTERM and signals.status == 143
    assert signal.getsignal(signal.SIGTERM) is previous
    assert "SIGINT: writing what finished, then stopping" in capfd.readouterr().err
