"""The soak section's arithmetic (servo_sil.bench.soak): growth after the warm-up, per step."""

from __future__ import annotations

import os

from servo_sil.bench.soak import Sample, growth, rss_bytes, within_target


def test_growth_is_measured_from_the_warm_up_to_the_last_sample() -> None:
    samples = [
        Sample(0.0, 0, {"servo_graph": 90_000_000, "bag_recorder": 80_000_000}),
        Sample(10.0, 10_000, {"servo_graph": 96_000_000, "bag_recorder": 81_000_000}),
        Sample(20.0, 20_000, {"servo_graph": 96_400_000, "bag_recorder": 81_000_000}),
        Sample(310.0, 310_000, {"servo_graph": 100_000_000}),
        Sample(311.0, 310_001, {"bag_recorder": 81_500_000}),  # the graph has exited
    ]
    found = growth(samples, warm_up=10.0, period=1e-3)
    g = found["servo_graph"]  # from its 10 s sample to the last that has it
    assert g["growth_bytes"] == 4_000_000 and g["steps"] == 300_000
    assert abs(g["bytes_per_step"] - 4_000_000 / 300_000) < 1e-9
    assert found["bag_recorder"]["growth_bytes"] == 500_000
    assert found["bag_recorder"]["steps"] == 300_001
    assert within_target(g)  # 3.8 MB: within 5 MB
    assert not within_target({"growth_bytes": 20 * 2**20, "bytes_per_step": 70.0})
    assert within_target({"growth_bytes": 20 * 2**20, "bytes_per_step": 64.0})
    assert growth(samples[:1], warm_up=10.0) == {}  # nothing after the warm-up
    # Lockstep runs faster than real time: the warm-up is simulated time, not wall time.
    assert growth(samples, warm_up=20.0, period=1e-3)["servo_graph"]["steps"] == 290_000
    # The final state (step 310,001 of a 310,000-step run) and the end figures come after.
    assert growth(samples, 10.0, 1e-3, steps=310_000)["bag_recorder"]["growth_bytes"] == 0


def test_rss_of_a_live_and_a_gone_process() -> None:
    assert (rss_bytes(os.getpid()) or 0) > 1_000_000
    assert rss_bytes(2**22 + 12345) is None
