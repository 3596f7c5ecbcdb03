"""The hybrid controller of §III-C and the experimental controller of §IV-B, as pure functions.

Hybrid (continuous time): alternate f₁ (eq. 16) until ξ ≤ γ (the cone C_γ around W^c, eq. 33) and
f̄₂ = σf₂ (eq. 34) until ξ ≥ δ or σ crosses zero (docs/paper-corrections.md, misprint 10), stop in Q_ε = φ⁻¹[0, ε).
Inputs: u₁ = −B†∇φ (eq. 40), u₂ = σB†J(A)∇φ (eq. 41), escape u₃ (eq. 39) on W^c itself.

Experimental (§IV-B): f̂₂ = σJ(A)∇φ + β(φ* − φ)H∇φ (eq. 61, second line — the first line has the wrong sign,
misprint 3), u_p = B†[σJ(A) + β(φ* − φ)I]∇φ (eq. 63), then scaled to a discrete forward speed σ₀/‖f‖.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from numpy.typing import NDArray

from control.errors import ControlError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


class Mode(IntEnum):
    """Modes of the hybrid controller."""

    F1 = 1  # descend: f₁ = −H∇φ
    F2 = 2  # across: f̄₂ = σ f₂ on a level set
    DONE = 3  # inside the goal neighbourhood Q_ε
    FAILED = 4  # left Q or ran out of budget (simulation only)


@dataclass(frozen=True)
class HybridParams:
    """Switching thresholds of §III-C: γ < δ ≤ 1, goal set φ < ε."""

    gamma: float = 1e-3
    delta: float = 1.0
    epsilon: float = 1e-3
    beta: float = 0.0  # level regulation of the f̄₂ phase, eq. 61 (0: the pure φ-invariant f̄₂ of §III)
    phi_target: float = 0.0  # target level φ* of eq. 61; 0 means "the level at which the f̄₂ phase began"

    def __post_init__(self) -> None:
        if not (self.beta >= 0 and 0 <= self.phi_target < 1):
            raise ControlError(f"need β ≥ 0 and 0 ≤ φ* < 1, got β={self.beta}, φ*={self.phi_target}")
        if not 0 < self.gamma < self.delta <= 1:
            raise ControlError(f"need 0 < γ < δ ≤ 1, got γ={self.gamma}, δ={self.delta}")
        if not 0 < self.epsilon < 1:
            raise ControlError(f"need 0 < ε < 1, got ε={self.epsilon}")


def hybrid_transition(
    mode: IntArray,
    phi: FloatArray,
    xi: FloatArray,
    sigma_flipped: BoolArray,
    params: HybridParams,
) -> IntArray:
    """Next mode for each robot (vectorised). ``sigma_flipped``: σ changed sign since the f̄₂ phase began."""
    new = mode.copy()
    new[(mode == Mode.F1) & (xi <= params.gamma)] = Mode.F2
    leave_f2 = (mode == Mode.F2) & ((xi >= params.delta) | sigma_flipped)
    new[leave_f2] = Mode.F1
    active = (mode == Mode.F1) | (mode == Mode.F2)
    new[active & (phi < params.epsilon)] = Mode.DONE
    return new


def hybrid_inputs(grad: FloatArray, theta: FloatArray, sigma: FloatArray, mode: IntArray) -> FloatArray:
    """(u₁, u₂) per robot: eq. 40 in F1, eq. 41 in F2, zero otherwise. Unicycle B† = Bᵀ."""
    b1g = -np.sin(theta) * grad[:, 0] + np.cos(theta) * grad[:, 1]  # B₁·∇φ
    u = np.zeros((len(theta), 2))
    f1 = mode == Mode.F1
    u[f1, 0] = -b1g[f1]
    u[f1, 1] = -grad[f1, 2]
    f2 = mode == Mode.F2
    # B†J(A)∇φ = Bᵀ(A × ∇φ) = (−∂_θφ, B₁·∇φ)
    u[f2, 0] = -sigma[f2] * grad[f2, 2]
    u[f2, 1] = sigma[f2] * b1g[f2]
    return u


@dataclass(frozen=True)
class ExperimentalParams:
    """§IV-B: target level φ*, regulation gain β, discrete forward speeds σ₀ (m/s), turn-rate limit (rad/s).

    The speed scaling σ₀/‖f‖ uses the planar part of f (forward speed), docs/paper-corrections.md misprint 12.
    """

    beta: float = 2.0
    phi_target: float = 0.9
    speeds_mps: tuple[float, ...] = (0.1, 0.2)
    max_turn_radps: float = 0.6

    def __post_init__(self) -> None:
        if not self.beta >= 0:
            raise ControlError(f"β must be ≥ 0, got {self.beta}")
        if not 0 < self.phi_target < 1:
            raise ControlError(f"φ* must lie in (0, 1), got {self.phi_target}")
        if not self.speeds_mps or min(self.speeds_mps) <= 0:
            raise ControlError(f"speeds_mps must be positive, got {self.speeds_mps}")
        if not self.max_turn_radps > 0:
            raise ControlError(f"max_turn_radps must be > 0, got {self.max_turn_radps}")


def regulated_f2_inputs(
    grad: FloatArray, theta: FloatArray, phi: FloatArray, sigma_sign: FloatArray, params: ExperimentalParams
) -> FloatArray:
    """u_p = B†[σJ(A) + β(φ* − φ)I]∇φ (eq. 63), before discrete-speed scaling; (N, 2).

    Sign (eq. 62): the regulating part moves along +β(φ* − φ)H∇φ, so φ̇ = β(φ* − φ)‖H∇φ‖² + (noise):
    below the target φ rises, above it φ falls. ``sigma_sign`` is ±1 (or σ itself).
    """
    b1g = -np.sin(theta) * grad[:, 0] + np.cos(theta) * grad[:, 1]
    reg = params.beta * (params.phi_target - phi)
    u1 = -sigma_sign * grad[:, 2] + reg * b1g
    u2 = sigma_sign * b1g + reg * grad[:, 2]
    return np.stack([u1, u2], axis=-1)


def discrete_speed_scaling(u: FloatArray, speed_mps: float, max_turn_radps: float) -> FloatArray:
    """σ(x) = σ₀/‖f(x)‖ (§IV-B) with ‖f‖ the forward-speed part |u₁|; the turn rate scales alike and is clipped.

    Where u₁ = 0 (pure rotation) the robot turns at the clipped rate. Returns (N, 2).
    """
    u = np.atleast_2d(u)
    mag = np.abs(u[:, 0])
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(mag > 1e-12, speed_mps / mag, 0.0)
    out = u * scale[:, None]
    rot_only = mag <= 1e-12
    out[rot_only, 1] = np.clip(u[rot_only, 1] * 1e6, -max_turn_radps, max_turn_radps)
    # Keep the direction of (u₁, u₂) when the turn rate saturates: shrink both.
    over = np.abs(out[:, 1]) > max_turn_radps
    if over.any():
        shrink = max_turn_radps / np.abs(out[over, 1])
        out[over] *= shrink[:, None]
    return out
