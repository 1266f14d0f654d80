"""Scheduled parameter changes in the pure core: the step rule, validation, the offline runner."""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.testing import assert_allclose, assert_array_equal

from servo_control.registry import make_controller, make_controllers
from servo_sim.loop_spec import resolve_loop
from servo_sim.parameters import ParameterError, load_plant, load_simulation, replaced
from servo_sim.plant import advance
from servo_sim.reference import reference
from servo_sim.schedule import (
    LIVE,
    SCHEDULED,
    AppliedChange,
    LoopParameters,
    ParameterChange,
    Schedule,
    ScheduleCursor,
    active_at_end,
    check_schedule,
    controller_of_node,
    effect_step,
    parse_change,
    schedule_from_specs,
)
from servo_sim.simulation import initial_state, simulate

TS = 1e-3


def loop(*controllers: str, case: str = "nominal") -> LoopParameters:
    return resolve_loop(case, list(controllers or ("asmc",))).loop_parameters()


def test_effect_step_is_the_first_sample_at_or_after_t() -> None:
    assert effect_step(1.0, TS) == 1000  # 1.0 / 1e-3 = 999.9999999999999 in floating point
    assert effect_step(0.15, TS) == 150
    assert effect_step(0.0, TS) == 0
    assert effect_step(0.0005, TS) == 1
    assert effect_step(0.1004, TS) == 101
    assert effect_step(0.35, 1e-5) == 35000


def test_parse_change_types_and_errors() -> None:
    change = parse_change("1.0", "servo_simulator:load_torque=5.0")
    assert change == ParameterChange(1.0, "servo_simulator", "load_torque", 5.0)
    assert parse_change("0.5", "asmc_controller:gain_rate=5000").value == 5000
    assert parse_change("0.5", "/servo_simulator:active_controller=smc").node == "servo_simulator"
    assert parse_change("0", "x:y=1e-3").value == 1e-3
    for time_text, assignment, expected in [
        ("soon", "servo_simulator:load_torque=5", "T must be a time in s"),
        ("nan", "servo_simulator:load_torque=5", "T must be finite"),
        ("1", "servo_simulator.load_torque=5", "expected NODE:NAME=VALUE"),
        ("1", "servo_simulator:load_torque", "expected NODE:NAME=VALUE"),
        ("1", "servo_simulator:load_torque=", "expected NODE:NAME=VALUE"),
    ]:
        with pytest.raises(ParameterError, match=expected):
            parse_change(time_text, assignment)


def test_schedule_orders_by_time_keeps_ties_and_round_trips() -> None:
    schedule = schedule_from_specs(
        [
            ("0.5", "a_controller:x=1"),
            ("0.2", "servo_simulator:load_torque=3"),
            ("0.5", "a_controller:x=2"),
        ]
    )
    assert [c.time for c in schedule] == [0.2, 0.5, 0.5]
    assert [c.value for c in schedule][1:] == [1, 2]
    assert Schedule.from_json(schedule.to_json()) == schedule
    assert len(schedule.for_node("a_controller")) == 2
    with pytest.raises(ParameterError, match="not a JSON list"):
        Schedule.from_json("{")


def test_cursor_hands_out_each_change_once_even_after_a_gap() -> None:
    schedule = schedule_from_specs([("0.002", "n:a=1"), ("0.004", "n:b=2"), ("0.005", "n:c=3")])
    cursor = ScheduleCursor(schedule, TS)
    assert cursor.next_step == 2
    assert cursor.due(1) == []
    assert [c.name for c in cursor.due(2)] == ["a"]
    assert [c.name for c in cursor.due(6)] == ["b", "c"]  # steps 3-5 were skipped
    assert cursor.due(7) == [] and cursor.next_step is None


def test_controller_of_node() -> None:
    assert controller_of_node("asmc_controller") == "asmc"
    assert controller_of_node("servo_simulator") is None
    assert controller_of_node("_controller") is None


def test_loop_parameters_apply_each_kind_with_start_up_validation() -> None:
    state = loop("asmc", "smc")
    done = state.apply(ParameterChange(1.0, "servo_simulator", "load_torque", 4), 1000, 1.0, LIVE)
    assert done == AppliedChange(1000, 1.0, "servo_simulator", "load_torque", 2.0, 4.0, LIVE)
    assert isinstance(state.plant.load_torque, float)
    done = state.apply(ParameterChange(1.0, "asmc_controller", "gain_rate", 5000), 1000, 1.0, "s")
    assert (done.old, done.new) == (9300.0, 5000.0) and state.laws["asmc"].gain_rate == 5000.0
    state.apply(ParameterChange(1.0, "servo_simulator", "active_controller", "smc"), 1, 1.0, "s")
    assert state.active == "smc"
    state.apply(ParameterChange(1.0, "servo_simulator", "max_torque", 150.0), 1, 1.0, "s")
    assert state.settings.max_torque == 150.0
    refusals = [
        (("servo_simulator", "inertia", -0.2), "inertia must be > 0 kg m^2, got -0.2"),
        (("servo_simulator", "inertia", "heavy"), "inertia must be a number"),
        (("servo_simulator", "load_torque", True), "load_torque must be a number"),
        (("servo_simulator", "control_period", 0.002), "read-only: the sample grid"),
        (("asmc_controller", "initial_gain", 20.0), "read-only: K(0) is the adaptation"),
        (("servo_simulator", "gain_rate", 1.0), "settable: inertia,\\s.*active_controller"),
        (("dsmc_controller", "switching_gain", 1.0), "unknown node 'dsmc_controller'"),
        (("servo_simulator", "active_controller", "dsmc"), "must be one of asmc, smc"),
        (("smc_controller", "nominal_inertia", 0.3), "must lie in \\[inertia_min"),
        (("asmc_controller", "filter_time_constant", float("nan")), "must be finite"),
    ]
    before = state.copy()
    for (node, name, value), reason in refusals:
        with pytest.raises(ParameterError, match=reason if "\\" in reason else re.escape(reason)):
            state.apply(ParameterChange(1.0, node, name, value), 1, 1.0, "s")
    assert state == before  # a refused change changes nothing


def test_dsmc_reaching_factor_cross_rule_is_checked_as_at_start_up() -> None:
    state = loop("dsmc")
    with pytest.raises(ParameterError, match="reaching_factor must be below 1"):
        state.apply(ParameterChange(0, "dsmc_controller", "reaching_factor", 1.0), 0, 0.0, "s")


def test_check_schedule_names_the_change_and_refuses_times_outside_the_run() -> None:
    state = loop("asmc")
    ok = schedule_from_specs(
        [("1.0", "servo_simulator:load_torque=4"), ("1.999", "asmc_controller:gain_rate=5000")]
    )
    applied = check_schedule(ok, state, 2000, TS)
    assert [c.step for c in applied] == [1000, 1999]
    assert state.plant.load_torque == 2.0  # checked on a copy
    for spec, reason in [
        (("2.0", "servo_simulator:load_torque=4"), "T = 2 s is outside the run"),
        (("1.9995", "servo_simulator:load_torque=4"), "outside the run"),
        (("-0.1", "servo_simulator:load_torque=4"), "outside the run"),
        (("1", "servo_simulator:inertia=-1"), "--set-at 1 servo_simulator:inertia=-1: "),
    ]:
        with pytest.raises(ParameterError, match=reason):
            check_schedule(schedule_from_specs([spec]), state, 2000, TS)


@pytest.mark.parametrize("name", ["smc", "asmc", "dsmc"])
def test_update_parameters_keeps_the_law_state(name: str) -> None:
    law = make_controller(name, TS)
    state = initial_state(load_simulation())
    for k in range(50):
        law.compute(state, reference(k * TS))
        law.observe_applied_torque(1.0)
    kept = {
        k: v for k, v in vars(law).items() if k not in ("params", "_filter_pole", "input_effect")
    }
    new = replaced(law.params, {"surface_slope": 12.0})
    law.update_parameters(new)
    assert law.params is new
    assert {k: v for k, v in vars(law).items() if k in kept} == kept
    if name == "asmc":
        assert law._filter_pole == pytest.approx(np.exp(-TS / new.filter_time_constant))
    if name == "dsmc":
        assert law.input_effect == pytest.approx(TS * (1 + 0.5 * 12.0 * TS))


def test_asmc_filter_pole_follows_a_new_time_constant() -> None:
    law = make_controller("asmc", TS)
    law.update_parameters(replaced(law.params, {"filter_time_constant": 0.004}))
    assert law._filter_pole == pytest.approx(np.exp(-0.25))


def manual_run(name: str, steps: int, at: int, plant_change: dict, law_change: dict):
    """The closed loop written out by hand, applying the changes at step ``at``."""
    settings = load_simulation()
    law = make_controller(name, TS)
    plant = load_plant("nominal")
    state = initial_state(settings)
    xs, us = [], []
    for k in range(steps):
        if k == at:
            plant = dataclasses.replace(plant, **plant_change)
            law.update_parameters(dataclasses.replace(law.params, **law_change))
        out = law.compute(state, reference(k * TS))
        torque = min(max(out.torque, -settings.max_torque), settings.max_torque)
        xs.append(state.position)
        us.append(torque)
        state = advance(
            k * TS, state, torque, settings.substep, settings.substeps_per_sample, plant
        )
        law.observe_applied_torque(torque)
    return np.array(xs), np.array(us)


@pytest.mark.parametrize(
    ("name", "law_change"),
    [("smc", {"gain_margin": 2.0}), ("asmc", {"gain_rate": 5000.0}),
     ("dsmc", {"switching_gain": 250.0})],
)  # fmt: skip
def test_offline_runner_applies_the_schedule_at_its_step(name: str, law_change: dict) -> None:
    settings = load_simulation({"duration": 0.4})
    (field, value), node = next(iter(law_change.items())), f"{name}_controller"
    schedule = schedule_from_specs(
        [("0.2", "servo_simulator:load_torque=4.0"), ("0.2", f"{node}:{field}={value}")]
    )
    log = simulate(make_controller(name, TS), load_plant("nominal"), settings, schedule=schedule)
    plain = simulate(make_controller(name, TS), load_plant("nominal"), settings)
    x, u = manual_run(name, 400, 200, {"load_torque": 4.0}, law_change)
    assert_array_equal(log["x"], x)
    assert_array_equal(log["u"], u)
    # Nothing changes before step 200; the plant change shows in the state of step 201. The
    # SMC's command of sample 200 already uses the new k0 (the ASMC's alpha acts on K from
    # sample 201 on, the DSMC's K only when the correction saturates).
    assert_array_equal(log["x"][:201], plain["x"][:201])
    assert_array_equal(log["u"][:200], plain["u"][:200])
    assert (log["u"][200] != plain["u"][200]) == (name == "smc")
    assert log["x"][201] != plain["x"][201]
    assert np.any(log["u"][201:] != plain["u"][201:])
    assert [(c.step, c.node, c.name, c.source) for c in log.changes] == [
        (200, "servo_simulator", "load_torque", SCHEDULED),
        (200, node, field, SCHEDULED),
    ]


def test_offline_switch_with_hot_standby() -> None:
    settings = load_simulation({"duration": 0.3})
    schedule = schedule_from_specs([("0.15", "servo_simulator:active_controller=smc")])
    asmc, smc = make_controllers(["asmc", "smc"], TS)
    log = simulate(asmc, load_plant("nominal"), settings, schedule=schedule, standby=[smc])
    alone = simulate(make_controller("asmc", TS), load_plant("nominal"), settings)
    assert_array_equal(log["u"][:150], alone["u"][:150])
    assert log["u"][150] != alone["u"][150]
    # From step 150 the SMC's command is applied; the SMC is static, so its command for the
    # state of step 150 is the law's value there.
    fresh = make_controller("smc", TS)
    from servo_sim.plant import ServoState

    state = ServoState(float(log["x"][150]), float(log["v"][150]))
    expected = min(max(fresh.compute(state, reference(0.15)).torque, -200.0), 200.0)
    assert_allclose(log["u"][150], expected, rtol=0, atol=0)


def test_offline_schedule_is_deterministic() -> None:
    settings = load_simulation({"duration": 0.3})
    schedule = schedule_from_specs(
        [("0.1", "servo_simulator:inertia=0.3"), ("0.2", "asmc_controller:band_width=0.05")]
    )
    runs = [
        simulate(make_controller("asmc", TS), load_plant("nominal"), settings, schedule=schedule)
        for _ in range(2)
    ]
    for column in ("x", "v", "u", "K", "eta"):
        assert_array_equal(runs[0][column], runs[1][column])


@given(
    st.floats(-1e6, 1e6, allow_nan=False),
    st.sampled_from(["servo_simulator", "asmc_controller", "/smc_controller"]),
    st.sampled_from(["load_torque", "switching_gain", "active_controller"]),
    st.one_of(
        st.floats(allow_nan=False, allow_infinity=False),
        st.integers(-(10**9), 10**9),
        st.booleans(),
        st.sampled_from(["asmc", "smc", "dsmc"]),
    ),
)
def test_set_at_round_trips_through_its_text(time: float, node: str, name: str, value) -> None:
    change = parse_change(repr(time), f"{node}:{name}={value!r}".replace("'", ""))
    assert change.time == time and change.node == node.lstrip("/") and change.name == name
    assert change.value == value and type(change.value) is type(value)
    again = parse_change(*change.text.split(" ", 1))
    assert again.node == change.node and again.name == name
    assert again.value == value or (isinstance(value, float) and math.isclose(again.value, value))


@given(st.text(max_size=12), st.text(max_size=30))
def test_set_at_refuses_any_bad_text_with_a_parameter_error(
    time_text: str, assignment: str
) -> None:
    try:
        parse_change(time_text, assignment)
    except ParameterError as error:
        assert "\n" not in str(error) or "\n" in time_text + assignment


def test_the_law_active_at_the_end_follows_the_last_switch() -> None:
    def switch(step: int, old: str, new: str) -> AppliedChange:
        return AppliedChange(step, step * TS, "servo_simulator", "active_controller", old, new)

    gain = AppliedChange(5, 5 * TS, "dsmc_controller", "switching_gain", 300.0, 250.0)
    assert active_at_end("smc", []) == "smc"
    assert active_at_end("smc", [switch(3, "smc", "dsmc"), gain]) == "dsmc"
    assert active_at_end("smc", [switch(3, "smc", "dsmc"), switch(8, "dsmc", "asmc")]) == "asmc"
