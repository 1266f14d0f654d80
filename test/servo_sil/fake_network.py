"""Cheap fake measurements of ``servo-sil bench --network`` (import with this folder on sys.path).

:func:`install` replaces what measures (the graph runs, the namespaces and their link, the UDP
round trip, the bags' max|e1|) with instant fakes, so that the rest of the network section runs for
real: its loop over links and repetitions, the progress lines, :func:`link_figures`, the table and
the JSON. Each fake run's figures are given by :data:`FAKE_STATS` and the ``e1_max`` /
``udp_rtt`` arguments, so a test can check the figures computed from them.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import pytest

#: A run's statistics, shaped as simulator_stats.json: 996 of 1000 commands on time.
FAKE_STATS: dict[str, Any] = {
    "steps": 1000,
    "commands_on_time": 996,
    "commands_late": 3,
    "commands_missing": 1,
    "command_latency_s": {"count": 1000, "min": 1e-4, "p50": 2e-4, "p99": 6e-4, "max": 1e-3,
                          "mean": 2.5e-4},
    "real_time_factor": 0.98,
}  # fmt: skip


@dataclasses.dataclass
class FakePair:
    """Stands for :class:`servo_sil.network.netns.NamespacePair`: no namespace is made."""

    delay_ms: float | None = None
    line_seconds: float = 0.0
    link: str = ""
    netem_reason: str | None = "fake: no netem"

    def __post_init__(self) -> None:
        self.link = "veth" if self.delay_ms is None else f"delay line {self.delay_ms:g} ms"

    def __enter__(self) -> FakePair:
        return self

    def __exit__(self, *exc: object) -> None:
        pass


@dataclasses.dataclass
class FakeRemoteRun:
    """Stands for :class:`servo_sil.network.netns.RemoteRun`."""

    run_dir: Path
    bag: Path
    status: int = 0
    output: str = "note: a fake run\n"
    link_dropped: int = 2

    @property
    def stats(self) -> dict[str, Any]:
        return dict(FAKE_STATS)


def install(
    monkeypatch: pytest.MonkeyPatch,
    e1_max: float | None = 1e-3,
    udp_rtt: list[float] | None = None,
    lockstep_exact: bool = True,
) -> list[str]:
    """Install the fakes; returns the list the fake runs append their names to."""
    import servo_sil.bench.harness as harness
    import servo_sil.bench.network as bench_network
    import servo_sil.network.netns as netns

    names: list[str] = []
    rtt = [1e-4, 2e-4, 3e-4] if udp_rtt is None else udp_rtt

    def graph_run(options: Any, name: str, clock_mode: str, *_args: Any, **_kwargs: Any) -> dict:
        names.append(name)
        where = str(options.work_dir / name)
        return {
            "name": name,
            "clock_mode": clock_mode,
            "stats": dict(FAKE_STATS),
            "bag": where,
            "run_dir": where,
        }

    def remote_controller_run(_pair: Any, root: Path, name: str, **_kwargs: Any) -> FakeRemoteRun:
        names.append(name)
        return FakeRemoteRun(run_dir=root / "runs" / name, bag=root / "bags" / name)

    monkeypatch.setattr(harness, "graph_run", graph_run)
    monkeypatch.setattr(netns, "unavailable_reason", lambda: None)
    monkeypatch.setattr(netns, "NamespacePair", FakePair)
    monkeypatch.setattr(netns, "udp_round_trip", lambda *_a, **_k: list(rtt))
    monkeypatch.setattr(netns, "remote_controller_run", remote_controller_run)
    monkeypatch.setattr(bench_network, "_e1_max", lambda _bag: e1_max)
    monkeypatch.setattr(bench_network, "_lockstep_exact", lambda _run, _d: lockstep_exact)
    return names
