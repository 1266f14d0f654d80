"""The typed run statistics record."""

from __future__ import annotations

import json

from servo_sim.multiplexer import MuxStatistics, SwitchRecord
from servo_sim.run_statistics import RunStatistics, TimingSummary


def test_round_trip_and_flat_keys() -> None:
    record = RunStatistics(
        node="servo_simulator",
        clock_mode="realtime",
        steps=1000,
        samples_published=1000,
        simulated_seconds=1.0,
        wall_seconds=0.5,
        active_controller="smc",
        layout="composed",
        mux=MuxStatistics(
            commands_on_time=990,
            commands_late=10,
            switches=[SwitchRecord(5, 0.005, "smc", "set_parameters")],
        ),
        command_latency=TimingSummary(1000, 1e-5, 2e-5, 5e-5, 1e-3, 3e-5),
        clock_published=101,
    )
    data = json.loads(json.dumps(record.to_json()))
    assert data["commands_on_time"] == 990 and data["real_time_factor"] == 2.0
    assert data["command_latency_s"]["p99"] == 5e-5 and data["publish_lateness_s"] is None
    again = RunStatistics.from_json(data)
    assert again == record
    assert again.on_time_share == 0.99
