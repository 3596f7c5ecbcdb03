"""Parameter validation, written once: every parameter dataclass checks its numeric fields with
:func:`check_numbers` from its ``__post_init__``, so the rules (a real number, not a bool, finite, and the bound)
and the message (``Class.field must be a finite number > 0, got -1``) are the same everywhere."""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable


def _any(v: float) -> bool:
    return True


def _nonnegative(v: float) -> bool:
    return v >= 0


def _positive(v: float) -> bool:
    return v > 0


_BOUNDS = (("", _any), (" ≥ 0", _nonnegative), (" > 0", _positive))


def check_numbers(
    obj: object,
    *,
    finite: Iterable[str] = (),
    nonnegative: Iterable[str] = (),
    positive: Iterable[str] = (),
    error: type[Exception] = ValueError,
) -> None:
    """Raise ``error`` naming the first field of ``obj`` that is not a finite real number (``finite``), not one
    ≥ 0 (``nonnegative``) or not one > 0 (``positive``). A bool is not a number here; numpy scalars are."""
    for (bound, holds), names in zip(_BOUNDS, (finite, nonnegative, positive), strict=True):
        for name in names:
            v = getattr(obj, name)
            if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v) or not holds(float(v)):
                raise error(f"{type(obj).__name__}.{name} must be a finite number{bound}, got {v!r}")
