"""Errors of the bag tools; each says what is wrong with which bag and what to do about it."""

from __future__ import annotations

from servo_sil.errors import SilError


class BagError(SilError):
    """A bag cannot be written, read or repaired."""


class BagWriterError(BagError):
    """Writing a bag failed (target exists, unknown topic, settings not JSON, disk error)."""


class BagReaderError(BagError):
    """A bag is missing, not finalised, or not readable."""
