"""Truncated multivariate Taylor series ("jets") in three variables, for σ₃ (§III-E, eqs. 48–52).

A :class:`Jet` of order K is a polynomial in the displacements (dx₁, dx₂, dx₃) from an expansion point,

    a(x) = Σ_{i+j+l ≤ K} c_{ijl} dx₁^i dx₂^j dx₃^l,   c_{ijl} = ∂^{i+j+l}a / (∂x₁^i ∂x₂^j ∂x₃^l) / (i! j! l!),

with all terms of total degree > K dropped. Arithmetic on jets is arithmetic on truncated power series, so
evaluating any function written with ``+ − * / **`` and numpy ufuncs on jets ``Jet.variable(i, qᵢ, K)`` gives
its exact Taylor coefficients at q up to order K (to rounding). The control core's ``..._parts`` functions
(``control.camera_map``, ``control.navigation``, ``control.fields``) are written that way.

Elementary functions f(a) are expanded with the univariate Taylor coefficients of f at the constant term a₀,
composed with the nilpotent part u = a − a₀ (u^{K+1} = 0): f(a) = Σₙ f⁽ⁿ⁾(a₀)/n! · uⁿ (Horner, K products).

Coefficients are float64 and scalar (one expansion point per jet; no batching). Monomials are stored in
graded order (all of degree 0, then 1, …), so a lower order's series is a prefix of the coefficient vector.
Jets of different orders combine to the lower order. Units: whatever the caller's variables carry.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cache
from numbers import Real
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from control.dual import plain_call_handler
from control.errors import ControlError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

MAX_ORDER = 8
"""Highest supported truncation order K (165 monomials; products cost ~3000 multiply-adds)."""

N_VARIABLES = 3


class TaylorDomainError(ControlError):
    """An elementary function was asked for its series where it is not analytic (log 0, √0, arcsin ±1, …)."""


# ----------------------------------------------------------------------------------------------------------
# index and multiplication tables


@dataclass(frozen=True)
class _Tables:
    order: int
    exponents: IntArray  # (N, 3) exponents (i, j, l) in graded order
    degree: IntArray  # (N,) total degree
    index: dict[tuple[int, int, int], int]
    factorial_weight: FloatArray  # (N,) i! j! l!
    mul_left: IntArray  # pairs (a, b) → c with deg a + deg b ≤ K: c[k] += a[i] b[j]
    mul_right: IntArray
    mul_out: IntArray
    start_of_degree: IntArray  # (K + 2,) first index of each degree; start_of_degree[K + 1] = N

    @property
    def size(self) -> int:
        return len(self.degree)


def n_monomials(order: int) -> int:
    """Number of monomials x₁^i x₂^j x₃^l with i + j + l ≤ order: C(order + 3, 3)."""
    return math.comb(order + N_VARIABLES, N_VARIABLES)


def _check_order(order: Any) -> int:
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)):
        raise ValueError(f"Jet order must be an integer in [0, {MAX_ORDER}], got {order!r}")
    if not 0 <= int(order) <= MAX_ORDER:
        raise ValueError(f"Jet order must lie in [0, {MAX_ORDER}], got {order}")
    return int(order)


@cache
def _tables(order: int) -> _Tables:
    exps: list[tuple[int, int, int]] = []
    starts = []
    for d in range(order + 1):
        starts.append(len(exps))
        for i in range(d, -1, -1):
            for j in range(d - i, -1, -1):
                exps.append((i, j, d - i - j))
    starts.append(len(exps))
    e = np.array(exps, dtype=np.intp)
    deg = e.sum(axis=1)
    index = {m: k for k, m in enumerate(exps)}
    base = order + 1
    code = np.full(base**3, -1, dtype=np.intp)
    code[(e[:, 0] * base + e[:, 1]) * base + e[:, 2]] = np.arange(len(exps))
    grid_a, grid_b = np.meshgrid(np.arange(len(exps)), np.arange(len(exps)), indexing="ij")
    a, b = grid_a.ravel(), grid_b.ravel()
    keep = deg[a] + deg[b] <= order
    a, b = a[keep], b[keep]
    s = e[a] + e[b]
    out = code[(s[:, 0] * base + s[:, 1]) * base + s[:, 2]]
    fw = np.array([math.factorial(i) * math.factorial(j) * math.factorial(l) for i, j, l in exps])
    return _Tables(order, e, deg, index, fw, a, b, out, np.array(starts, dtype=np.intp))


def monomials(order: int) -> list[tuple[int, int, int]]:
    """Exponents (i, j, l) of the coefficient vector of a jet of this order, in storage order."""
    return [tuple(int(v) for v in row) for row in _tables(_check_order(order)).exponents]  # type: ignore[misc]


# ----------------------------------------------------------------------------------------------------------
# univariate Taylor coefficients of f(a₀ + t), t → 0, up to degree n


def _umul(a: FloatArray, b: FloatArray, n: int) -> FloatArray:
    return np.convolve(a, b)[: n + 1]


def _udiv(a: FloatArray, b: FloatArray, n: int) -> FloatArray:
    """Coefficients of a(t)/b(t) up to tⁿ (b₀ ≠ 0)."""
    a = np.pad(a[: n + 1], (0, max(0, n + 1 - len(a))))
    b = np.pad(b[: n + 1], (0, max(0, n + 1 - len(b))))
    q = np.zeros(n + 1)
    for k in range(n + 1):
        q[k] = (a[k] - np.dot(q[:k], b[k:0:-1])) / b[0]
    return q


def _upow(d: FloatArray, p: float, n: int) -> FloatArray:
    """Coefficients of d(t)^p up to tⁿ (d₀ > 0), J. C. P. Miller's recurrence."""
    d = np.pad(d[: n + 1], (0, max(0, n + 1 - len(d))))
    s = np.zeros(n + 1)
    s[0] = d[0] ** p
    for k in range(1, n + 1):
        m = np.arange(1, k + 1)
        s[k] = np.sum((p * m - (k - m)) * d[m] * s[k - m]) / (k * d[0])
    return s


def _integrate(deriv: FloatArray, c0: float, n: int) -> FloatArray:
    """Series of F with F(a₀) = c0 and F' = deriv (coefficients up to tⁿ⁻¹)."""
    out = np.zeros(n + 1)
    out[0] = c0
    out[1:] = deriv[:n] / np.arange(1, n + 1)
    return out


def _inv_factorials(n: int) -> FloatArray:
    return np.array([1.0 / math.factorial(k) for k in range(n + 1)])


def _series_sin(a0: float, n: int) -> FloatArray:
    cyc = np.array([np.sin(a0), np.cos(a0), -np.sin(a0), -np.cos(a0)])
    return cyc[np.arange(n + 1) % 4] * _inv_factorials(n)


def _series_cos(a0: float, n: int) -> FloatArray:
    cyc = np.array([np.cos(a0), -np.sin(a0), -np.cos(a0), np.sin(a0)])
    return cyc[np.arange(n + 1) % 4] * _inv_factorials(n)


def _series_exp(a0: float, n: int) -> FloatArray:
    return float(np.exp(a0)) * _inv_factorials(n)


def _series_log(a0: float, n: int) -> FloatArray:
    if not a0 > 0:
        raise TaylorDomainError(f"log needs a positive constant term, got {a0}")
    k = np.arange(1, n + 1)
    return np.concatenate([[np.log(a0)], (-1.0) ** (k + 1) / (k * a0**k)])


def _series_power(a0: float, p: float, n: int) -> FloatArray:
    """(a₀ + t)^p for real p: a₀^p Σ binom(p, k) (t/a₀)^k."""
    if not a0 > 0:
        raise TaylorDomainError(f"a non-integer power ({p}) needs a positive constant term, got {a0}")
    c = np.ones(n + 1)
    for k in range(1, n + 1):
        c[k] = c[k - 1] * (p - k + 1) / k
    return float(np.power(a0, p)) * c / a0 ** np.arange(n + 1)


def _series_sqrt(a0: float, n: int) -> FloatArray:
    if not a0 > 0:
        raise TaylorDomainError(f"sqrt needs a positive constant term (√ is not analytic at 0), got {a0}")
    c = _series_power(a0, 0.5, n)
    c[0] = np.sqrt(a0)
    return c


def _series_arctan(a0: float, n: int) -> FloatArray:
    deriv = _udiv(np.array([1.0]), np.array([1.0 + a0 * a0, 2.0 * a0, 1.0]), n)
    return _integrate(deriv, float(np.arctan(a0)), n)


def _series_arcsin(a0: float, n: int) -> FloatArray:
    if not -1.0 < a0 < 1.0:
        raise TaylorDomainError(f"arcsin/arccos need a constant term in (−1, 1), got {a0}")
    deriv = _upow(np.array([1.0 - a0 * a0, -2.0 * a0, -1.0]), -0.5, n)
    return _integrate(deriv, float(np.arcsin(a0)), n)


def _series_arccos(a0: float, n: int) -> FloatArray:
    c = -_series_arcsin(a0, n)
    c[0] = np.arccos(a0)
    return c


def _series_tan(a0: float, n: int) -> FloatArray:
    if np.cos(a0) == 0.0:
        raise TaylorDomainError(f"tan is not analytic at {a0}")
    c = _udiv(_series_sin(a0, n), _series_cos(a0, n), n)
    c[0] = np.tan(a0)
    return c


def _series_sinh(a0: float, n: int) -> FloatArray:
    k = np.arange(n + 1)
    return np.where(k % 2 == 0, float(np.sinh(a0)), float(np.cosh(a0))) * _inv_factorials(n)


def _series_cosh(a0: float, n: int) -> FloatArray:
    k = np.arange(n + 1)
    return np.where(k % 2 == 0, float(np.cosh(a0)), float(np.sinh(a0))) * _inv_factorials(n)


def _series_tanh(a0: float, n: int) -> FloatArray:
    c = _udiv(_series_sinh(a0, n), _series_cosh(a0, n), n)
    c[0] = np.tanh(a0)
    return c


def _series_reciprocal(a0: float, n: int) -> FloatArray:
    if a0 == 0.0:
        raise ZeroDivisionError("Jet division by a series whose constant term is 0")
    k = np.arange(n + 1)
    return (-1.0) ** k / a0 ** (k + 1)


# ----------------------------------------------------------------------------------------------------------
# the jet


def _is_scalar(v: Any) -> bool:
    if isinstance(v, (Real, np.number)) and not isinstance(v, (bool, np.bool_, complex, np.complexfloating)):
        return True
    return isinstance(v, np.ndarray) and v.ndim == 0 and v.dtype.kind in "iuf"


class Jet:
    """Truncated Taylor series in (dx₁, dx₂, dx₃) of order ``order`` (see the module docstring).

    Build variables with :meth:`variable` / :meth:`variables`, then compute with ``+ − * / **`` and numpy
    ufuncs (sin, cos, tan, arcsin, arccos, arctan, arctan2, sqrt, exp, log, sinh, cosh, tanh, hypot, square,
    absolute, …). Plain floats, numpy scalars and 0-d arrays mix freely on either side. Comparisons and
    ``float(jet)`` raise ``TypeError``: branching on a series would silently drop its derivatives.
    """

    __slots__ = ("_c", "_order")
    __array_priority__ = 1000.0

    def __init__(self, coefficients: ArrayLike, order: int) -> None:
        order = _check_order(order)
        c = np.array(coefficients, dtype=float).reshape(-1)
        if c.shape != (n_monomials(order),):
            raise ValueError(
                f"a Jet of order {order} has {n_monomials(order)} coefficients, "
                f"got shape {np.shape(coefficients)}"
            )
        self._c = c
        self._order = order

    @classmethod
    def _new(cls, c: FloatArray, order: int) -> Jet:
        j = object.__new__(cls)
        j._c = c
        j._order = order
        return j

    # construction ------------------------------------------------------------------------------------------
    @classmethod
    def variable(cls, index: int, value: float, order: int) -> Jet:
        """xᵢ = value + dxᵢ for index i ∈ {0, 1, 2} (x, y, θ in the control core)."""
        order = _check_order(order)
        if index not in (0, 1, 2):
            raise ValueError(f"Jet variable index must be 0, 1 or 2, got {index!r}")
        c = np.zeros(n_monomials(order))
        c[0] = float(value)
        if order >= 1:
            e = [0, 0, 0]
            e[index] = 1
            c[_tables(order).index[tuple(e)]] = 1.0  # type: ignore[index]
        return cls._new(c, order)

    @classmethod
    def variables(cls, point: ArrayLike, order: int) -> tuple[Jet, Jet, Jet]:
        """The three variables expanded at ``point`` (3,)."""
        p = np.asarray(point, dtype=float).reshape(-1)
        if p.shape != (3,):
            raise ValueError(f"Jet.variables needs a point of shape (3,), got {np.shape(point)}")
        return cls.variable(0, p[0], order), cls.variable(1, p[1], order), cls.variable(2, p[2], order)

    @classmethod
    def constant_jet(cls, value: float, order: int) -> Jet:
        """The constant series ``value``."""
        order = _check_order(order)
        c = np.zeros(n_monomials(order))
        c[0] = float(value)
        return cls._new(c, order)

    @classmethod
    def from_coefficients(cls, coefficients: dict[tuple[int, int, int], float], order: int) -> Jet:
        """Build a jet from {(i, j, l): c_ijl}; every key must have i + j + l ≤ order."""
        order = _check_order(order)
        t = _tables(order)
        c = np.zeros(t.size)
        for key, value in coefficients.items():
            c[t.index[_check_multi_index(key, order)]] = float(value)
        return cls._new(c, order)

    # inspection --------------------------------------------------------------------------------------------
    @property
    def order(self) -> int:
        """Truncation order K: terms of total degree > K are dropped."""
        return self._order

    @property
    def coefficients(self) -> FloatArray:
        """Copy of the coefficient vector, in the storage order of :func:`monomials`."""
        return self._c.copy()

    @property
    def constant(self) -> float:
        """Value at the expansion point."""
        return float(self._c[0])

    def coefficient(self, multi_index: Sequence[int]) -> float:
        """Taylor coefficient c_ijl of dx₁^i dx₂^j dx₃^l."""
        return float(self._c[_tables(self._order).index[_check_multi_index(multi_index, self._order)]])

    def derivative(self, multi_index: Sequence[int]) -> float:
        """∂^{i+j+l}/∂x₁^i∂x₂^j∂x₃^l at the expansion point (= coefficient · i! j! l!)."""
        i, j, l = _check_multi_index(multi_index, self._order)
        return self.coefficient((i, j, l)) * math.factorial(i) * math.factorial(j) * math.factorial(l)

    def gradient(self) -> FloatArray:
        """First derivatives (3,) at the expansion point."""
        return np.array([self.derivative(e) for e in ((1, 0, 0), (0, 1, 0), (0, 0, 1))])

    def homogeneous(self, degree: int) -> dict[tuple[int, int, int], float]:
        """{(i, j, l): c_ijl} for the terms of total degree ``degree``."""
        if not 0 <= degree <= self._order:
            raise ValueError(f"degree must lie in [0, {self._order}], got {degree}")
        t = _tables(self._order)
        lo, hi = t.start_of_degree[degree], t.start_of_degree[degree + 1]
        return {tuple(int(v) for v in t.exponents[k]): float(self._c[k]) for k in range(lo, hi)}  # type: ignore[misc]

    def truncate(self, order: int) -> Jet:
        """The same series truncated to a lower order."""
        order = _check_order(order)
        if order > self._order:
            raise ValueError(f"cannot raise the order of a Jet from {self._order} to {order}")
        return Jet._new(self._c[: n_monomials(order)].copy(), order)

    def partial(self, index: int) -> Jet:
        """∂/∂xᵢ as a jet of order K − 1 (its degree-K terms would need degree K + 1 of self)."""
        if index not in (0, 1, 2):
            raise ValueError(f"Jet variable index must be 0, 1 or 2, got {index!r}")
        if self._order == 0:
            raise ValueError("the partial derivative of an order-0 Jet is unknown")
        t = _tables(self._order)
        lo = _tables(self._order - 1)
        out = np.zeros(lo.size)
        for k, e in enumerate(t.exponents):
            if e[index] > 0:
                f = e.copy()
                f[index] -= 1
                out[lo.index[(int(f[0]), int(f[1]), int(f[2]))]] += e[index] * self._c[k]
        return Jet._new(out, self._order - 1)

    def evaluate(self, displacement: ArrayLike) -> FloatArray | np.float64:
        """The polynomial at displacement(s) dx of shape (3,) or (N, 3) from the expansion point: a scalar for
        one displacement of shape (3,), an array of N values for shape (N, 3)."""
        d = np.asarray(displacement, dtype=float)
        single = d.ndim == 1
        d = np.atleast_2d(d)
        if d.shape[1] != 3:
            raise ValueError(f"displacement must have shape (3,) or (N, 3), got {np.shape(displacement)}")
        e = _tables(self._order).exponents
        terms = d[:, None, 0] ** e[:, 0] * d[:, None, 1] ** e[:, 1] * d[:, None, 2] ** e[:, 2]
        v: FloatArray = terms @ self._c
        return v[0] if single else v

    def __repr__(self) -> str:
        t = _tables(self._order)
        parts = []
        for k in np.flatnonzero(self._c)[:12]:
            i, j, l = t.exponents[k]
            mono = "".join(f"·x{n + 1}" + (f"^{p}" if p > 1 else "") for n, p in enumerate((i, j, l)) if p)
            parts.append(f"{self._c[k]:.6g}{mono}")
        more = " + …" if np.count_nonzero(self._c) > 12 else ""
        return f"Jet(order={self._order}: {' + '.join(parts) or '0'}{more})"

    def __float__(self) -> float:
        raise TypeError("a Jet is a series, not a float; use .constant for its value")

    def __bool__(self) -> bool:
        raise TypeError("the truth value of a Jet is undefined (do not branch on a series)")

    __hash__ = None  # type: ignore[assignment]

    # arithmetic ------------------------------------------------------------------------------------------
    def _coerce(self, other: Any) -> tuple[FloatArray, float | None, int] | None:
        """(own coefficients, scalar or None, common order), or None if ``other`` is not supported."""
        if isinstance(other, Jet):
            order = min(self._order, other._order)
            return self._c[: n_monomials(order)], None, order
        if _is_scalar(other):
            return self._c, float(other), self._order
        return None

    @staticmethod
    def _other_coeffs(other: Jet, order: int) -> FloatArray:
        return other._c[: n_monomials(order)]

    def _plus(self, other: Any, sign: float) -> Jet:
        """self + sign·other, sign ±1 (exact: a − b is a + (−b) in IEEE arithmetic)."""
        co = self._coerce(other)
        if co is None:
            return NotImplemented  # type: ignore[no-any-return]  # (mypy allows it only in dunder methods)
        c, s, order = co
        if s is None:
            return Jet._new(c + sign * self._other_coeffs(other, order), order)
        out = c.copy()
        out[0] += sign * s
        return Jet._new(out, order)

    def __add__(self, other: Any) -> Jet:
        return self._plus(other, 1.0)

    __radd__ = __add__

    def __sub__(self, other: Any) -> Jet:
        return self._plus(other, -1.0)

    def __rsub__(self, other: Any) -> Jet:
        co = self._coerce(other)
        if co is None:
            return NotImplemented
        c, s, order = co
        out = -c
        out[0] += s
        return Jet._new(out, order)

    def __mul__(self, other: Any) -> Jet:
        co = self._coerce(other)
        if co is None:
            return NotImplemented
        c, s, order = co
        if s is not None:
            return Jet._new(c * s, order)
        return Jet._new(_mul(c, self._other_coeffs(other, order), order), order)

    __rmul__ = __mul__

    def __truediv__(self, other: Any) -> Jet:
        co = self._coerce(other)
        if co is None:
            return NotImplemented
        c, s, order = co
        if s is not None:
            if s == 0.0:
                raise ZeroDivisionError("Jet division by zero")
            return Jet._new(c / s, order)
        d = self._other_coeffs(other, order)
        r = _apply_series(d, order, _series_reciprocal(float(d[0]), order))
        out = _mul(c, r, order)
        out[0] = c[0] / d[0]  # the exactly rounded quotient, as the float code computes it
        return Jet._new(out, order)

    def __rtruediv__(self, other: Any) -> Jet:
        co = self._coerce(other)
        if co is None:
            return NotImplemented
        c, s, order = co
        assert s is not None  # a reflected division has a scalar (never a Jet) on the left
        out = _apply_series(c, order, _series_reciprocal(float(c[0]), order)) * s
        out[0] = s / c[0]
        return Jet._new(out, order)

    def __neg__(self) -> Jet:
        return Jet._new(-self._c, self._order)

    def __pos__(self) -> Jet:
        return Jet._new(self._c.copy(), self._order)

    def __pow__(self, p: Any) -> Jet:
        if isinstance(p, Jet):
            return _exp(p * _log(self))
        if not _is_scalar(p):
            return NotImplemented
        pf = float(p)
        if pf.is_integer():
            return _int_power(self, int(pf))
        out = _apply_series(self._c, self._order, _series_power(self.constant, pf, self._order))
        out[0] = np.power(self._c[0], pf)
        return Jet._new(out, self._order)

    def __rpow__(self, base: Any) -> Jet:
        if not _is_scalar(base):
            return NotImplemented
        b = float(base)
        if not b > 0:
            raise TaylorDomainError(f"base ** Jet needs a positive base, got {b}")
        out = _exp(self * math.log(b))
        out._c[0] = np.power(b, self._c[0])
        return out

    # numpy -----------------------------------------------------------------------------------------------
    def __array_ufunc__(self, ufunc: np.ufunc, method: str, *inputs: Any, **kwargs: Any) -> Any:
        handler = plain_call_handler(_UFUNCS, ufunc, method, kwargs)
        if handler is None or not all(isinstance(v, Jet) or _is_scalar(v) for v in inputs):
            return NotImplemented
        args = [v if isinstance(v, Jet) else float(v) for v in inputs]
        return handler(*args)


def _check_multi_index(multi_index: Sequence[int], order: int) -> tuple[int, int, int]:
    try:
        i, j, l = (int(v) for v in multi_index)
    except (TypeError, ValueError):
        raise ValueError(f"multi-index must be three non-negative integers, got {multi_index!r}") from None
    if min(i, j, l) < 0 or i + j + l > order:
        raise ValueError(f"multi-index {(i, j, l)} needs 0 ≤ i, j, l and i + j + l ≤ order {order}")
    return i, j, l


def _mul(a: FloatArray, b: FloatArray, order: int) -> FloatArray:
    t = _tables(order)
    # numpy's stub types bincount as NDArray[intp]; with float weights it returns float64
    return np.bincount(t.mul_out, weights=a[t.mul_left] * b[t.mul_right], minlength=t.size)  # type: ignore[return-value]


def _apply_series(c: FloatArray, order: int, series: FloatArray) -> FloatArray:
    """Σₙ seriesₙ uⁿ with u = c − c₀ (nilpotent), by Horner; returns coefficients."""
    u = c.copy()
    u[0] = 0.0
    out = np.zeros_like(c)
    out[0] = series[order]
    for n in range(order - 1, -1, -1):
        out = _mul(out, u, order)
        out[0] += series[n]
    return out


def _unary(series: Callable[[float, int], FloatArray]) -> Callable[[Jet], Jet]:
    def apply(a: Jet) -> Jet:
        return Jet._new(_apply_series(a._c, a._order, series(float(a._c[0]), a._order)), a._order)

    return apply


_sin = _unary(_series_sin)
_cos = _unary(_series_cos)
_exp = _unary(_series_exp)
_log = _unary(_series_log)
_sqrt = _unary(_series_sqrt)
_arctan = _unary(_series_arctan)
_arcsin = _unary(_series_arcsin)
_arccos = _unary(_series_arccos)
_tan = _unary(_series_tan)
_sinh = _unary(_series_sinh)
_cosh = _unary(_series_cosh)
_tanh = _unary(_series_tanh)


def _int_power(a: Jet, n: int) -> Jet:
    if n < 0:
        return 1.0 / _int_power(a, -n)
    result: Jet = Jet.constant_jet(1.0, a._order)
    base = a
    while n:
        if n & 1:
            result = result * base
        n >>= 1
        if n:
            base = base * base
    return result


def _as_jet(v: Jet | float, order: int) -> Jet:
    return v if isinstance(v, Jet) else Jet.constant_jet(v, order)


def _arctan2(y: Jet | float, x: Jet | float) -> Jet:
    """atan2(y, x) = atan2(y₀, x₀) + arctan((x₀y − y₀x)/(x₀x + y₀y)); the quotient has no constant term."""
    order = min(v.order for v in (y, x) if isinstance(v, Jet))
    yj, xj = _as_jet(y, order), _as_jet(x, order)
    y0, x0 = yj.constant, xj.constant
    if y0 == 0.0 and x0 == 0.0:
        raise TaylorDomainError("arctan2 is not analytic at (0, 0)")
    w = (x0 * yj - y0 * xj) / (x0 * xj + y0 * yj)
    out = _arctan(w)
    out._c[0] = np.arctan2(y0, x0)
    return out


def _hypot(a: Jet | float, b: Jet | float) -> Jet:
    order = min(v.order for v in (a, b) if isinstance(v, Jet))
    aj, bj = _as_jet(a, order), _as_jet(b, order)
    out = _sqrt(aj * aj + bj * bj)
    out._c[0] = np.hypot(aj.constant, bj.constant)
    return out


def _absolute(a: Jet) -> Jet:
    if a.constant == 0.0:
        raise TaylorDomainError("absolute value is not analytic where the constant term is 0")
    return a if a.constant > 0 else -a


def _power(a: Jet | float, p: Jet | float) -> Jet:
    if isinstance(a, Jet):
        return a**p
    return p.__rpow__(a)


def _binary(op: Callable[[Any, Any], Any]) -> Callable[[Any, Any], Jet]:
    return op


_UFUNCS: dict[np.ufunc, Callable[..., Jet]] = {
    np.add: _binary(lambda a, b: a + b if isinstance(a, Jet) else b.__radd__(a)),
    np.subtract: _binary(lambda a, b: a - b if isinstance(a, Jet) else b.__rsub__(a)),
    np.multiply: _binary(lambda a, b: a * b if isinstance(a, Jet) else b.__rmul__(a)),
    np.true_divide: _binary(lambda a, b: a / b if isinstance(a, Jet) else b.__rtruediv__(a)),
    np.power: _power,
    np.float_power: _power,
    np.arctan2: _arctan2,
    np.hypot: _hypot,
    np.negative: lambda a: -a,
    np.positive: lambda a: +a,
    np.square: lambda a: a * a,
    np.absolute: _absolute,
    np.reciprocal: lambda a: 1.0 / a,
    np.sin: _sin,
    np.cos: _cos,
    np.tan: _tan,
    np.arcsin: _arcsin,
    np.arccos: _arccos,
    np.arctan: _arctan,
    np.sinh: _sinh,
    np.cosh: _cosh,
    np.tanh: _tanh,
    np.sqrt: _sqrt,
    np.exp: _exp,
    np.log: _log,
}


def jet_of(function: Callable[..., Any], point: ArrayLike, order: int) -> Any:
    """Evaluate ``function(x, y, θ)`` on the jets of the variables at ``point``; returns what it returns."""
    return function(*Jet.variables(point, order))
