"""The command multiplexer's rules, without ROS."""

from __future__ import annotations

import math

import pytest

from servo_sim.multiplexer import (
    WATCHDOG_SOURCE,
    CommandMultiplexer,
    MuxStatistics,
    SwitchRecord,
)

TS = 1e-3


def mux(hold_late: bool = False, **options: object) -> CommandMultiplexer:
    values: dict[str, object] = dict(
        controllers=("asmc", "smc"),
        active="asmc",
        max_torque=200.0,
        command_timeout=0.005,
        control_period=TS,
        hold_late=hold_late,
    )
    values.update(options)
    return CommandMultiplexer(**values)  # type: ignore[arg-type]


def step(m: CommandMultiplexer, k: int, *commands: tuple[str, float]) -> tuple[float, str]:
    for controller, torque in commands:
        m.offer(controller, k, torque)
    decision = m.select(k)
    return decision.torque, decision.source


def test_on_time_commands_are_applied_and_counted() -> None:
    m = mux()
    assert [step(m, k, ("asmc", float(k))) for k in range(3)] == [
        (0.0, "asmc"),
        (1.0, "asmc"),
        (2.0, "asmc"),
    ]
    stats = m.finish()
    assert stats.commands_on_time == 3 == stats.commands_received
    assert stats.commands_late == stats.commands_missing == stats.watchdog_steps == 0


def test_clamped_and_refused() -> None:
    m = mux()
    assert step(m, 0, ("asmc", 1e6)) == (200.0, "asmc")
    assert step(m, 1, ("asmc", -1e6)) == (-200.0, "asmc")
    # A refused answer still answers its step: the previous valid command holds (young enough).
    offer = m.offer("asmc", 2, math.nan)
    assert not offer.accepted and m.has_command(2)
    assert m.select(2).torque == -200.0
    stats = m.finish()
    assert (stats.commands_clamped, stats.commands_refused, stats.watchdog_steps) == (2, 1, 0)
    assert stats.commands_missing == 0


def test_refused_after_timeout_gives_zero_torque() -> None:
    # step 1: held (1 ms old); step 2: 2 ms > 1.5 ms, zero torque.
    m2 = mux(command_timeout=0.0015)
    step(m2, 0, ("asmc", 5.0))
    m2.offer("asmc", 1, math.inf)
    assert m2.select(1).torque == 5.0
    m2.offer("asmc", 2, math.inf)
    decision = m2.select(2)
    assert (decision.torque, decision.source, decision.watchdog_started) == (0.0, "watchdog", True)


def test_lockstep_without_answer_is_the_watchdog_said_once() -> None:
    m = mux()
    step(m, 0, ("asmc", 1.0))
    decisions = [m.select(k) for k in (1, 2, 3)]
    assert [d.source for d in decisions] == [WATCHDOG_SOURCE] * 3
    assert [d.watchdog_started for d in decisions] == [True, False, False]
    m.offer("asmc", 4, 2.0)
    resumed = m.select(4)
    assert resumed.resumed and resumed.torque == 2.0
    stats = m.finish()
    assert (stats.watchdog_steps, stats.watchdog_outages, stats.commands_missing) == (3, 1, 3)


def test_realtime_holds_late_commands_and_counts_them() -> None:
    m = mux(hold_late=True)
    step(m, 0, ("asmc", 1.0))
    d = m.select(1)  # the answer to step 1 is not there yet: hold 1.0
    assert (d.torque, d.source, d.on_time) == (1.0, "asmc", False)
    late = m.offer("asmc", 1, 3.0)
    assert late.late
    d = m.select(2)  # the answer to 2 never comes: the latest (3.0, for step 1) holds
    assert d.torque == 3.0
    stats = m.finish()
    assert (stats.commands_on_time, stats.commands_late, stats.commands_missing) == (1, 1, 1)


def test_a_long_outage_keeps_a_bounded_accounting() -> None:
    """Steps without an answer are awaited for AWAIT_HORIZON steps, then settled as missing:
    the set stays bounded however long the outage (it grew by one entry per step)."""
    from servo_sim.multiplexer import AWAIT_HORIZON

    m = mux(hold_late=True)
    step(m, 0, ("asmc", 1.0))
    outage = 10 * AWAIT_HORIZON
    for k in range(1, outage + 1):
        m.select(k)
        assert len(m._awaiting) <= 2 * AWAIT_HORIZON + 1
    assert m.offer("asmc", outage - 10, 2.0).late  # within the horizon: late
    assert not m.offer("asmc", 5, 2.0).late  # far beyond it: already counted missing
    stats = m.finish()
    assert (stats.commands_on_time, stats.commands_late) == (1, 1)
    assert stats.commands_missing == outage - 1


def test_realtime_hold_expires_after_command_timeout() -> None:
    m = mux(hold_late=True, command_timeout=0.002)
    step(m, 0, ("asmc", 1.0))
    assert [m.select(k).source for k in (1, 2, 3)] == ["asmc", "asmc", WATCHDOG_SOURCE]


def test_standby_commands_are_kept_not_applied() -> None:
    m = mux()
    assert step(m, 0, ("asmc", 1.0), ("smc", 9.0)) == (1.0, "asmc")
    record = m.switch(1, "smc", "set_parameters")
    assert record == SwitchRecord(1, 1e-3, "smc", "set_parameters")
    # The standby's answer to the same step is there: the switch takes it at once.
    assert step(m, 1, ("asmc", 1.0), ("smc", 9.0)) == (9.0, "smc")
    stats = m.finish()
    # smc at step 0 and asmc at step 1 were standby.
    assert stats.commands_standby == 2 and stats.commands_received == 2
    assert stats.switches == [record]


def test_switch_is_exact_to_the_step() -> None:
    m = mux()
    sources = []
    for k in range(6):
        if k == 3:
            m.switch(k, "smc", "scheduled at 0.003 s")
        sources.append(step(m, k, ("asmc", 1.0), ("smc", 2.0))[1])
    assert sources == ["asmc"] * 3 + ["smc"] * 3
    assert m.finish().switches == [SwitchRecord(3, 0.003, "smc", "scheduled at 0.003 s")]


def test_switch_to_the_active_controller_is_not_recorded() -> None:
    m = mux()
    assert m.switch(0, "asmc", "set_parameters") is None and m.stats.switches == []


def test_a_switch_without_the_new_controllers_answer_is_the_watchdog_in_lockstep() -> None:
    m = mux()
    step(m, 0, ("asmc", 1.0))
    m.switch(1, "smc", "set_parameters")
    m.offer("asmc", 1, 1.0)  # the old controller's answer no longer counts
    assert m.select(1).source == WATCHDOG_SOURCE


def test_unknown_controllers_are_refused() -> None:
    with pytest.raises(ValueError, match="unknown controller"):
        mux(active="dsmc")
    with pytest.raises(ValueError, match="unknown controller"):
        mux().switch(0, "pid", "set_parameters")


def test_statistics_round_trip_through_json() -> None:
    m = mux()
    step(m, 0, ("asmc", 1e6))
    m.switch(1, "smc", "scheduled at 0.001 s")
    step(m, 1, ("smc", 1.0))
    stats = m.finish()
    again = MuxStatistics.from_json(stats.to_json())
    assert again == stats and again.switches[0].to == "smc"
