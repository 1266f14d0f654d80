"""The live view's benchmark suite (``servo-sil bench``, section ``live``): does ``--live`` slow
the loop?

Each configuration is a recorded run, ``--live`` or not; with ``--live`` a protocol client
(:class:`servo_sil.live.client.LiveClient`, as the Foxglove app would be) subscribes to every
channel of the graph as soon as the bridge listens, so the bridge forwards all the time:

- lockstep, interleaved per repetition: no live view; live view at the default 100 Hz per
  topic; live view with no thinning (every message of every topic);
- real time: the same run without and with the live view (100 Hz).

Figures: the real-time factor of each lockstep configuration and the ratio live / off per
repetition; real-time commands on time, command latency p99 and publish lateness p99 with and
without; what the client received.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

from servo_sil.graph.run_folder import RunFolder
from servo_sil.interfaces import GraphNames, graph_topics

JOINT_STATE_TOPIC = GraphNames().joint_states

Say = Callable[[str], None]

#: (tag, max_rate Hz or None for no live view) of the lockstep configurations.
LIVE_CONFIGS: tuple[tuple[str, float | None], ...] = (
    ("off", None),
    ("live", 100.0),
    ("live_all", 0.0),
)


@contextlib.contextmanager
def watching(
    run_dir: Path, controllers: list[str], timeout: float = 60.0, ask: int = 0
) -> Iterator[dict]:
    """A client thread that connects once the run's bridge listens and subscribes to every
    graph topic; yields ``{"counts": {...}, "connected_s": ...}``, filled in at the end. With
    ``ask``, it then sends that many ``getParameters`` / ``setParameters`` (the simulator's
    ``command_timeout`` set to the value it has), one after another, and keeps each answer
    time in ``answer_ms``."""
    from servo_sil.live.bridge_node import wait_for_bridge
    from servo_sil.live.client import LiveClient

    result: dict[str, Any] = {"counts": {}, "connected": False, "error": None}
    stop = threading.Event()

    def watch() -> None:
        try:
            ready = wait_for_bridge(RunFolder(run_dir).live_ready, timeout)
            with LiveClient(f"ws://127.0.0.1:{ready['port']}", keep=False) as client:
                wanted = set(graph_topics(controllers))
                # Subscribe as early as possible (the run may be short): to what is there once
                # /joint_states is, then to the rest as it appears.
                client.wait_for(lambda: JOINT_STATE_TOPIC in client.topics(), timeout)
                subscribed: set[str] = set()
                while not stop.is_set() and subscribed != wanted:
                    new = (wanted & set(client.topics())) - subscribed
                    if new:
                        client.subscribe(sorted(new))
                        subscribed |= new
                    stop.wait(0.05)
                result["connected"] = True
                result["answer_ms"] = ask_parameters(client, ask)
                started = time.monotonic()
                stop.wait(timeout * 10)
                result["seconds"] = time.monotonic() - started
                result["counts"] = dict(client.counts)
        except Exception as error:  # reported with the figures, never fatal to the bench
            result["error"] = f"{type(error).__name__}: {error}"

    thread = threading.Thread(target=watch, name="bench_live_client", daemon=True)
    thread.start()
    try:
        yield result
    finally:
        stop.set()
        thread.join(timeout=10)


#: The parameter the live client reads and sets (to the value it has) through the bridge.
ASKED = "/servo_simulator.command_timeout"


def ask_parameters(client: Any, count: int) -> list[float]:
    """Alternate ``getParameters`` and ``setParameters`` of :data:`ASKED`; each answer's ms."""
    times: list[float] = []
    if not count:
        return times
    value = client.get_parameters([ASKED])[ASKED]
    for i in range(count):
        started = time.perf_counter()
        if i % 2:
            client.get_parameters([ASKED])
        else:
            client.set_parameters({ASKED: value})
        times.append(1e3 * (time.perf_counter() - started))
        time.sleep(0.01)
    return times


def _run(
    options: Any,
    name: str,
    clock_mode: str,
    duration: float,
    rate: float | None,
    say: Say,
    ask: int = 0,
) -> dict[str, Any]:
    from servo_sil.bench.harness import graph_run
    from servo_sil.graph.spec import LiveOptions

    if rate is None:
        return graph_run(options, name, clock_mode, duration, True, "composed", say)
    run_dir = options.work_dir / "runs" / name
    live = LiveOptions(port=0, max_rate=rate)
    with watching(run_dir, [options.controller], ask=ask) as client:
        run = graph_run(options, name, clock_mode, duration, True, "composed", say, live=live)
    run["live_client"] = client
    return run


def _received(run: Mapping[str, Any]) -> int:
    """/joint_states messages the client received (0 if it never got to subscribe)."""
    client = run.get("live_client") or {}
    return int(client.get("counts", {}).get(JOINT_STATE_TOPIC, 0))


def measure_live(options: Any, say: Say = print) -> dict[str, Any]:
    """The ``live`` section of the benchmark (see the module docstring)."""
    from servo_sil.bench.figures import figure, in_ms
    from servo_sil.bench.harness import describe

    duration = options.live_lockstep_duration
    n = options.repetitions
    runs: list[dict[str, Any]] = []
    rtf: dict[str, list[float]] = {tag: [] for tag, _ in LIVE_CONFIGS}
    rates: dict[str, list[int]] = {tag: [] for tag, _ in LIVE_CONFIGS}
    for i in range(n):
        for tag, rate in LIVE_CONFIGS:
            what = "no live view" if rate is None else f"--live, max rate {rate:g} Hz"
            say(f"  lockstep {i + 1}/{n}: {what}")
            run = _run(options, f"live_lockstep_{tag}_{i + 1}", "lockstep", duration, rate, say)
            client = run.get("live_client") or {}
            received = f", the client received {_received(run)} states" if rate is not None else ""
            problem = f" (client: {client['error']})" if client.get("error") else ""
            say(f"    {describe(run)}{received}{problem}")
            runs.append(run)
            rtf[tag].append(float(run["stats"]["real_time_factor"]))
            rates[tag].append(_received(run))
    realtime: dict[str, dict[str, Any]] = {}
    for tag, rate in (("off", None), ("live", 100.0)):
        say(f"  real time {options.realtime_duration:g} s: {'--live' if rate else 'no live view'}")
        run = _run(
            options, f"live_realtime_{tag}", "realtime", options.realtime_duration, rate, say
        )
        runs.append(run)
        realtime[tag] = run["stats"]
        s = run["stats"]
        say(f"    {s['commands_on_time']}/{s['steps']} commands on time")
    ratio = [a / b for a, b in zip(rtf["live"], rtf["off"], strict=True)]
    ratio_all = [a / b for a, b in zip(rtf["live_all"], rtf["off"], strict=True)]
    lockstep = f"lockstep {duration:g} s"
    steps = int(runs[0]["stats"]["steps"])
    figures: dict[str, Any] = {
        "live.lockstep_rtf_off": figure(
            f"{lockstep}, no live view: real-time factor", "x", rtf["off"]
        ),
        "live.lockstep_rtf_live": figure(
            f"{lockstep}, --live (100 Hz per topic, a client on every topic): real-time factor",
            "x",
            rtf["live"],
        ),
        "live.lockstep_rtf_live_all": figure(
            f"{lockstep}, --live --live-max-rate 0 (every message): real-time factor",
            "x",
            rtf["live_all"],
        ),
        "live.lockstep_live_over_off": figure(
            "lockstep real-time factor, --live / no live view (same repetition)",
            "x",
            ratio,
        ),
        "live.lockstep_live_all_over_off": figure(
            "lockstep real-time factor, --live unthinned / no live view (same repetition)",
            "x",
            ratio_all,
        ),
        "live.client_joint_states": figure(
            f"{lockstep}, 100 Hz: /joint_states messages the client received (of"
            f" {steps + 1}; it subscribes as the run starts)",
            "msg",
            rates["live"],
        ),
        "live.client_joint_states_all": figure(
            f"{lockstep}, unthinned: /joint_states messages the client received (of {steps + 1})",
            "msg",
            rates["live_all"],
        ),
    }
    for tag, label in (("off", "no live view"), ("live", "--live")):
        s = realtime[tag]
        what = f"real time {options.realtime_duration:g} s, {label}"
        figures[f"live.realtime_{tag}.commands_on_time_share"] = figure(
            f"{what}: commands applied before the next tick",
            "%",
            [100.0 * int(s["commands_on_time"]) / int(s["steps"])],
        )
        figures[f"live.realtime_{tag}.command_latency_p99"] = figure(
            f"{what}: command latency p99", "ms", [in_ms(s.get("command_latency_s"), "p99")]
        )
        figures[f"live.realtime_{tag}.publish_lateness_p99"] = figure(
            f"{what}: publish lateness p99", "ms", [in_ms(s.get("publish_lateness_s"), "p99")]
        )
    return {"figures": figures, "runs": runs}
