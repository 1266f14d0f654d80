"""Offline closed loop: discrete-time semantics, torque clamp, run log and its CSV."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from servo_control.base import ControlOutput
from servo_control.registry import make_controller
from servo_sim.parameters import load_parameters, load_plant, load_simulation
from servo_sim.plant import ServoState, advance
from servo_sim.reference import ReferenceSample, reference
from servo_sim.simulation import (
    RUN_COLUMNS,
    initial_state,
    read_csv,
    sample_count,
    sample_time,
    saturate,
    simulate,
    write_csv,
)


class ConstantTorque:
    """A stand-in controller that commands one torque and records what it was shown."""

    name = "constant"

    def __init__(self, torque: float) -> None:
        self.torque = torque
        self.seen: list[tuple[ServoState, ReferenceSample]] = []
        self.applied: list[float] = []

    def reset(self) -> None:
        self.seen.clear()
        self.applied: list[float] = []

    def observe_applied_torque(self, torque: float) -> None:
        self.applied.append(torque)

    def compute(self, measurement: ServoState, ref: ReferenceSample) -> ControlOutput:
        self.seen.append((measurement, ref))
        return ControlOutput(self.torque, 0.0, 0.0, 0.0, 0.0, 0.0)


def test_initial_state_is_reference_plus_initial_errors() -> None:
    settings = load_simulation()
    state = initial_state(settings)
    ref = reference(0.0)
    np.testing.assert_allclose(
        (state.position - ref.position, state.velocity - ref.velocity),
        (settings.initial_position_error, settings.initial_velocity_error),
    )


def test_saturate() -> None:
    assert saturate(3.0, 2.0) == (2.0, True)
    assert saturate(-3.0, 2.0) == (-2.0, True)
    assert saturate(1.5, 2.0) == (1.5, False)


def test_sample_clock() -> None:
    assert sample_count(0.01, 1e-3) == 10
    assert sample_count(1e-9, 1e-3) == 1
    np.testing.assert_allclose(sample_time(7, 1e-5), 7e-5)


@pytest.mark.parametrize("controller", ["smc", "asmc"])
def test_simulate_is_sampled_control_with_zero_order_hold(controller: str) -> None:
    """The log equals a hand-written loop: compute at t = k Ts, hold over Ts/h RK4 steps."""
    settings = load_simulation({"control_period": 1e-3, "substep": 2.5e-4, "duration": 0.03})
    plant = load_plant("perturbed")
    log = simulate(make_controller(controller, 1e-3), plant, settings)
    law = make_controller(controller, 1e-3)
    state = initial_state(settings)
    torques, positions = [], []
    for k in range(30):
        t = k * 1e-3
        positions.append(state.position)
        torque, _ = saturate(law.compute(state, reference(t)).torque, settings.max_torque)
        torques.append(torque)
        state = advance(t, state, torque, 2.5e-4, 4, plant)
    assert len(log) == 30
    np.testing.assert_allclose(log["t"], np.arange(30) * 1e-3, rtol=0, atol=1e-15)
    np.testing.assert_allclose(log["u"], torques, rtol=0, atol=0)
    np.testing.assert_allclose(log["x"], positions, rtol=0, atol=0)
    np.testing.assert_allclose(log["e1"], log["x"] - log["x_ref"], rtol=0, atol=0)
    slope = load_parameters("sliding_surface")["surface_slope"]
    np.testing.assert_allclose(log["s"], log["e2"] + slope * log["e1"], rtol=1e-12, atol=1e-15)


def test_torque_is_clamped_to_the_limit() -> None:
    settings = load_simulation({"duration": 0.01, "max_torque": 1.0})
    law = ConstantTorque(50.0)
    log = simulate(law, load_plant("nominal"), settings)
    np.testing.assert_allclose(log["u"], 1.0)
    # The law is told the clamped torque that really acted, once per period.
    np.testing.assert_allclose(law.applied, [1.0] * 10)


def test_controller_sees_the_reference_of_each_sample() -> None:
    settings = load_simulation({"duration": 0.005})
    law = ConstantTorque(0.0)
    simulate(law, load_plant("nominal"), settings)
    assert [ref for _, ref in law.seen] == [reference(k * 1e-3) for k in range(5)]


def test_divergence_raises() -> None:
    settings = load_simulation({"duration": 0.01})
    with pytest.raises(FloatingPointError, match=r"diverged at t = 0\.000000"):
        simulate(ConstantTorque(float("nan")), load_plant("nominal"), settings)


def test_progress_reaches_one() -> None:
    fractions: list[float] = []
    settings = load_simulation({"duration": 0.04})
    simulate(ConstantTorque(0.0), load_plant("nominal"), settings, progress=fractions.append)
    assert fractions == sorted(fractions)
    np.testing.assert_allclose(fractions[-1], 1.0)


def test_csv_round_trip(tmp_path: Path) -> None:
    settings = load_simulation({"duration": 0.02})
    log = simulate(make_controller("asmc", 1e-3), load_plant("nominal"), settings)
    path = tmp_path / "run.csv"
    write_csv(log, str(path), RUN_COLUMNS)
    back = read_csv(str(path))
    assert tuple(back.columns) == RUN_COLUMNS
    np.testing.assert_allclose(back.control_period, log.control_period, rtol=1e-12)
    for name in RUN_COLUMNS:
        np.testing.assert_allclose(back[name], log[name], rtol=0, atol=0)


def test_csv_default_columns_are_the_simulate_contract(tmp_path: Path) -> None:
    settings = load_simulation({"duration": 0.005})
    log = simulate(make_controller("smc", 1e-3), load_plant("nominal"), settings)
    path = tmp_path / "run.csv"
    write_csv(log, str(path))
    header = path.read_text().splitlines()[0]
    assert header == "t,x,v,x_ref,v_ref,a_ref,e1,e2,s,u,K"
    assert len(read_csv(str(path))) == 5
