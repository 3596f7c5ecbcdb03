"""The constrained system and its vector fields (§III-A): H (eq. 14), A (eq. 23), f₁ (16), f₂ (22), ξ (26).

General forms take B(q) as an array (N, 3, 2); the unicycle (eq. 11) has B = [B₁ B₂] with B₁ = (−sin θ, cos θ, 0),
B₂ = (0, 0, 1), orthonormal columns, so B† = Bᵀ, A = (cos θ, sin θ, 0) and H = I − AAᵀ. The ``*_parts`` forms are
the unicycle specialisation on components (float batches, duals, jets).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


# ---------------------------------------------------------------------------------------------------------
# general drift-free system q̇ = B(q)u (eq. 13)


def unicycle_B(theta: ArrayLike) -> FloatArray:
    """B(q) of the unicycle (eq. 11): columns B₁ = (−sin θ, cos θ, 0), B₂ = (0, 0, 1); shape (N, 3, 2)."""
    th = np.atleast_1d(np.asarray(theta, dtype=float))
    b = np.zeros((len(th), 3, 2))
    b[:, 0, 0] = -np.sin(th)
    b[:, 1, 0] = np.cos(th)
    b[:, 2, 1] = 1.0
    return b


def projection_H(B: ArrayLike) -> FloatArray:
    """H = B(BᵀB)⁻¹Bᵀ (eq. 14), the orthogonal projection onto im B; (N, 3, 3)."""
    b = np.asarray(B, dtype=float)
    btb = np.einsum("nij,nik->njk", b, b)
    h: FloatArray = np.einsum("nij,njk,nlk->nil", b, np.linalg.inv(btb), b)
    return h


def constraint_A(B: ArrayLike) -> FloatArray:
    """A = B₁ × B₂ / ‖B₁ × B₂‖ (eq. 23), the constraint co-vector A(q)ᵀq̇ = 0; (N, 3)."""
    b = np.asarray(B, dtype=float)
    a = np.cross(b[:, :, 0], b[:, :, 1])
    unit: FloatArray = a / np.linalg.norm(a, axis=1, keepdims=True)
    return unit


def f1_general(B: ArrayLike, grad: ArrayLike) -> FloatArray:
    """f₁ = −H∇φ (eq. 16) for any B."""
    f1: FloatArray = -np.einsum("nij,nj->ni", projection_H(B), np.asarray(grad, dtype=float))
    return f1


def f2_general(B: ArrayLike, grad: ArrayLike) -> FloatArray:
    """f₂ = A × ∇φ (eq. 22) for any B."""
    return np.cross(constraint_A(B), np.asarray(grad, dtype=float))


# ---------------------------------------------------------------------------------------------------------
# unicycle specialisation on components


def unicycle_A_parts(th: Any) -> tuple[Any, Any]:
    """Non-zero entries of A = (cos θ, sin θ, 0) (eq. 12)."""
    return np.cos(th), np.sin(th)


def f1_parts(gx: Any, gy: Any, gt: Any, th: Any) -> tuple[Any, Any, Any]:
    """f₁ = −H∇φ = −(∇φ − A(A·∇φ)) (eq. 16)."""
    c, s = unicycle_A_parts(th)
    ag = c * gx + s * gy
    return -(gx - c * ag), -(gy - s * ag), -gt


def f2_parts(gx: Any, gy: Any, gt: Any, th: Any) -> tuple[Any, Any, Any]:
    """f₂ = A × ∇φ = (sin θ ∂_θφ, −cos θ ∂_θφ, cos θ ∂_yφ − sin θ ∂_xφ) (eq. 22)."""
    c, s = unicycle_A_parts(th)
    return s * gt, -c * gt, c * gy - s * gx


def xi_parts(gx: Any, gy: Any, gt: Any, th: Any) -> Any:
    """ξ = ‖H∇φ‖²/‖∇φ‖² ∈ [0, 1] (eq. 26); 0 on the center manifold W^c, 1 where ∇φ ⊥ A."""
    c, s = unicycle_A_parts(th)
    ag = c * gx + s * gy
    gg = gx * gx + gy * gy + gt * gt
    return (gg - ag * ag) / gg


def escape_input(alpha1: float, alpha2: float) -> FloatArray:
    """u₃ = [α₁ α₂]ᵀ (eq. 39): a constant input to leave W^c; the constants must not both vanish."""
    if not (np.isfinite(alpha1) and np.isfinite(alpha2)) or (alpha1 == 0 and alpha2 == 0):
        raise ValueError(f"u₃ needs finite α₁, α₂ not both zero, got {alpha1}, {alpha2}")
    return np.array([float(alpha1), float(alpha2)])


def stack(parts: tuple[Any, ...]) -> FloatArray:
    """Stack component arrays into (N, len(parts))."""
    return np.stack([np.broadcast_to(p, np.shape(parts[0])) for p in parts], axis=-1)
