"""Batched forward-mode dual numbers: exact directional derivatives of the control core's component maths.

``Dual(value, tangent)`` carries arrays of equal shape; every ``..._parts`` function of the core (written with
arithmetic and numpy ufuncs only) evaluated on Duals returns Duals whose tangent is the directional derivative
along the seed direction. The σ₂ heuristic (eq. 44, ∇ξᵀ f₂) is exactly such a derivative of ξ along f₂, so
it needs no Hessian formula and no finite differences.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np


def _split(a: Any) -> tuple[Any, Any]:
    if isinstance(a, Dual):
        return a.value, a.tangent
    return a, 0.0


class Dual:
    """value + ε·tangent with ε² = 0, vectorised over numpy arrays."""

    __slots__ = ("tangent", "value")
    __array_priority__ = 1000

    def __init__(self, value: Any, tangent: Any) -> None:
        self.value = np.asarray(value, dtype=float)
        self.tangent = np.asarray(tangent, dtype=float)

    def __repr__(self) -> str:
        return f"Dual({self.value!r}, {self.tangent!r})"

    # arithmetic -------------------------------------------------------------------------------------------
    def __add__(self, o: Any) -> Dual:
        ov, ot = _split(o)
        return Dual(self.value + ov, self.tangent + ot)

    __radd__ = __add__

    def __sub__(self, o: Any) -> Dual:
        ov, ot = _split(o)
        return Dual(self.value - ov, self.tangent - ot)

    def __rsub__(self, o: Any) -> Dual:
        ov, ot = _split(o)
        return Dual(ov - self.value, ot - self.tangent)

    def __mul__(self, o: Any) -> Dual:
        ov, ot = _split(o)
        return Dual(self.value * ov, self.tangent * ov + self.value * ot)

    __rmul__ = __mul__

    def __truediv__(self, o: Any) -> Dual:
        ov, ot = _split(o)
        q = self.value / ov
        return Dual(q, (self.tangent - q * ot) / ov)

    def __rtruediv__(self, o: Any) -> Dual:
        ov, ot = _split(o)
        q = ov / self.value
        return Dual(q, (ot - q * self.tangent) / self.value)

    def __neg__(self) -> Dual:
        return Dual(-self.value, -self.tangent)

    def __pow__(self, n: Any) -> Dual:
        if isinstance(n, Dual):
            raise TypeError("Dual ** Dual is not supported")
        return Dual(self.value**n, n * self.value ** (n - 1) * self.tangent)

    # numpy ufuncs ----------------------------------------------------------------------------------------
    def __array_ufunc__(self, ufunc: np.ufunc, method: str, *inputs: Any, **kwargs: Any) -> Any:
        handler = plain_call_handler(_UFUNCS, ufunc, method, kwargs)
        return NotImplemented if handler is None else handler(*inputs)


def plain_call_handler(table: Mapping[np.ufunc, Any], ufunc: np.ufunc, method: str, kwargs: Mapping[str, Any]) -> Any:
    """The handler in ``table`` of a plain ufunc call (``np.sin(x)``: no ``out=``, ``where=``, no ``.reduce``),
    or None: what ``__array_ufunc__`` of a number type (Dual, Jet) dispatches on."""
    if method != "__call__" or kwargs:
        return None
    return table.get(ufunc)


def _atan2(y: Any, x: Any) -> Dual:
    yv, yt = _split(y)
    xv, xt = _split(x)
    rr = xv * xv + yv * yv
    return Dual(np.arctan2(yv, xv), (xv * yt - yv * xt) / rr)


def _unary(f: Any, df: Any) -> Any:
    def apply(a: Any) -> Dual:
        av, at = _split(a)
        return Dual(f(av), df(av) * at)

    return apply


_UFUNCS: dict[np.ufunc, Any] = {
    np.add: lambda a, b: Dual(*_split(a)) + b if isinstance(a, Dual) else b + a,
    np.subtract: lambda a, b: a - b if isinstance(a, Dual) else Dual(*_split(a)) - b,
    np.multiply: lambda a, b: Dual(*_split(a)) * b,
    np.true_divide: lambda a, b: Dual(*_split(a)) / b,
    np.negative: lambda a: -a,
    np.power: lambda a, n: a**n,
    np.sin: _unary(np.sin, np.cos),
    np.cos: _unary(np.cos, lambda v: -np.sin(v)),
    np.sqrt: _unary(np.sqrt, lambda v: 0.5 / np.sqrt(v)),
    np.arcsin: _unary(np.arcsin, lambda v: 1.0 / np.sqrt(1.0 - v * v)),
    np.arctan: _unary(np.arctan, lambda v: 1.0 / (1.0 + v * v)),
    np.exp: _unary(np.exp, np.exp),
    np.log: _unary(np.log, lambda v: 1.0 / v),
    np.square: lambda a: a * a,
    np.arctan2: _atan2,
}
