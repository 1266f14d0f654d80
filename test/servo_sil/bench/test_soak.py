"""The soak section's arithmetic (servo_sil.bench.soak): growth after the warm-up, per step."""

from __future__ import annotations

import os

from servo_sil.bench.soak import Sample, growth, rss_bytes, within_target


def test_growth_is_measured_from_the_warm_up_to_the_last_sample() -> None:
    samples = [
        Sample(0.0, 0, {"servo_graph": 90_000_000, "bag_recorder": 80_000_000}),
        Sample(10.0, 10_000, {"servo_graph": 96_000_000, "bag_recorder": 81_000_000}),
        Sample(20.0, 20_000, {"servo_graph": 96_400_000, "bag_recorder": 81_000_000}),
        Sample(310.0, 310_000, {"servo_graph": 100_000_000}),  # the recorder sample missing
    ]
    found = growth(samples, warm_up=10.0)
    assert set(found) == {"servo_graph"}  # a process must be in both samples
    g = found["servo_graph"]
    assert g["growth_bytes"] == 4_000_000 and g["steps"] == 300_000
    assert abs(g["bytes_per_step"] - 4_000_000 / 300_000) < 1e-9
    assert within_target(g)  # 3.8 MB: within 5 MB
    assert not within_target({"growth_bytes": 20 * 2**20, "bytes_per_step": 70.0})
    assert within_target({"growth_bytes": 20 * 2**20, "bytes_per_step": 64.0})
    assert growth(samples[:1], warm_up=10.0) == {}  # nothing after the warm-up to compare


def test_rss_of_a_live_and_a_gone_process() -> None:
    assert (rss_bytes(os.getpid()) or 0) > 1_000_000
    assert rss_bytes(2**22 + 12345) is None
