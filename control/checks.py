"""Parameter validation, written once: every parameter dataclass checks its numeric fields with
:func:`check_numbers` from its ``__post_init__``, so the rules (a real number, not a bool, finite, and the bound)
and the message (``Class.field must be a finite number > 0, got -1``) are the same everywhere."""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Iterable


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
    ≥ 0 (``nonnegative``) or not one > 0 (``positive``). A bool is not a number here; numpy scalars are. A
    field holding a tuple (one figure per beacon, say) must be a non-empty tuple of such numbers."""
    for (bound, holds), names in zip(_BOUNDS, (finite, nonnegative, positive), strict=True):
        for name in names:
            v = getattr(obj, name)
            if isinstance(v, tuple):
                if not v or not all(_number(e, holds) for e in v):
                    raise error(f"{type(obj).__name__}.{name} must be a tuple of finite numbers{bound}, got {v!r}")
            elif not _number(v, holds):
                raise error(f"{type(obj).__name__}.{name} must be a finite number{bound}, got {v!r}")


def _number(v: object, holds: Callable[[float], bool]) -> bool:
    return (not isinstance(v, bool) and isinstance(v, numbers.Real) and math.isfinite(v)
            and holds(float(v)))  # fmt: skip
