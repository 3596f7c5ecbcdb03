"""Heuristic substitutes for σ (§III-E): σ₁ divergence (eq. 43), σ₂ ξ-ascent (eq. 44), σ₃ stable-manifold (eqs. 46–47).

Each σ is a callable ``sigma(q, grad) -> (N,)`` on poses (N, 3) and their gradients ∇φ (N, 3); f̄₂ = σ f₂ (eq. 34).
Only the sign of σ matters to the simulator (it integrates sign(σ)·f₂ by arc length), its zero set is where the
f̄₂ phase ends (docs/paper-corrections.md, misprint 10).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import j0, j1

from control.dual import Dual
from control.fields import f1_parts, f2_parts, xi_parts
from control.navigation import NavigationFunction

FloatArray = NDArray[np.float64]


def f2_rows(q: FloatArray, grad: FloatArray) -> FloatArray:
    """f₂ (eq. 22) at each pose, as rows (N, 3), from the poses and their gradients ∇φ."""
    return np.stack(f2_parts(grad[:, 0], grad[:, 1], grad[:, 2], q[:, 2]), axis=-1)


class Sigma(Protocol):
    @property
    def name(self) -> str: ...

    def __call__(self, q: FloatArray, grad: FloatArray) -> FloatArray: ...


class ManifoldFunction(Protocol):
    """An implicit function G with G⁻¹[0] ≈ W^s (eq. 48)."""

    def G(self, q: ArrayLike) -> FloatArray: ...


@dataclass(frozen=True)
class DivergenceSigma:
    """σ₁ = div f₂ = (∇ × A)ᵀ∇φ (eq. 43); for the unicycle ∇ × A = (−cos θ, −sin θ, 0), so σ₁ = −A·∇φ."""

    name: str = "sigma1"

    def __call__(self, q: FloatArray, grad: FloatArray) -> FloatArray:
        th = q[:, 2]
        return -(np.cos(th) * grad[:, 0] + np.sin(th) * grad[:, 1])


@dataclass(frozen=True)
class XiAscentSigma:
    """σ₂ = ∇ξᵀf₂ (eq. 44), computed exactly as the derivative of ξ along f₂ with dual numbers."""

    nav: NavigationFunction
    name: str = "sigma2"

    def __call__(self, q: FloatArray, grad: FloatArray) -> FloatArray:
        v = f2_rows(q, grad)
        x, y, t = (Dual(q[:, i], v[:, i]) for i in range(3))
        _, gx, gy, gt = self.nav.parts(x, y, t)
        sigma: FloatArray = xi_parts(gx, gy, gt, t).tangent
        return sigma


@dataclass(frozen=True)
class ManifoldSigma:
    """σ₃b = s·G (eq. 47), s = ±1 chosen so that f̄₂ destabilises W^c (docs/paper-corrections.md, misprint 6)."""

    manifold: ManifoldFunction
    sign: float
    name: str = "sigma3"

    def __call__(self, q: FloatArray, grad: FloatArray) -> FloatArray:
        return self.sign * self.manifold.G(q)


@dataclass(frozen=True)
class ManifoldGradientSigma:
    """σ₃a = −∇(G²)ᵀf₂ = −2G∇Gᵀf₂ (eq. 46): drives G² down along f₂; needs ``grad_G``."""

    manifold: Any
    name: str = "sigma3a"

    def __call__(self, q: FloatArray, grad: FloatArray) -> FloatArray:
        f2 = f2_rows(q, grad)
        sigma: FloatArray = -2.0 * self.manifold.G(q) * np.einsum("ni,ni->n", self.manifold.grad_G(q), f2)
        return sigma


@dataclass(frozen=True)
class NormExactManifold:
    """The exact stable manifold of f₁ for φ = ‖q‖², goal 0 (docs/paper-corrections.md, misprint 5).

    G(q) = J₀(θ)·l − J₁(θ)·s with l = x cos θ + y sin θ, s = −x sin θ + y cos θ; near 0, G ≈ x + yθ/2 + ….
    """

    def G(self, q: ArrayLike) -> FloatArray:
        q = np.atleast_2d(np.asarray(q, dtype=float))
        x, y, th = q.T
        c, s_ = np.cos(th), np.sin(th)
        g: FloatArray = j0(th) * (x * c + y * s_) - j1(th) * (-x * s_ + y * c)
        return g


def f1_jacobian_at(nav: NavigationFunction, q: ArrayLike) -> FloatArray:
    """Df₁(q) (3, 3), exact, by dual numbers (used for the center direction at the goal)."""
    q = np.asarray(q, dtype=float).reshape(3)
    cols = []
    for j in range(3):
        e = np.zeros(3)
        e[j] = 1.0
        x, y, t = (Dual(np.array([q[i]]), np.array([e[i]])) for i in range(3))
        _, gx, gy, gt = nav.parts(x, y, t)
        f = f1_parts(gx, gy, gt, t)
        cols.append([fi.tangent[0] for fi in f])
    return np.array(cols).T


def center_direction(nav: NavigationFunction) -> FloatArray:
    """Unit tangent of the center manifold W^c at the goal: the null vector of Df₁(q*) = −HD²φ (eq. 18)."""
    jac = f1_jacobian_at(nav, nav.goal)
    w, v = np.linalg.eig(jac)
    i = int(np.argmin(np.abs(w)))
    d = np.real(v[:, i])
    unit: FloatArray = d / np.linalg.norm(d)
    return unit


def destabilising_sign(nav: NavigationFunction, manifold: ManifoldFunction, scale: float = 1e-3) -> float:
    """s of eq. 47: near W^c the signs of div f₂ (σ₁) and G must match (checked on both sides of the goal).

    The rule is a limit at the goal: along W^c, G is odd in the offset h while div f₂ = a·h + b·h² + … has an
    even part, which for some goals dominates already at h ~ 10⁻³ and makes the two sides disagree. So the
    sides are probed at ``scale``, then 10× and 100× closer, and the first scale where all four probes agree
    decides; only when none does is the goal refused.
    """
    v0 = center_direction(nav)
    div = DivergenceSigma()
    tried: list[list[float]] = []
    for k in (1.0, 0.1, 0.01):
        signs: list[float] = []
        for h in (scale * k, -scale * k, 0.3 * scale * k, -0.3 * scale * k):
            q = (nav.goal + h * v0)[None, :]
            _, grad, ok = nav.evaluate(q)
            if not ok[0]:
                continue
            signs.append(float(np.sign(div(q, grad)[0] * manifold.G(q)[0])))
        if signs and len(set(signs)) == 1 and signs[0] != 0:
            return signs[0]
        tried.append(signs)
    raise ValueError(f"cannot choose the sign of σ₃: inconsistent signs {tried} near the goal (offsets {scale:g} "
                     f"to {scale * 0.01:g})")  # fmt: skip
