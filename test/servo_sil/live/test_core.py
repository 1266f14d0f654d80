"""Pure parts of the live view: parameter names, thinning, addresses, value fitting."""

from __future__ import annotations

import pytest

from servo_sil.live.core import (
    RateLimiter,
    coerce_value,
    is_loopback,
    parameter_name,
    split_parameter_name,
)


def test_parameter_names_round_trip_as_foxglove_bridge_writes_them() -> None:
    assert parameter_name("servo_simulator", "active_controller") == (
        "/servo_simulator.active_controller"
    )
    assert split_parameter_name("/servo_simulator.active_controller") == (
        "/servo_simulator",
        "active_controller",
    )
    # Parameter names may hold dots, node names do not.
    assert split_parameter_name("/bag_recorder.qos_overrides./clock.depth") == (
        "/bag_recorder",
        "qos_overrides./clock.depth",
    )
    for bad in ("active_controller", "/node.", ".x", "/.x", ""):
        with pytest.raises(ValueError, match=r"/node\.parameter"):
            split_parameter_name(bad)


def test_rate_limiter_sends_every_tenth_of_1khz_at_100hz() -> None:
    limiter = RateLimiter(100.0)
    sent = [k for k in range(1000) if limiter.allow("/a", k * 1_000_000)]
    assert len(sent) == 100
    assert sent[:3] == [0, 10, 20]
    # Per topic: another topic has its own grid; a slow topic passes whole.
    assert all(limiter.allow("/slow", k * 50_000_000) for k in range(20))
    # After a pause the grid restarts at the next message.
    assert limiter.allow("/a", 5_000_000_000 + 3)
    assert not limiter.allow("/a", 5_000_000_000 + 9_000_000)
    assert all(RateLimiter(0.0).allow("/a", 0) for _ in range(5))  # 0: no thinning
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="max_rate"):
            RateLimiter(bad)


def test_loopback_addresses() -> None:
    assert all(is_loopback(a) for a in ("127.0.0.1", "127.3.2.1", "::1", "localhost"))
    assert not any(is_loopback(a) for a in ("0.0.0.0", "::", "198.18.0.1", "example.org"))


def test_values_fit_the_parameter_type_only_where_lossless() -> None:
    double, double_array, integer, string = 3, 8, 2, 4
    assert coerce_value(2, double) == 2.0 and isinstance(coerce_value(2, double), float)
    assert coerce_value([1, 2.5], double_array) == [1.0, 2.5]
    assert coerce_value(2, integer) == 2 and isinstance(coerce_value(2, integer), int)
    assert coerce_value(True, double) is True  # left for the node to refuse
    assert coerce_value("smc", string) == "smc"
    assert coerce_value(3, None) == 3
