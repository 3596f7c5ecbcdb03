"""control.checks.check_numbers: the one parameter validator."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from control.checks import check_numbers


@dataclass
class P:
    a: object = 1.0
    b: object = 0.0
    c: object = 2


def test_accepts_numbers_within_their_bounds_numpy_scalars_included() -> None:
    check_numbers(P(), finite=("a",), nonnegative=("b",), positive=("a", "c"))
    check_numbers(P(a=np.float64(-3.0), b=np.int64(0)), finite=("a",), nonnegative=("b",))


@pytest.mark.parametrize(
    ("value", "kind", "bound"),
    [
        (math.nan, "finite", ""),
        (math.inf, "finite", ""),
        (True, "finite", ""),
        ("1", "finite", ""),
        (-1e-12, "nonnegative", " ≥ 0"),
        (0.0, "positive", " > 0"),
        (-math.inf, "positive", " > 0"),
    ],
)
def test_refuses_with_the_class_field_bound_and_value(value: object, kind: str, bound: str) -> None:
    with pytest.raises(ValueError) as e:
        check_numbers(P(a=value), **{kind: ("a",)})
    assert str(e.value) == f"P.a must be a finite number{bound}, got {value!r}"


def test_raises_the_callers_error_type_at_the_first_bad_field() -> None:
    class BadError(ValueError):
        pass

    with pytest.raises(BadError, match=r"P\.b must be a finite number > 0, got 0\.0"):
        check_numbers(P(), positive=("a", "b", "c"), error=BadError)
