"""Offer matching: the QoS a subscriber (or a replaying publisher) takes so that every publisher's
offer connects.

One rule, used by the recorder, the player and ``servo-sil topic``: reliable only when every offer
is reliable, transient-local only when every offer is (so a latched message published before the
subscriber joined still arrives), keep-last ``depth``. Offers come either from the live graph
(:meth:`Offer.of_profile`) or from a bag's ``offered_qos_profiles`` records
(:meth:`Offer.of_record`). rclpy is imported only when a profile is built or read.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rclpy.qos import QoSProfile


@dataclass(frozen=True)
class Offer:
    """What one publisher offers, as far as matching goes."""

    reliable: bool
    latched: bool

    @classmethod
    def of_profile(cls, profile: QoSProfile) -> Offer:
        """The offer of an rclpy profile (``TopicEndpointInfo.qos_profile``)."""
        from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

        return cls(
            reliable=profile.reliability == ReliabilityPolicy.RELIABLE,
            latched=profile.durability == DurabilityPolicy.TRANSIENT_LOCAL,
        )

    @classmethod
    def of_record(cls, record: Mapping[str, Any]) -> Offer:
        """The offer of a bag's ``offered_qos_profiles`` entry (``reliability: reliable``...)."""
        return cls(
            reliable=record.get("reliability") == "reliable",
            latched=record.get("durability") == "transient_local",
        )


@dataclass(frozen=True)
class Match:
    """The chosen policies and, for mixed offers, what was given up."""

    reliable: bool
    latched: bool
    warnings: tuple[str, ...] = ()


@dataclass(frozen=True)
class Asked:
    """What a subscriber asks for beyond the offers (nothing: :data:`NOTHING_ASKED`).

    Attributes
    ----------
    reliability, durability : str, optional
        ``reliable``/``best_effort`` and ``volatile``/``transient_local`` override the choice.
    allow_transient_local : bool
        False: volatile whatever is offered (a subscriber that wants only new messages).
    """

    reliability: str | None = None
    durability: str | None = None
    allow_transient_local: bool = True


NOTHING_ASKED = Asked()


def match_offers(
    offers: Sequence[Offer], without_offers: Offer, asked: Asked = NOTHING_ASKED
) -> Match:
    """The policies that match every offer.

    Parameters
    ----------
    offers : sequence of Offer
        One per publisher (or per recorded offer).
    without_offers : Offer
        The choice when there is no offer at all.
    asked : Asked
        What the subscriber asks for over the offers.
    """
    warnings: list[str] = []
    durability = asked.durability
    if durability is None and not asked.allow_transient_local:
        durability = "volatile"
    use_reliable = _policy(
        asked.reliability,
        "reliable",
        [o.reliable for o in offers],
        without_offers.reliable,
        warnings,
    )
    use_latched = _policy(
        durability, "transient_local", [o.latched for o in offers], without_offers.latched, warnings
    )
    return Match(use_reliable, use_latched, tuple(warnings))


#: The DDS names of each policy's two choices: the one asked for, the fallback.
_POLICY_NAMES = {
    "reliable": ("RELIABLE", "BEST_EFFORT"),
    "transient_local": ("TRANSIENT_LOCAL", "VOLATILE"),
}


def _policy(
    override: str | None,
    wanted: str,
    offered: Sequence[bool],
    without_offers: bool,
    warnings: list[str],
) -> bool:
    """Whether to take ``wanted`` (``reliable``, ``transient_local``): the ``override`` when
    there is one, else what every offer agrees on (:func:`_agreed`)."""
    if override is not None:
        return override == wanted
    policy, fallback = _POLICY_NAMES[wanted]
    return _agreed(offered, without_offers, policy, fallback, warnings)


def _agreed(
    offered: Sequence[bool], without_offers: bool, policy: str, fallback: str, warnings: list[str]
) -> bool:
    """True when every offer has ``policy`` (``without_offers`` when there is none); a warning
    when only some have it (the subscriber then takes ``fallback``, so that every one connects)."""
    if not offered:
        return without_offers
    if any(offered) and not all(offered):
        warnings.append(
            f"some, but not all, publishers offer {policy}; subscribing {fallback} so that"
            " every publisher connects"
        )
    return all(offered)


def keep_last(match: Match, depth: int, automatic_liveliness: bool = False) -> QoSProfile:
    """The keep-last ``depth`` profile of a match (liveliness AUTOMATIC when asked)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile

    extra = {"liveliness": LivelinessPolicy.AUTOMATIC} if automatic_liveliness else {}
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=_reliability(match.reliable),
        durability=(
            DurabilityPolicy.TRANSIENT_LOCAL if match.latched else DurabilityPolicy.VOLATILE
        ),
        **extra,
    )


def _reliability(reliable: bool) -> Any:
    from rclpy.qos import ReliabilityPolicy

    return ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT
