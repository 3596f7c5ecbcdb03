"""Order-k polynomial approximation of the goal's stable manifold W^s (§III-E, eqs. 48–52), for σ₃.

Given a vector field h(x, y, θ) written on scalar components (so that it runs on :class:`control.taylor.Jet`),
typically f₁ = −H∇φ, and an equilibrium q* with one zero eigenvalue (the center direction of W^c) and two
non-zero ones (the tangent plane of W^s):

1. Df₁(q*) from order-1 jets. Footnote 11: its eigenvectors, sorted by |eigenvalue| descending, span the
   tangent plane; Gram–Schmidt gives e₁, e₂, and e₃ = e₁ × e₂ is the unit normal (so R = [e₁ e₂ e₃] is a
   rotation). Aligned coordinates are x = Rᵀ(q − q*), with the angle component of q − q* wrapped to (−π, π].
2. The aligned field ĥ(x) = Rᵀ h(q* + Rx) as order-k jets (eq. 50).
3. W^s ≈ {x₃ = ĝ_k(x₁, x₂)}, ĝ_k = Σ_{i+j≤k} γ_ij x₁^i x₂^j / (i! j!) (eq. 49). Invariance (eq. 52):
   r(x₁, x₂) = (∂ĝ/∂x₁ ĥ₁ + ∂ĝ/∂x₂ ĥ₂ − ĥ₃)(x₁, x₂, ĝ(x₁, x₂)) = 0 order by order. γ of orders 0 and 1 vanish
   by construction; the degree-n part of r is affine in the n + 1 unknowns γ_ij, i + j = n (the others fixed,
   the higher ones zero), with linear part γ ↦ Σₐ ∂ĝₙ/∂xₐ (Λx)ₐ − λ₃ĝₙ (Λ the in-plane block of RᵀDf₁R).
   The constant part is r's degree-n part with γₙ = 0; the linear part is built column by column from unit
   perturbations of r with ĥ replaced by its linear part (exact, and free of the cancellation that
   differencing the full r suffers when ĥ's high-order coefficients are large). The (n + 1) × (n + 1)
   system is singular only at a resonance iλ₁ + jλ₂ = λ₃ (never for f₁, whose in-plane eigenvalues are both
   < 0). The printed 3 × 3 system of §III-E is not used (docs/paper-corrections.md, misprint 4). A final check
   evaluates r with the solved γ and requires every order ≤ k to vanish to rounding.

G(q) = ĝ_k(x₁, x₂) − x₃ (eq. 48) with |∇G(q*)| = 1. Sign convention: e₃ is the unit normal of the tangent
plane whose largest-magnitude component is positive, so G decreases along e₃. For the unicycle with φ = ‖q‖²
that gives e₃ = +x and G = −(x + yθ/2 + yθ³/48 − yθ⁵/480 + …), minus the §III-F list. Only the zero set of G
matters for W^s; the sign s of σ₃ = sG (eq. 47) is chosen by ``control.sigma.destabilising_sign``
(misprint 6).
Units: q in (m, m, rad); x, G in the same mixed units (the aligned axes mix metres and radians).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from control.camera_map import as_poses, wrap_angle
from control.errors import ControlError
from control.taylor import MAX_ORDER, Jet, monomials, n_monomials

FloatArray = NDArray[np.float64]
Field = Callable[[Any, Any, Any], tuple[Any, Any, Any]]
"""A vector field on scalar components: ``field(x, y, θ) -> (h_x, h_y, h_θ)``; must accept Jets."""

# ‖h(q*)‖ above this fraction of max(1, ‖Df(q*)‖) means q* is not an equilibrium.
_EQUILIBRIUM_TOL = 1e-8
# |λ₃| above this fraction of |λ₂| means there is no center direction (W^s would not be 2-D at q*).
_CENTER_TOL = 1e-6
# |λ₁ − λ₂| below this fraction of |λ₁| (or a complex pair): the eigenvectors within the plane are
# arbitrary, and e₁ is taken as the projection of the world axis with the largest projection.
_DEGENERATE_TOL = 1e-6
# Smallest/largest singular value of an order-n system below this: singular (resonant) system.
_SINGULAR_TOL = 1e-10
# Post-solve check: eq. 52's residual at each order must be below this fraction of the size of its terms.
_RESIDUAL_TOL = 1e-10
# Orthonormality tolerance on a supplied rotation.
_ROTATION_TOL = 1e-9


class StableManifoldError(ControlError):
    """W^s cannot be approximated at this goal: not an equilibrium, no center direction, or resonance."""


def _term_table(gammas: Mapping[tuple[int, int], float]) -> tuple[FloatArray, FloatArray, FloatArray]:
    keys = sorted(k for k, v in gammas.items() if v != 0.0)
    i = np.array([k[0] for k in keys], dtype=float)
    j = np.array([k[1] for k in keys], dtype=float)
    c = np.array([gammas[k] / (math.factorial(k[0]) * math.factorial(k[1])) for k in keys], dtype=float)
    return i, j, c


@dataclass(frozen=True, eq=False)
class StableManifoldApprox:
    """W^s ≈ G⁻¹[0], G = ĝ_k(x₁, x₂) − x₃ (eq. 48) in aligned coordinates x = Rᵀ(q − q*) (module docstring).

    ``order`` k (degree of ĝ_k; k = 1 is the tangent plane), ``goal`` q* (3,) in (m, m, rad), ``rotation``
    R = [e₁ e₂ e₃] (3, 3) world ← aligned, ``gammas`` {(i, j): γ_ij} for all i + j ≤ k (eq. 49; missing keys
    count as 0), ``jacobian`` Df(q*) (3, 3) in world coordinates if known (diagnostic only).
    """

    order: int
    goal: FloatArray
    rotation: FloatArray
    gammas: Mapping[tuple[int, int], float]
    jacobian: FloatArray | None = None
    _terms: tuple[FloatArray, FloatArray, FloatArray] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if isinstance(self.order, bool) or not isinstance(self.order, (int, np.integer)):
            raise StableManifoldError(f"StableManifoldApprox.order must be an integer, got {self.order!r}")
        if not 1 <= int(self.order) <= MAX_ORDER:
            raise StableManifoldError(
                f"StableManifoldApprox.order must lie in [1, {MAX_ORDER}], got {self.order}"
            )
        object.__setattr__(self, "order", int(self.order))
        goal = np.array(self.goal, dtype=float)
        if goal.shape != (3,) or not np.isfinite(goal).all():
            raise StableManifoldError(
                f"StableManifoldApprox.goal must be a finite (3,) pose, got {self.goal!r}"
            )
        rot = np.array(self.rotation, dtype=float)
        if rot.shape != (3, 3) or not np.isfinite(rot).all():
            raise StableManifoldError(
                f"StableManifoldApprox.rotation must be a finite (3, 3) matrix, got {rot!r}"
            )
        if np.abs(rot.T @ rot - np.eye(3)).max() > _ROTATION_TOL or np.linalg.det(rot) < 0:
            raise StableManifoldError("StableManifoldApprox.rotation must be orthonormal with det +1")
        gammas: dict[tuple[int, int], float] = {}
        for key, value in dict(self.gammas).items():
            if (
                not isinstance(key, tuple)
                or len(key) != 2
                or not all(isinstance(v, (int, np.integer)) and v >= 0 for v in key)
                or key[0] + key[1] > self.order
            ):
                raise StableManifoldError(
                    f"StableManifoldApprox.gammas key {key!r} must be (i, j) with i, j ≥ 0 "
                    f"and i + j ≤ {self.order}"
                )
            if not np.isfinite(value):
                raise StableManifoldError(f"StableManifoldApprox.gammas[{key}] must be finite, got {value!r}")
            gammas[(int(key[0]), int(key[1]))] = float(value)
        for n in range(self.order + 1):
            for i in range(n + 1):
                gammas.setdefault((i, n - i), 0.0)
        jac = None
        if self.jacobian is not None:
            jac = np.array(self.jacobian, dtype=float)
            if jac.shape != (3, 3):
                raise StableManifoldError(f"StableManifoldApprox.jacobian must be (3, 3), got {jac.shape}")
            jac.setflags(write=False)
        goal.setflags(write=False)
        rot.setflags(write=False)
        object.__setattr__(self, "goal", goal)
        object.__setattr__(self, "rotation", rot)
        object.__setattr__(self, "jacobian", jac)
        object.__setattr__(self, "gammas", MappingProxyType(dict(sorted(gammas.items()))))
        object.__setattr__(self, "_terms", _term_table(self.gammas))

    # geometry ----------------------------------------------------------------------------------------------
    @property
    def normal(self) -> FloatArray:
        """e₃: the unit normal of the tangent plane of W^s at q* (world coordinates); ∇G(q*) = −e₃."""
        return self.rotation[:, 2].copy()

    @property
    def eigenvalues(self) -> NDArray[np.complex128] | None:
        """Eigenvalues of Df(q*) sorted by |λ| descending (the last is the center direction's ≈ 0)."""
        if self.jacobian is None:
            return None
        w = np.linalg.eigvals(self.jacobian)
        return w[np.argsort(-np.abs(w), kind="stable")].astype(np.complex128)

    def aligned(self, q: ArrayLike) -> FloatArray:
        """x = Rᵀ(q − q*), angle difference wrapped to (−π, π]; (3,) or (N, 3)."""
        poses, single = as_poses(q)
        d = poses - self.goal
        d[:, 2] = wrap_angle(d[:, 2])
        x = d @ self.rotation
        return x[0] if single else x

    def g_hat(self, x1: Any, x2: Any) -> Any:
        """ĝ_k(x₁, x₂) (eq. 49) on floats, arrays or Jets."""
        i, j, c = self._terms
        if isinstance(x1, Jet) or isinstance(x2, Jet):
            return _poly_parts(self.gammas, x1, x2)
        x1 = np.asarray(x1, dtype=float)
        x2 = np.asarray(x2, dtype=float)
        return np.sum(c * x1[..., None] ** i * x2[..., None] ** j, axis=-1)

    def surface_point(self, x12: ArrayLike) -> FloatArray:
        """The pose q* + R(x₁, x₂, ĝ_k(x₁, x₂)) on the approximate manifold, θ wrapped.

        (2,) → (3,), (N, 2) → (N, 3)."""
        a = np.asarray(x12, dtype=float)
        single = a.ndim == 1
        a = np.atleast_2d(a)
        if a.shape[1] != 2 or not np.isfinite(a).all():
            raise StableManifoldError(
                f"surface_point needs finite (2,) or (N, 2) coordinates, got {np.shape(x12)}"
            )
        x = np.column_stack([a, self.g_hat(a[:, 0], a[:, 1])])
        q = self.goal + x @ self.rotation.T
        q[:, 2] = wrap_angle(q[:, 2])
        return q[0] if single else q

    # G and its gradient ------------------------------------------------------------------------------------
    def G(self, q: ArrayLike) -> Any:
        """G(q) = ĝ_k(x₁, x₂) − x₃ (eq. 48): a float for q of shape (3,), an (N,) array for (N, 3)."""
        x = self.aligned(q)
        single = x.ndim == 1
        x = np.atleast_2d(x)
        g = self.g_hat(x[:, 0], x[:, 1]) - x[:, 2]
        return float(g[0]) if single else g

    def grad_G(self, q: ArrayLike) -> FloatArray:
        """∇G in world coordinates (∂/∂x, ∂/∂y, ∂/∂θ): R(∂ĝ/∂x₁, ∂ĝ/∂x₂, −1); (3,) or (N, 3)."""
        x = self.aligned(q)
        single = x.ndim == 1
        x = np.atleast_2d(x)
        i, j, c = self._terms
        x1, x2 = x[:, 0, None], x[:, 1, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            d1 = np.sum(np.where(i > 0, c * i * x1 ** np.maximum(i - 1, 0) * x2**j, 0.0), axis=-1)
            d2 = np.sum(np.where(j > 0, c * j * x1**i * x2 ** np.maximum(j - 1, 0), 0.0), axis=-1)
        grad_x = np.column_stack([d1, d2, -np.ones(len(x))])
        grad = grad_x @ self.rotation.T
        return grad[0] if single else grad

    def G_parts(self, x: Any, y: Any, theta: Any) -> Any:
        """G on scalar components (floats, arrays or Jets expanded near q*); angle difference wrapped."""
        d = (x - self.goal[0], y - self.goal[1], _wrap_parts(theta - self.goal[2]))
        r = self.rotation
        a = [d[0] * r[0, k] + d[1] * r[1, k] + d[2] * r[2, k] for k in range(3)]
        return _poly_parts(self.gammas, a[0], a[1]) - a[2]


def _wrap_parts(d: Any) -> Any:
    if isinstance(d, Jet):
        c = d.constant
        return d + (float(wrap_angle(c)) - c)
    w = wrap_angle(d)
    return float(w) if np.ndim(w) == 0 and not isinstance(d, np.ndarray) else w


def _poly_parts(gammas: Mapping[tuple[int, int], float], x1: Any, x2: Any) -> Any:
    """Σ γ_ij x₁^i x₂^j/(i! j!) with products only (works on Jets)."""
    nz = {k: v for k, v in gammas.items() if v != 0.0}
    if not nz:
        return 0.0 * x1
    pi = max(k[0] for k in nz)
    pj = max(k[1] for k in nz)
    p1: list[Any] = [1.0]
    for _ in range(pi):
        p1.append(p1[-1] * x1)
    p2: list[Any] = [1.0]
    for _ in range(pj):
        p2.append(p2[-1] * x2)
    total: Any = 0.0 * x1
    for (i, j), v in sorted(nz.items()):
        total = total + (v / (math.factorial(i) * math.factorial(j))) * (p1[i] * p2[j])
    return total


# ----------------------------------------------------------------------------------------------------------
# construction


def _evaluate_field(field_fn: Field, args: tuple[Jet, Jet, Jet], order: int) -> list[Jet]:
    try:
        out = field_fn(*args)
    except (TypeError, ValueError, ZeroDivisionError, FloatingPointError) as e:
        raise StableManifoldError(f"the vector field cannot be Taylor-expanded at the goal: {e}") from e
    out = tuple(out)
    if len(out) != 3:
        raise StableManifoldError(f"the vector field must return 3 components, got {len(out)}")
    jets = []
    for comp in out:
        if isinstance(comp, Jet):
            jets.append(comp)
        elif np.ndim(comp) == 0 and np.isfinite(comp):
            jets.append(Jet.constant_jet(float(comp), order))
        else:
            raise StableManifoldError(f"the vector field returned {comp!r}; it must work on scalar Jets")
    if min(j.order for j in jets) < order:
        raise StableManifoldError("the vector field lowered the order of the Taylor expansion")
    if not all(np.isfinite(j.coefficients).all() for j in jets):
        raise StableManifoldError("the Taylor expansion of the vector field at the goal is not finite")
    return [j.truncate(order) if j.order > order else j for j in jets]


def field_jacobian(field_fn: Field, goal: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """(h(q*) (3,), Dh(q*) (3, 3)) in world coordinates, exact, from order-1 jets."""
    q = np.asarray(goal, dtype=float)
    h = _evaluate_field(field_fn, Jet.variables(q, 1), 1)
    value = np.array([c.constant for c in h])
    jac = np.array([c.gradient() for c in h])
    return value, jac


def _canonical_sign(v: FloatArray) -> FloatArray:
    k = int(np.argmax(np.abs(v) > np.abs(v).max() * (1 - 1e-9)))  # first component of (near) largest size
    return v if v[k] > 0 else -v


def aligned_rotation(jacobian: ArrayLike) -> FloatArray:
    """R = [e₁ e₂ e₃] from Df(q*) (footnote 11): e₁, e₂ span the eigenvectors of the two largest |λ|.

    The plane is computed as the range of Df (its left null vector is e₃), which equals the span of those
    eigenvectors when the center eigenvalue is 0 and simple, and stays well conditioned when λ₁ ≈ λ₂. e₁ is
    the (Gram–Schmidt) eigenvector of λ₁, e₃ the normal, e₂ = e₃ × e₁. Signs are canonical: e₃ and (if λ₁, λ₂
    are distinct and real) e₁ have their largest-magnitude component positive. For λ₁ ≈ λ₂ or a complex
    pair, e₁ is the projection onto the plane of the first world axis with the largest projection.
    """
    jac = np.asarray(jacobian, dtype=float)
    w, v = np.linalg.eig(jac)
    order = np.argsort(-np.abs(w), kind="stable")
    w, v = w[order], v[:, order]
    scale = float(np.abs(w[0]))
    if scale == 0.0 or not np.abs(w[1]) > _CENTER_TOL * scale:
        raise StableManifoldError(
            f"Df(q*) has eigenvalues {np.round(w, 12).tolist()}: fewer than two non-zero ones, "
            "so the goal's stable manifold is not a surface"
        )
    if np.abs(w[2]) > _CENTER_TOL * np.abs(w[1]):
        raise StableManifoldError(
            f"Df(q*) has eigenvalues {np.round(w, 12).tolist()}: no zero eigenvalue (no center direction), "
            "so the goal is not on a center manifold of equilibria as §III-E assumes"
        )
    u, _, _ = np.linalg.svd(jac)
    e3 = _canonical_sign(u[:, 2] / np.linalg.norm(u[:, 2]))
    null = np.real(v[:, 2])
    if abs(float(e3 @ null)) < 1e-6 * np.linalg.norm(null):
        raise StableManifoldError("the center direction of Df(q*) lies in its range (a Jordan block at 0)")
    degenerate = abs(w[0] - w[1]) <= _DEGENERATE_TOL * scale or abs(w[0].imag) > _DEGENERATE_TOL * scale
    if degenerate:
        proj = np.eye(3) - np.outer(e3, e3)
        norms = np.linalg.norm(proj, axis=0)
        k = int(np.argmax(norms > norms.max() * (1 - 1e-9)))
        e1 = proj[:, k] / norms[k]
    else:
        v1 = np.real(v[:, 0])
        v1 = v1 - (v1 @ e3) * e3
        e1 = _canonical_sign(v1 / np.linalg.norm(v1))
    e2 = np.cross(e3, e1)
    return np.column_stack([e1, e2, e3])


class _Composer:
    """ĥ(x₁, x₂, ĝ(x₁, x₂)) and the invariance residual of eq. 52, for a fixed aligned jet ĥ of order k."""

    def __init__(self, h: list[Jet], order: int) -> None:
        self.order = order
        exps = monomials(order)
        self.index = {e: k for k, e in enumerate(exps)}
        self.size = n_monomials(order)
        # slices of ĥₐ by power of x₃: P_{a,l}(x₁, x₂) = Σ c_{ijl} x₁^i x₂^j
        self.src: list[np.ndarray] = []
        self.dst: list[np.ndarray] = []
        for l in range(order + 1):
            pairs = [(self.index[(i, j, l)], self.index[(i, j, 0)]) for (i, j, ll) in exps if ll == l]
            self.src.append(np.array([p[0] for p in pairs], dtype=np.intp))
            self.dst.append(np.array([p[1] for p in pairs], dtype=np.intp))
        self.h = [c.coefficients for c in h]
        linear = n_monomials(1)
        self.h_linear = [np.r_[np.zeros(1), c[1:linear], np.zeros(self.size - linear)] for c in self.h]

    def _slice(self, coeffs: FloatArray, l: int) -> Jet:
        c = np.zeros(self.size)
        c[self.dst[l]] = coeffs[self.src[l]]
        return Jet._new(c, self.order)

    def g_jets(self, gammas: Mapping[tuple[int, int], float], absolute: bool) -> tuple[Jet, Jet, Jet]:
        g, d1, d2 = (np.zeros(self.size) for _ in range(3))
        for (i, j), v in gammas.items():
            if v == 0.0:
                continue
            v = abs(v) if absolute else v
            f = math.factorial(i) * math.factorial(j)
            g[self.index[(i, j, 0)]] += v / f
            if i > 0:
                d1[self.index[(i - 1, j, 0)]] += v * i / f
            if j > 0:
                d2[self.index[(i, j - 1, 0)]] += v * j / f
        return Jet._new(g, self.order), Jet._new(d1, self.order), Jet._new(d2, self.order)

    def residual(self, gammas: Mapping[tuple[int, int], float], mode: str = "full") -> Jet:
        """Eq. 52's left side as a jet in (x₁, x₂). ``mode``: "full"; "linear" (ĥ replaced by its linear part:
        the exact linear operator acting on the highest order of ĝ); "magnitude" (|ĥ|, |γ| and all signs +,
        a bound on the size of the summed terms, for rounding tolerances)."""
        h = self.h_linear if mode == "linear" else self.h
        if mode == "magnitude":
            h = [np.abs(c) for c in h]
        g, d1, d2 = self.g_jets(gammas, absolute=mode == "magnitude")
        powers: list[Jet] = [Jet.constant_jet(1.0, self.order)]
        for _ in range(self.order // 2):  # ĝ = O(|x|²): ĝ^l is O(|x|^{2l})
            powers.append(powers[-1] * g)
        comp = []
        for a in range(3):
            total = self._slice(h[a], 0)
            for l in range(1, len(powers)):
                total = total + self._slice(h[a], l) * powers[l]
            comp.append(total)
        if mode == "magnitude":
            return d1 * comp[0] + d2 * comp[1] + comp[2]
        return d1 * comp[0] + d2 * comp[1] - comp[2]

    def degree_part(self, r: Jet, n: int) -> FloatArray:
        """Coefficients of x₁^i x₂^(n−i), i = n … 0."""
        return np.array([r.coefficient((i, n - i, 0)) for i in range(n, -1, -1)])


def approximate_stable_manifold(field_fn: Field, goal: ArrayLike, order: int) -> StableManifoldApprox:
    """σ₃'s G of order k (eqs. 48–52) for the field ``field_fn`` (e.g. f₁ = −H∇φ) at the equilibrium ``goal``.

    ``field_fn(x, y, θ) -> (h_x, h_y, h_θ)`` must run on :class:`Jet` components; ``goal`` (3,) (m, m, rad);
    ``order`` k ∈ [1, 8] is the degree of ĝ_k. Raises :class:`StableManifoldError` if the goal is not an
    equilibrium, Df(q*) lacks one zero and two non-zero eigenvalues, or an order's system is singular.
    """
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or not 1 <= order <= MAX_ORDER:
        raise StableManifoldError(f"order must be an integer in [1, {MAX_ORDER}], got {order!r}")
    order = int(order)
    q = np.asarray(goal, dtype=float)
    if q.shape != (3,) or not np.isfinite(q).all():
        raise StableManifoldError(f"goal must be a finite pose of shape (3,), got {np.shape(goal)}")
    value, jac = field_jacobian(field_fn, q)
    jscale = max(1.0, float(np.abs(jac).max()))
    if np.abs(value).max() > _EQUILIBRIUM_TOL * jscale:
        raise StableManifoldError(f"the goal {q.tolist()} is not an equilibrium: h(q*) = {value.tolist()}")
    rot = aligned_rotation(jac)

    # ĥ(x) = Rᵀ h(q* + Rx) as order-k jets in the aligned variables (eq. 50)
    xs = Jet.variables(np.zeros(3), order)
    world = [q[r] + rot[r, 0] * xs[0] + rot[r, 1] * xs[1] + rot[r, 2] * xs[2] for r in range(3)]
    hw = _evaluate_field(field_fn, (world[0], world[1], world[2]), order)
    h = [hw[0] * rot[0, a] + hw[1] * rot[1, a] + hw[2] * rot[2, a] for a in range(3)]
    comp = _Composer(h, order)

    gammas: dict[tuple[int, int], float] = {(0, 0): 0.0, (1, 0): 0.0, (0, 1): 0.0}
    r = comp.residual(gammas)
    low = max(float(np.abs(comp.degree_part(r, n)).max()) for n in (0, 1))
    if low > 1e-8 * jscale:
        raise StableManifoldError(f"the tangent plane is not invariant under Df(q*) (residual {low:.3g})")
    for n in range(2, order + 1):
        unknowns = [(i, n - i) for i in range(n, -1, -1)]
        for key in unknowns:
            gammas[key] = 0.0
        r0 = comp.degree_part(comp.residual(gammas), n)
        # The degree-n part of eq. 52 is r0 + A·c, c the monomial coefficients γ_ij/(i! j!) of degree n.
        # A is the linear operator c ↦ Σₐ ∂ĝₙ/∂xₐ (Λx)ₐ − λ₃ĝₙ; it comes from the linear part of ĥ alone, so
        # it is built from unit perturbations of the linearised residual (no cancellation against r0).
        cols = []
        for i, j in unknowns:
            unit = {(i, j): float(math.factorial(i) * math.factorial(j))}
            cols.append(comp.degree_part(comp.residual(unit, mode="linear"), n))
        a = np.column_stack(cols)
        sv = np.linalg.svd(a, compute_uv=False)
        if sv[0] == 0.0 or sv[-1] < _SINGULAR_TOL * sv[0]:
            lam = np.round(np.linalg.eigvals(jac), 9).tolist()
            raise StableManifoldError(
                f"order {n} of eq. 52 is singular (singular values {np.round(sv, 12).tolist()}): a resonance "
                f"i·λ₁ + j·λ₂ = λ₃ with i + j = {n} among the eigenvalues {lam} of Df(q*)"
            )
        sol, *_ = np.linalg.lstsq(a, -r0, rcond=None)
        for (i, j), c in zip(unknowns, sol, strict=True):
            gammas[(i, j)] = float(c * math.factorial(i) * math.factorial(j))
    # self-check: eq. 52 holds to rounding at every order ≤ k
    r = comp.residual(gammas)
    size = comp.residual(gammas, mode="magnitude")
    for n in range(order + 1):
        left = float(np.abs(comp.degree_part(r, n)).max())
        bound = _RESIDUAL_TOL * float(np.abs(comp.degree_part(size, n)).max()) + 1e-12 * jscale
        if left > bound:
            raise StableManifoldError(
                f"order {n}: eq. 52 is left with residual {left:.3g} after solving "
                f"(rounding bound {bound:.3g})"
            )
    return StableManifoldApprox(order=order, goal=q, rotation=rot, gammas=gammas, jacobian=jac)


def navigation_f1_field(nav: Any) -> Field:
    """f₁ = −H∇φ (eq. 16) of the unicycle for a navigation function with ``parts(x, y, θ) -> (φ, ∇φ…)``."""
    from control.fields import f1_parts

    def f1(x: Any, y: Any, th: Any) -> tuple[Any, Any, Any]:
        _, gx, gy, gt = nav.parts(x, y, th)
        return f1_parts(gx, gy, gt, th)

    return f1


def stable_manifold_for_navigation(nav: Any, order: int) -> StableManifoldApprox:
    """:func:`approximate_stable_manifold` of f₁ = −H∇φ at ``nav.goal``."""
    return approximate_stable_manifold(navigation_f1_field(nav), nav.goal, order)
