"""``servo-sil bench --network-only``: the section's real loop, figures, table and JSON, over fake
(instant) measurements; random options never end in a traceback."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from servo_sil import cli
from servo_sil.bench import ON_TIME_TARGET
from servo_sil.bench.network import LINK_DELAYS_MS

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import fake_network

LINKS = ("loopback", "veth", "delay_0ms", *(f"delay_{d:g}ms" for d in LINK_DELAYS_MS))


@pytest.fixture(autouse=True)
def in_tmp(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("SERVO_SIL_RUNS_ROOT", str(tmp_path / "runs"))
    monkeypatch.setenv("SERVO_SIL_BAGS_ROOT", str(tmp_path / "bags"))
    monkeypatch.chdir(tmp_path)


def test_network_only_figures_table_and_json(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    names = fake_network.install(monkeypatch)
    out = tmp_path / "network.json"
    assert cli.main(["bench", "--network-only", "--repeat", "2", "--json", str(out)]) == 0
    table = capsys.readouterr().out
    assert table.startswith("`servo-sil bench --repeat 2 --network-only`")  # the options given
    figures = json.loads(out.read_text())["figures"]
    for link in LINKS:
        share = figures[f"network.{link}.commands_on_time_share"]
        assert share["value"] == pytest.approx(99.6) and share["repetitions"] == 2
        # The composed layout's target on one host, the separate layout's across two.
        target = ON_TIME_TARGET["composed" if link == "loopback" else "separate"]
        assert share["target"] == f">= {target:g}"
        assert share["meets"] is (target <= 99.6)
        assert figures[f"network.{link}.command_latency_p99"]["value"] == pytest.approx(0.6)
        assert figures[f"network.{link}.e1_max"]["value"] == pytest.approx(1e-3)
        if link != "loopback":
            assert figures[f"network.{link}.udp_rtt_p50"]["value"] == pytest.approx(0.2)
            assert figures[f"network.{link}.link_dropped"]["value"] == 2
        assert share["label"] in table
    assert figures["network.veth.lockstep_exact"]["value"] == 1
    assert figures["network.veth.lockstep_rtf"]["value"] == pytest.approx(0.98)
    # Two repetitions of every link, interleaved, and the veth's lockstep run once.
    assert len(names) == 2 * len(LINKS) + 1
    assert names[:2] == ["network_loopback_0", "network_veth_0"]


def test_network_only_without_measured_values(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """A bag without a finite e1 and a link that answered no datagram: dashes, not a crash."""
    fake_network.install(monkeypatch, e1_max=None, udp_rtt=[])
    assert cli.main(["bench", "--network-only", "--quick"]) == 0
    captured = capsys.readouterr()
    assert "max|e1| - rad" in captured.err
    assert "DSMC max|e1|" in captured.out


def test_network_only_without_namespaces(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import servo_sil.network.netns as netns

    monkeypatch.setattr(netns, "unavailable_reason", lambda: "needs root")
    assert cli.main(["bench", "--network-only"]) == 0
    assert "two hosts: not measured (needs root)" in capsys.readouterr().out


@pytest.mark.parametrize(
    "option", [["--set", "inertia=0.3"], ["--layout", "separate"], ["--quality-repeat", "3"]]
)
def test_network_only_refuses_options_it_would_ignore(
    option: list[str], monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    names = fake_network.install(monkeypatch)
    assert cli.main(["bench", "--network-only", *option]) == 2
    assert f"{option[0]} would not apply" in capsys.readouterr().err
    assert names == []


BENCH = next(a for a in cli.build_parser()._actions if hasattr(a, "choices") and a.choices).choices[
    "bench"
]  # type: ignore[union-attr]
OPTIONS = [a for a in BENCH._actions if a.option_strings and a.dest not in ("help", "work_dir")]
VALUES = st.sampled_from(
    ["1", "2", "0", "-1", "x", "separate", "composed", "inertia=0.3", "clock_divider=2", "nope=1",
     "out.json", "missing/out.md", "1e9"]
)  # fmt: skip


@st.composite
def network_command_lines(draw: st.DrawFn) -> list[str]:
    argv = ["bench", "--network-only"]
    for action in draw(st.lists(st.sampled_from(OPTIONS), max_size=4)):
        argv.append(action.option_strings[-1])
        if action.nargs != 0:
            argv.append(draw(VALUES))
    return argv


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(argv=network_command_lines())
def test_random_network_options_never_raise_a_traceback(
    argv: list[str], monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    fake_network.install(monkeypatch)
    try:
        status = cli.main(argv)
    except SystemExit as exit_:  # argparse: usage and a one-line error
        assert exit_.code in (0, 2), argv
        assert "Traceback" not in capsys.readouterr().err
        return
    captured = capsys.readouterr()
    assert "internal error" not in captured.err and "Traceback" not in captured.err, argv
    assert status in (0, 1, 2), (argv, captured.err)
    if status == 0:
        assert "network.veth" not in captured.out  # labels, not keys, in the table
        assert "two hosts, veth" in captured.out, argv
