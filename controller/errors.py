"""Typed errors of the control stack. Every message names the offending field."""

from __future__ import annotations


class SeikoError(Exception):
    """Base class of the errors raised by ``controller``."""


class CommandError(SeikoError, ValueError):
    """An operator command was refused; the state is unchanged.

    ``field`` is a dotted path to the offending input (``"push.normal_force"``).
    """

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}" if field else message)
        self.field = field
        self.message = message

    @property
    def reason(self) -> str:
        """The message without the field (the name this attribute had first)."""
        return self.message


class SensorError(SeikoError, ValueError):
    """A sensor frame was rejected (non-finite, wrong size, not a unit quaternion); nothing was
    updated from it. ``field`` is a dotted path (``"measurements.wrenches.left_foot"``)."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field = field
        self.reason = message


class SolverError(SeikoError):
    """A QP did not return a usable solution. The caller holds its last safe state."""


def check_finite(field: str, value, size: int | None = None):
    """Return ``value`` as a float array, or raise :class:`CommandError` naming ``field``."""
    import numpy as np

    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise CommandError(field, f"not a number or a list of numbers: {value!r}") from None
    if size is not None and arr.shape != (size,):
        raise CommandError(field, f"expected {size} numbers, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise CommandError(field, "must be finite (NaN or inf given)")
    return arr
