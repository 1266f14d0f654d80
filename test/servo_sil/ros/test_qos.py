"""Offer matching (servo_sil.ros.qos): one rule for the recorder, the player and topic echo/hz."""

from __future__ import annotations

import pytest
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

from servo_sil.ros.qos import Asked, Offer, keep_last, match_offers

RELIABLE_LATCHED = Offer(reliable=True, latched=True)
RELIABLE = Offer(reliable=True, latched=False)
BEST_EFFORT = Offer(reliable=False, latched=False)


def test_every_offer_must_agree() -> None:
    assert match_offers([RELIABLE_LATCHED, RELIABLE_LATCHED], BEST_EFFORT) == (
        match_offers([RELIABLE_LATCHED], BEST_EFFORT)
    )
    match = match_offers([RELIABLE_LATCHED, BEST_EFFORT], RELIABLE_LATCHED)
    assert (match.reliable, match.latched) == (False, False)
    assert len(match.warnings) == 2 and "RELIABLE" in match.warnings[0]
    match = match_offers([RELIABLE_LATCHED, RELIABLE], BEST_EFFORT)
    assert (match.reliable, match.latched) == (True, False)
    assert len(match.warnings) == 1 and "TRANSIENT_LOCAL" in match.warnings[0]


@pytest.mark.parametrize("without", [RELIABLE_LATCHED, RELIABLE, BEST_EFFORT])
def test_no_offer_takes_the_callers_choice(without: Offer) -> None:
    match = match_offers([], without)
    assert (match.reliable, match.latched, match.warnings) == (
        without.reliable,
        without.latched,
        (),
    )


def test_overrides_and_volatile_only() -> None:
    match = match_offers([BEST_EFFORT], BEST_EFFORT, Asked(reliability="reliable"))
    assert match.reliable and not match.warnings
    match = match_offers([RELIABLE_LATCHED], BEST_EFFORT, Asked(allow_transient_local=False))
    assert not match.latched and match.reliable and not match.warnings
    match = match_offers(
        [RELIABLE], BEST_EFFORT, Asked(durability="transient_local", allow_transient_local=False)
    )
    assert match.latched


def test_offers_from_the_graph_and_from_a_bag() -> None:
    profile = QoSProfile(
        depth=3,
        reliability=ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )
    assert Offer.of_profile(profile) == Offer(reliable=False, latched=True)
    record = {"reliability": "reliable", "durability": "volatile", "depth": 10}
    assert Offer.of_record(record) == RELIABLE


def test_keep_last_profile() -> None:
    profile = keep_last(match_offers([RELIABLE_LATCHED], BEST_EFFORT), 7)
    assert profile.history == HistoryPolicy.KEEP_LAST and profile.depth == 7
    assert profile.reliability == ReliabilityPolicy.RELIABLE
    assert profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert profile.liveliness == QoSProfile(depth=1).liveliness
    automatic = keep_last(match_offers([BEST_EFFORT], BEST_EFFORT), 1, automatic_liveliness=True)
    assert automatic.liveliness == LivelinessPolicy.AUTOMATIC
    assert automatic.reliability == ReliabilityPolicy.BEST_EFFORT
