"""``servo-sil bench --network``: what a network between controller and plant costs (needs root).

The controller (DSMC, whose max|e1| shows a delayed command at once) runs in one network namespace,
the rest of the graph in another (:func:`servo_sil.network.netns.remote_controller_run`, multicast
discovery), over:

- one host (loopback, the reference);
- a veth pair (two hosts, no added delay);
- a link with a one-way delay of 0, 0.1, 0.3 and 0.5 ms in each direction: ``tc netem`` on the
  veth where the kernel has it, else the user-space :mod:`servo_sil.network.delayline` (at 0 ms: the
  emulation's own cost).

For each link: the UDP round trip of the link itself (1-byte datagrams, no DDS), and a real-time
run: commands applied before the next tick, command latency, DSMC max|e1| from the bag. On the
veth also a lockstep run, checked bit for bit against ``servo-sil simulate``. Every figure is
measured on this machine at the time; the link's own round trip is printed beside the nominal
delay because an emulated delay is never exact.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from servo_sil.stats import summarize
from servo_sim.tables import format_value

Say = Callable[[str], None]

#: One-way link delays, ms (issue 12).
LINK_DELAYS_MS: tuple[float, ...] = (0.1, 0.3, 0.5)
CONTROLLER = "dsmc"


def _e1_max(bag: str | Path) -> float | None:
    from servo_sil.analysis.runs import load_run

    e1 = np.abs(np.asarray(load_run(bag).log["e1"], dtype=np.float64))
    return float(np.nanmax(e1)) if np.isfinite(e1).any() else None


def _lockstep_exact(run: Any, duration: float) -> bool:
    from servo_sim.loop_spec import resolve_loop
    from servo_sim.simulation import simulate

    loop = resolve_loop("nominal", [CONTROLLER], {"duration": duration})  # as the run's spec
    offline = simulate(loop.controller(CONTROLLER), loop.plant, loop.settings)
    trace = run.trace()
    return all(np.array_equal(trace[name], offline[name]) for name in ("x", "v", "u"))


def on_time_target(key: str) -> float:
    """Target share of commands on time, %, of link ``key``: the composed layout's on one host
    (the loopback reference runs the composed layout), the separate layout's across two hosts
    (the controller is a process of its own there, as in the separate layout)."""
    from servo_sil.bench.realtime import ON_TIME_TARGET

    return ON_TIME_TARGET["composed" if key == "loopback" else "separate"]


def link_figures(
    key: str, what: str, runs: list[dict[str, Any]], figure: Callable[..., Any]
) -> dict[str, Any]:
    """Figures of one link over its runs (median where repeated): commands on time, latency,
    DSMC max|e1|, frames dropped and the link's own UDP round trip."""
    from servo_sil.bench.figures import in_ms

    target = on_time_target(key)

    def each(value: Callable[[dict[str, Any]], Any]) -> list[Any]:
        return [value(run) for run in runs]

    figures = {
        f"network.{key}.commands_on_time_share": figure(
            f"{what}: commands applied before the next tick",
            "%",
            each(lambda r: 100.0 * int(r["stats"]["commands_on_time"]) / int(r["stats"]["steps"])),
            f">= {target:g}",
            lambda v: v >= target,
        ),
        f"network.{key}.commands_late": figure(
            f"{what}: commands late", "commands", each(lambda r: int(r["stats"]["commands_late"]))
        ),
        f"network.{key}.commands_missing": figure(
            f"{what}: commands missing",
            "commands",
            each(lambda r: int(r["stats"]["commands_missing"])),
        ),
        f"network.{key}.command_latency_p50": figure(
            f"{what}: command latency p50",
            "ms",
            each(lambda r: in_ms(r["stats"].get("command_latency_s"), "p50")),
        ),
        f"network.{key}.command_latency_p99": figure(
            f"{what}: command latency p99",
            "ms",
            each(lambda r: in_ms(r["stats"].get("command_latency_s"), "p99")),
        ),
        f"network.{key}.e1_max": figure(
            f"{what}: DSMC max|e1|", "rad", each(lambda r: r["e1_max"])
        ),
    }
    if all("link_dropped" in run for run in runs):
        figures[f"network.{key}.link_dropped"] = figure(
            f"{what}: frames dropped by the link", "frames", each(lambda r: r["link_dropped"])
        )
    if all(run.get("udp_rtt") for run in runs):
        for q in ("p50", "p99"):
            figures[f"network.{key}.udp_rtt_{q}"] = figure(
                f"{what}: UDP round trip of the link {q} (no DDS)",
                "ms",
                each(lambda r, q=q: 1e3 * r["udp_rtt"][q]),  # type: ignore[misc]
            )
    return figures


def measure_network(options: Any, say: Say = print) -> dict[str, Any]:
    """The network section: see the module docstring. ``options`` is a BenchOptions.

    The links are interleaved in each repetition, so that a slow spell of a shared machine hits
    them alike.
    """
    from servo_sil.bench.figures import figure
    from servo_sil.bench.harness import graph_run
    from servo_sil.network.netns import NamespacePair, remote_controller_run, udp_round_trip
    from servo_sil.network.netns import unavailable_reason as netns_unavailable

    reason = netns_unavailable()
    if reason is not None:
        say(f"  two hosts: not measured, {reason}")
        return {"network.unavailable": figure(f"two hosts: not measured ({reason})", "", [])}
    duration = 2.0 if options.quick else 5.0
    domain_id = int(os.environ.get("ROS_DOMAIN_ID", "1"))
    work = options.work_dir / "network"
    figures: dict[str, Any] = {}
    by_link: dict[str, list[dict[str, Any]]] = {}
    what: dict[str, str] = {"loopback": f"one host, real time {duration:g} s"}
    delays: tuple[float | None, ...] = (None, 0.0, *LINK_DELAYS_MS)
    for rep in range(options.repetitions):
        say(
            f"  repetition {rep + 1}/{options.repetitions}: one host (loopback), {CONTROLLER}"
            f" real time {duration:g} s"
        )
        dsmc = dataclasses.replace(options, controller=CONTROLLER)
        local = graph_run(dsmc, f"network_loopback_{rep}", "realtime", duration, True, say=say)
        local["e1_max"] = _e1_max(local["bag"])
        by_link.setdefault("loopback", []).append(local)
        for delay in delays:
            with NamespacePair(delay_ms=delay) as pair:
                if delay == 0.0 and pair.netem_reason is not None and rep == 0:
                    say(f"  no netem ({pair.netem_reason}): the user-space delay line instead")
                rtt = udp_round_trip(pair)
                key = "veth" if delay is None else f"delay_{delay:g}ms"
                what[key] = f"two hosts, {pair.link}, real time {duration:g} s"
                name = f"network_{key}_{rep}"
                remote = remote_controller_run(
                    pair,
                    work,
                    name,
                    controller=CONTROLLER,
                    clock="realtime",
                    duration=duration,
                    domain_id=domain_id,
                )
                stats = remote.stats
                if stats is None:
                    raise _bench_error(
                        f"two-host run {name} failed (status {remote.status})", remote.output
                    )
                for line in remote.output.splitlines():
                    if line.startswith(("FAILED:", "note:")):
                        say(f"    {line}")  # a measured outcome (the watchdog), not a bench error
                run: dict[str, Any] = {
                    "name": name,
                    "clock_mode": "realtime",
                    "stats": stats,
                    "run_dir": str(remote.run_dir),
                    "bag": str(remote.bag),
                    "link": pair.link,
                    "e1_max": _e1_max(remote.bag),
                    "udp_rtt": summarize(rtt),
                    "link_dropped": remote.link_dropped,
                }
                by_link.setdefault(key, []).append(run)
                rtt_p50 = None if run["udp_rtt"] is None else 1e3 * run["udp_rtt"]["p50"]
                say(
                    f"    {pair.link}: UDP round trip p50 {format_value(rtt_p50)} ms;"
                    f" {stats['commands_on_time']}/{stats['steps']} commands on time, max|e1|"
                    f" {format_value(run['e1_max'])} rad"
                )
                if delay is None and rep == 0:
                    figures.update(_lockstep_figures(pair, work, name, domain_id, figure))
    for key, runs in by_link.items():
        figures.update(link_figures(key, what[key], runs, figure))
    return {"figures": figures, "runs": [run for runs in by_link.values() for run in runs]}


def _lockstep_figures(
    pair: Any, work: Any, name: str, domain_id: int, figure: Callable[..., Any]
) -> dict[str, Any]:
    """A lockstep run across the veth: exact against ``servo-sil simulate``, and its speed."""
    from servo_sil.network.netns import remote_controller_run

    lock = remote_controller_run(
        pair, work, f"{name}_lock", controller=CONTROLLER, duration=2.0, domain_id=domain_id
    )
    if lock.status != 0 or lock.stats is None:
        raise _bench_error("two-host lockstep run failed", lock.output)
    return {
        "network.veth.lockstep_exact": figure(
            "two hosts, veth, lockstep 2 s: trajectory equals servo-sil simulate bit for bit",
            "1 = yes",
            [int(_lockstep_exact(lock, 2.0))],
            "1",
            lambda v: v == 1,
        ),
        "network.veth.lockstep_rtf": figure(
            "two hosts, veth, lockstep 2 s: real-time factor",
            "x",
            [lock.stats["real_time_factor"]],
        ),
    }


def _bench_error(message: str, output: str) -> Exception:
    from servo_sil.bench.options import BenchError

    tail = "\n    ".join(output.strip().splitlines()[-8:])
    return BenchError(f"{message}:\n    {tail}")


def run_network_benchmark(options: Any, say: Say = print) -> dict[str, Any]:
    """Only the network section, in the shape of :func:`servo_sil.bench.run_benchmark`."""
    from servo_sil.bench.machine import load_average, machine_info
    from servo_sil.bench.options import command_line

    started = time.monotonic()
    machine = machine_info()
    say("[1/1] two hosts (network namespaces)")
    result = measure_network(options, say)
    return {
        "machine": machine,
        "settings": options.to_json(),
        "command": command_line(options).replace("--network", "--network-only"),
        "elapsed_s": time.monotonic() - started,
        "load_average_at_end": load_average(),
        "figures": result.get("figures", result),
        "runs": result.get("runs", []),
    }
