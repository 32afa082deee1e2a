"""The few exception types of radar_lidar_loc.

Every message says what was wrong and what to do about it. The CLI turns any `RllError` into one
line on stderr and a non-zero exit; nodes log it (throttled) and count it in `/diagnostics`.
"""

from __future__ import annotations


class RllError(Exception):
    """Base class of all errors this package raises on purpose."""


class BadInputError(RllError, ValueError):
    """Input data (a file, a message, a parameter) does not have the expected form."""


class BadMapError(RllError):
    """A map store is missing, incomplete or corrupt."""


class BadWeightsError(RllError):
    """A weights file is missing, corrupt or does not fit the network."""
