"""The loop's health (servo_sil.graph.health): the headline and when it fails the run."""

from __future__ import annotations

from array import array

import pytest

from servo_sil.events import CommandsMissing, CommandsResumed
from servo_sil.graph.health import LoopHealth, Outage, outages
from servo_sim.multiplexer import MuxStatistics
from servo_sim.run_statistics import RunStatistics, Stalls

PERIOD = 1e-3


def stats(
    clock: str, steps: int = 10_000, stalls: Stalls | None = None, **mux: int
) -> RunStatistics:
    return RunStatistics(
        node="servo_simulator",
        clock_mode=clock,
        steps=steps,
        samples_published=steps,
        simulated_seconds=steps * PERIOD,
        wall_seconds=steps * PERIOD,
        active_controller="smc",
        mux=MuxStatistics(**mux),
        stalls=stalls,
    )


def health(s: RunStatistics, found: tuple[Outage, ...] = ()) -> LoopHealth:
    return LoopHealth(s, PERIOD, open_loop_limit=0.5, missing_limit=2.0, stall_limit=1.0,
                      outages=found)  # fmt: skip


def test_stalls_are_stretches_of_late_ticks() -> None:
    # A 3 s stop of the loop: step 5 is 3 s late, the loop catches up over the next steps.
    lateness = array("d", [0.0, 0.02, 0.011, 0.0, 0.0, 3.0, 2.999, 0.5, 0.001, 0.05])
    assert Stalls.of(lateness, 0.01) == Stalls(0.01, count=3, steps=6, longest=3.0, longest_step=5)
    assert Stalls.of([], 0.01) == Stalls(0.01, 0, 0, 0.0, 0)
    assert Stalls.from_json(Stalls.of(lateness, 0.01).to_json()) == Stalls.of(lateness, 0.01)


def test_outages_from_the_simulators_events() -> None:
    events = [
        CommandsMissing("servo_simulator", controller="smc", step=100),
        CommandsResumed("servo_simulator", controller="smc", step=250),
        CommandsResumed("servo_simulator", controller="smc", step=300),  # no outage open
        CommandsMissing("servo_simulator", controller="dsmc", step=4000),
    ]
    found = outages(events)
    assert found == [Outage("smc", 100, 250), Outage("dsmc", 4000, None)]
    assert found[0].steps(10_000) == 150 and found[1].steps(10_000) == 6000
    assert found[0].describe(10_000, PERIOD) == "steps 100-249 (t = 0.100-0.250 s)"
    assert found[1].describe(10_000, PERIOD).endswith("to the end)")


def test_a_healthy_loop_says_nothing() -> None:
    assert health(stats("realtime", commands_on_time=10_000)).headline() == []


def test_lockstep_fails_at_any_zero_torque_step() -> None:
    s = stats("lockstep", watchdog_steps=3, watchdog_outages=1, commands_missing=3)
    h = health(s, (Outage("smc", 500, 503),))
    assert h.problems() == [
        "3 zero-torque (watchdog) steps in lockstep, which waits for every command"
    ]
    headline = h.headline()
    assert headline[0].startswith("LOOP HEALTH: FAILED (exit status 3), beyond its limits: 3 zero")
    assert (
        "zero torque (watchdog): 3 steps (0.0 % of 10000) in 1 outage: steps 500-502"
        in (headline[1])
    )
    assert headline[2] == "  commands missing: 3 (0.0 % of the steps)"


@pytest.mark.parametrize(
    ("mux", "stalled", "failed"),
    [
        ({"commands_missing": 150}, 0, []),  # 1.5 %: within the 2 % missing limit
        ({"commands_missing": 250}, 0, ["2.5 % of the commands missing (missing_limit 2 %)"]),
        ({"watchdog_steps": 40, "watchdog_outages": 1}, 0, []),  # 0.4 %: within 0.5 %
        (
            {"watchdog_steps": 3443, "watchdog_outages": 1},
            0,
            ["34.4 % of the steps at zero torque"],
        ),
        ({}, 90, []),  # 0.9 % of the steps stalled: within 1 %
        ({}, 3300, ["33.0 % of the steps stalled (stall_limit 1 %)"]),
    ],
)
def test_real_time_fails_beyond_its_limits(mux: dict, stalled: int, failed: list[str]) -> None:
    stalls = Stalls(0.01, 1 if stalled else 0, stalled, 3.0 if stalled else 0.0, 3008)
    h = health(stats("realtime", stalls=stalls, **mux))
    problems = h.problems()
    assert len(problems) == len(failed)
    for problem, start in zip(problems, failed, strict=True):
        assert problem.startswith(start)
    verdict = h.headline()[0]
    assert verdict.startswith("LOOP HEALTH: FAILED" if failed else "LOOP HEALTH: within its limits")
    if stalled:
        assert any(
            f"stalls of the loop: 1 ({stalled} steps whose tick came more than 10 ms late), the"
            " longest 3.000 s at step 3008 (t = 3.008 s)" in line
            for line in h.headline()
        )
