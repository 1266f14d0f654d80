"""The live view: the graph's topics and parameters over the Foxglove WebSocket protocol.

It needs the package's ``live`` extra (``pip install 'servo_sil[live]'``); without it the rest
of the package works and the live commands say what to install.
"""

from __future__ import annotations

import importlib.util

#: The distributions of the ``live`` extra (pyproject.toml) and the module each one provides.
LIVE_EXTRA = {"foxglove-sdk": "foxglove", "websockets": "websockets"}


def missing_live_extra() -> list[str]:
    """The distributions of the ``live`` extra that are not installed."""
    return [name for name, module in LIVE_EXTRA.items() if importlib.util.find_spec(module) is None]


def live_extra_problem(what: str) -> str | None:
    """Why ``what`` cannot run here (the ``live`` extra is missing), or None."""
    missing = missing_live_extra()
    if not missing:
        return None
    return (
        f"{what} needs the live extra ({', '.join(missing)} not installed):"
        " pip install 'servo_sil[live]' (from a checkout: pip install '.[live]'; ./sil has it)"
    )


def require_live_extra(what: str) -> None:
    """Raise a one-line error when the ``live`` extra is missing."""
    from servo_sil.errors import SilError

    if (problem := live_extra_problem(what)) is not None:
        raise SilError(problem)
