"""One exception hierarchy for baornn_torch.

Every error the library raises on bad input is a :class:`BAORNNError`, so callers can catch one type.
Messages name the bad value and what is allowed, on one line. Subclasses also derive from the builtin
exception a Python user would expect (``ValueError`` for bad values), so generic handlers keep working.
"""

from __future__ import annotations

import math
from collections.abc import Iterable


class BAORNNError(Exception):
    """Base class of every error raised by baornn_torch."""


class ConfigError(BAORNNError, ValueError):
    """A configuration value is outside what is allowed (Λ < 0, tool length ≤ 0, unknown option...)."""


class ModelError(BAORNNError, ValueError):
    """The robot model cannot be built: missing or malformed URDF, unknown link, no movable joint."""


class ShapeError(BAORNNError, ValueError):
    """Tensor shapes, dtypes or devices of state, reference and RCM point do not fit together."""


class NonFiniteError(BAORNNError, ValueError):
    """A reference, RCM point or joint vector contains NaN or infinity."""


class SettleError(BAORNNError, RuntimeError):
    """The insertion (settling) phase found no valid start within its iteration cap."""


class InfeasiblePath(BAORNNError, RuntimeError):
    """The pre-flight check found a point of the reference path that no pose reaches through the incision."""


class RunInterrupted(BAORNNError, RuntimeError):
    """A run was stopped (signal or safety stop); partial results were written before this was raised."""


def require(condition: bool, error: type[BAORNNError], message: str) -> None:
    """Raise ``error(message)`` unless ``condition`` holds (a one-line guard for entry points)."""
    if not condition:
        raise error(message)


def finite_vector(name: str, value, size: int | None = 3) -> list[float]:
    """``value`` (any iterable of numbers: list, tuple, tensor, array) as floats, checked finite and of
    length ``size`` (None: any length); else a one-line ConfigError naming ``name``."""
    try:
        values = [float(v) for v in value]
    except (TypeError, ValueError):
        values = None
    if values is None or (size is not None and len(values) != size) or not all(math.isfinite(v) for v in values):
        shown = values if values is not None else list(value) if isinstance(value, Iterable) else value
        raise ConfigError(f"{name} must be {size or 'a list of'} finite numbers, got {shown}")
    return values
