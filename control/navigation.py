"""Navigation functions (§II-B, §III-F, §III-G) pulled back to SE(2) with analytic gradients (eq. 9).

Each navigation function offers
- ``parts(x, y, θ) -> (φ, ∂φ/∂x, ∂φ/∂y, ∂φ/∂θ)`` on scalar components, valid inside Q, written with arithmetic
  and numpy ufuncs only, so it runs on float batches, dual numbers (σ₂) and Taylor jets (σ₃);
- ``inside(q)`` — the configuration space Q as a boolean mask;
- ``evaluate(q) -> (φ, ∇φ, inside)`` — vectorised; outside Q, φ = 1 and ∇φ = NaN (callers must check);
- ``value(q)`` / ``gradient(q)`` — strict versions that raise :class:`InvalidPoseError` outside Q.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from control.camera_map import (
    Landmark,
    as_poses,
    camera_jacobian_parts,
    camera_map,
    camera_map_parts,
    single_beacon_jacobian_parts,
    single_beacon_map,
    single_beacon_parts,
    wrap_angle,
)
from control.errors import ControlError, InvalidPoseError

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


def zeta_d_from_distance(baseline_m: float, d_max_m: float) -> float:
    """ζ_d = 2 arcsin(d_b / 2d_max) (§II-B): the apparent angle of the landmark at the distance limit."""
    if not (baseline_m > 0 and d_max_m > 0 and np.isfinite(baseline_m) and np.isfinite(d_max_m)):
        raise ControlError(f"need finite d_b > 0 and d_max > 0, got d_b={baseline_m}, d_max={d_max_m}")
    if baseline_m >= 2 * d_max_m:
        raise ControlError(f"d_max = {d_max_m} m must exceed half the baseline d_b = {baseline_m} m")
    return float(2.0 * np.arcsin(baseline_m / (2.0 * d_max_m)))


class NavigationFunction:
    """Shared vectorised evaluation on top of ``parts`` and ``inside``."""

    goal: FloatArray

    def parts(self, x: Any, y: Any, th: Any) -> tuple[Any, Any, Any, Any]:
        raise NotImplementedError

    def inside(self, q: ArrayLike) -> BoolArray:
        raise NotImplementedError

    def evaluate(self, q: ArrayLike) -> tuple[FloatArray, FloatArray, BoolArray]:
        """(φ (N,), ∇φ (N, 3), inside (N,)) for poses (N, 3); φ = 1 and ∇φ = NaN outside Q."""
        poses, _ = as_poses(q)
        ok = self.inside(poses)
        phi = np.ones(len(poses))
        grad = np.full((len(poses), 3), np.nan)
        if ok.any():
            p = poses[ok]
            with np.errstate(divide="ignore", invalid="ignore"):
                v, gx, gy, gt = self.parts(p[:, 0], p[:, 1], p[:, 2])
            phi[ok] = v
            grad[ok] = np.stack([gx, gy, gt], axis=-1)
        return phi, grad, ok

    def _strict(self, q: ArrayLike) -> tuple[FloatArray, FloatArray, bool]:
        poses, single = as_poses(q)
        phi, grad, ok = self.evaluate(poses)
        if not ok.all():
            rows = np.flatnonzero(~ok).tolist()
            raise InvalidPoseError(f"poses in rows {rows[:10]} lie outside the configuration space Q")
        return phi, grad, single

    def value(self, q: ArrayLike) -> FloatArray | float:
        """φ(q); raises outside Q."""
        phi, _, single = self._strict(q)
        return float(phi[0]) if single else phi

    def gradient(self, q: ArrayLike) -> FloatArray:
        """∇φ(q) = Dcᵀ∇φ̄ (eq. 9); raises outside Q."""
        _, grad, single = self._strict(q)
        return grad[0] if single else grad


@dataclass(frozen=True)
class NormNavigation(NavigationFunction):
    """φ = ‖q − q*‖² over (x, y, θ) ∈ ℝ³ (eq. 53; Q is the ball of ``radius`` if finite)."""

    goal: FloatArray = field(default_factory=lambda: np.zeros(3))
    radius: float = np.inf

    def __post_init__(self) -> None:
        object.__setattr__(self, "goal", np.asarray(self.goal, dtype=float).reshape(3))

    def parts(self, x: Any, y: Any, th: Any) -> tuple[Any, Any, Any, Any]:
        dx, dy, dt = x - self.goal[0], y - self.goal[1], th - self.goal[2]
        return dx * dx + dy * dy + dt * dt, 2.0 * dx, 2.0 * dy, 2.0 * dt

    def inside(self, q: ArrayLike) -> BoolArray:
        poses, _ = as_poses(q)
        squared: FloatArray = np.sum((poses - self.goal) ** 2, axis=1)
        return squared < self.radius**2


@dataclass(frozen=True)
class ThreeBeaconNavigation(NavigationFunction):
    """The three-beacon navigation function of §II-B: φ = φ̄/(κ + φ̄) (eq. 8) with φ̄ over image space,

    φ̄ = (Σ(ζᵢ − ζᵢ*)²)^k / [(ζ_M − ζ₁)(ζ₁ − ζ₂)(ζ₂ − ζ₃)(ζ₃ − ζ_m)(ζ₁ − ζ₃ − ζ_d)],
    field-of-view limits ζ_M = π/2 + fov_half_rad (left) and ζ_m = π/2 − fov_half_rad (right), and
    ζ_d = 2 arcsin(d_b / 2d_max). The goal is the image-space target ζ* (a snapshot, as on the robot);
    ``goal`` is the pose it corresponds to.
    """

    landmark: Landmark
    zeta_goal: FloatArray  # ζ*, the goal's bearings (left to right)
    fov_half_rad: float = 0.5  # ζ_M − π/2 = π/2 − ζ_m
    d_max_m: float = 4.0  # d_max of ζ_d
    k: int = 1  # exponent of the goal term
    kappa: float = 1.0  # κ of eq. 8
    goal: FloatArray = field(init=False)  # the pose whose bearings are ζ*

    def __post_init__(self) -> None:
        z = np.asarray(self.zeta_goal, dtype=float).reshape(3)
        object.__setattr__(self, "zeta_goal", z)
        if not 0 < self.fov_half_rad < np.pi / 2:
            raise ControlError(f"fov_half_rad must lie in (0, π/2), got {self.fov_half_rad}")
        if int(self.k) != self.k or self.k < 1:
            raise ControlError(f"shaping k must be a positive integer, got {self.k}")
        if not self.kappa > 0:
            raise ControlError(f"squashing κ must be > 0, got {self.kappa}")
        object.__setattr__(self, "k", int(self.k))
        d = self._denominators(z[0], z[1], z[2])
        if min(d) <= 0:
            raise ControlError(f"goal bearings {z.tolist()} lie outside the visibility set Q")
        from control.camera_map import inverse_camera_map

        object.__setattr__(self, "goal", inverse_camera_map(z, self.landmark))

    @classmethod
    def from_goal_pose(cls, landmark: Landmark, goal: ArrayLike, **kw: Any) -> ThreeBeaconNavigation:
        """Build from a goal pose q* (the target bearings are c(q*))."""
        return cls(landmark, camera_map(np.asarray(goal, dtype=float), landmark), **kw)

    @property
    def zeta_max(self) -> float:
        return float(np.pi / 2 + self.fov_half_rad)

    @property
    def zeta_min(self) -> float:
        return float(np.pi / 2 - self.fov_half_rad)

    @property
    def zeta_d(self) -> float:
        return zeta_d_from_distance(self.landmark.baseline_m, self.d_max_m)

    def _denominators(self, z1: Any, z2: Any, z3: Any) -> tuple[Any, Any, Any, Any, Any]:
        return (self.zeta_max - z1, z1 - z2, z2 - z3, z3 - self.zeta_min, z1 - z3 - self.zeta_d)

    def image_parts(self, z1: Any, z2: Any, z3: Any) -> tuple[Any, Any, Any, Any]:
        """(φ, ∂φ/∂ζ₁, ∂φ/∂ζ₂, ∂φ/∂ζ₃) over image space (eq. 8), for ζ inside Q_I."""
        e1, e2, e3 = z1 - self.zeta_goal[0], z2 - self.zeta_goal[1], z3 - self.zeta_goal[2]
        s = e1 * e1 + e2 * e2 + e3 * e3
        d1, d2, d3, d4, d5 = self._denominators(z1, z2, z3)
        den = d1 * d2 * d3 * d4 * d5
        k = self.k
        sk1 = s ** (k - 1) if k > 1 else 1.0
        pbar = s * sk1 / den
        # ∇ log(den)
        c1 = -1.0 / d1 + 1.0 / d2 + 1.0 / d5
        c2 = -1.0 / d2 + 1.0 / d3
        c3 = -1.0 / d3 + 1.0 / d4 - 1.0 / d5
        a = 2.0 * k * sk1 / den  # ∇(s^k)/den = a·e, no division by s (finite at the goal)
        squash = self.kappa / ((self.kappa + pbar) * (self.kappa + pbar))
        g1 = squash * (a * e1 - pbar * c1)
        g2 = squash * (a * e2 - pbar * c2)
        g3 = squash * (a * e3 - pbar * c3)
        return pbar / (self.kappa + pbar), g1, g2, g3

    def parts(self, x: Any, y: Any, th: Any) -> tuple[Any, Any, Any, Any]:
        return self._pullback(x, y, camera_map_parts(x, y, th, self.landmark))

    def _pullback(self, x: Any, y: Any, zeta: tuple[Any, Any, Any]) -> tuple[Any, Any, Any, Any]:
        """φ = φ̄ ∘ c and ∇φ = Dcᵀ∇φ̄ (eq. 9) from the bearings ζ = c(x, y, θ)."""
        phi, g1, g2, g3 = self.image_parts(*zeta)
        rows = camera_jacobian_parts(x, y, self.landmark)
        gx = g1 * rows[0][0] + g2 * rows[1][0] + g3 * rows[2][0]
        gy = g1 * rows[0][1] + g2 * rows[1][1] + g3 * rows[2][1]
        gt = -(g1 + g2 + g3)  # ∂ζᵢ/∂θ = −1
        return phi, gx, gy, gt

    def evaluate(self, q: ArrayLike) -> tuple[FloatArray, FloatArray, BoolArray]:
        """As :meth:`NavigationFunction.evaluate`, computing the bearings once for Q and for φ (hot path)."""
        poses, _ = as_poses(q)
        x, y, th = poses[:, 0], poses[:, 1], poses[:, 2]
        z = camera_map_parts(x, y, th, self.landmark)
        ok = np.logical_and.reduce([d > 0 for d in self._denominators(*z)])
        phi = np.ones(len(poses))
        grad = np.full((len(poses), 3), np.nan)
        if ok.any():
            with np.errstate(divide="ignore", invalid="ignore"):
                v, gx, gy, gt = self._pullback(x[ok], y[ok], (z[0][ok], z[1][ok], z[2][ok]))
            phi[ok] = v
            grad[ok] = np.stack([gx, gy, gt], axis=-1)
        return phi, grad, ok

    def inside_image(self, zeta: ArrayLike) -> BoolArray:
        z = np.atleast_2d(np.asarray(zeta, dtype=float))
        d = self._denominators(z[:, 0], z[:, 1], z[:, 2])
        positive: BoolArray = np.logical_and.reduce([di > 0 for di in d])
        finite: BoolArray = np.isfinite(z).all(axis=1)
        return positive & finite

    def inside(self, q: ArrayLike) -> BoolArray:
        poses, _ = as_poses(q)
        return self.inside_image(camera_map(poses, self.landmark))


@dataclass(frozen=True)
class SingleBeaconNavigation(NavigationFunction):
    """The single-beacon navigation function of §III-G over (η, μ, d) = c(q) (eq. 54), beacon at the origin.

    φ_‖ = (2 − cos(η − η*) − cos(μ − μ*) + (d − d*)²)^k / [(1 − cos(μ − μ_m))(1 − cos(μ − μ_M))(d_M − d)(d − d_m)],
    squashed as in eq. 8. With heading along body +y the robot faces the beacon at μ = π/2, and Q is the arc
    μ ∈ (π/2 − fov_half_rad, π/2 + fov_half_rad) (docs/paper-corrections.md, misprint 11) times d ∈ (d_m, d_M).
    """

    goal: FloatArray  # (x, y, θ), inside Q
    d_min_m: float = 0.5  # d_m: nearest distance to the beacon
    d_max_m: float = 4.0  # d_M: farthest
    fov_half_rad: float = 0.5  # half the field of view Q allows about the optical axis
    k: int = 1  # exponent of the goal term
    kappa: float = 1.0  # κ of eq. 8

    def __post_init__(self) -> None:
        object.__setattr__(self, "goal", np.asarray(self.goal, dtype=float).reshape(3))
        if not 0 < self.d_min_m < self.d_max_m:
            raise ControlError(f"need 0 < d_min_m < d_max_m, got {self.d_min_m}, {self.d_max_m}")
        if not 0 < self.fov_half_rad < np.pi / 2:
            raise ControlError(f"fov_half_rad must lie in (0, π/2), got {self.fov_half_rad}")
        if not self.kappa > 0 or int(self.k) != self.k or self.k < 1:
            raise ControlError(f"need κ > 0 and integer k ≥ 1, got κ={self.kappa}, k={self.k}")
        if not self.inside(self.goal[None, :])[0]:
            raise ControlError(f"goal {self.goal.tolist()} lies outside the single-beacon visibility set")

    @property
    def goal_polar(self) -> FloatArray:
        return single_beacon_map(self.goal)

    def parts(self, x: Any, y: Any, th: Any) -> tuple[Any, Any, Any, Any]:
        eta, mu, d = single_beacon_parts(x, y, th)
        eg, mg, dg = self.goal_polar
        mu_lo, mu_hi = np.pi / 2 - self.fov_half_rad, np.pi / 2 + self.fov_half_rad
        k = self.k
        base = 2.0 - np.cos(eta - eg) - np.cos(mu - mg) + (d - dg) * (d - dg)
        bk1 = base ** (k - 1) if k > 1 else 1.0
        f_lo, f_hi = 1.0 - np.cos(mu - mu_lo), 1.0 - np.cos(mu - mu_hi)
        den = f_lo * f_hi * (self.d_max_m - d) * (d - self.d_min_m)
        pbar = base * bk1 / den
        a = k * bk1 / den
        dlog_mu = np.sin(mu - mu_lo) / f_lo + np.sin(mu - mu_hi) / f_hi
        dlog_d = -1.0 / (self.d_max_m - d) + 1.0 / (d - self.d_min_m)
        g_eta = a * np.sin(eta - eg)
        g_mu = a * np.sin(mu - mg) - pbar * dlog_mu
        g_d = a * 2.0 * (d - dg) - pbar * dlog_d
        squash = self.kappa / ((self.kappa + pbar) * (self.kappa + pbar))
        rows = single_beacon_jacobian_parts(x, y)
        gx = squash * (g_eta * rows[0][0] + g_mu * rows[1][0] + g_d * rows[2][0])
        gy = squash * (g_eta * rows[0][1] + g_mu * rows[1][1] + g_d * rows[2][1])
        gt = squash * g_mu  # ∂μ/∂θ = 1, η and d do not depend on θ
        return pbar / (self.kappa + pbar), gx, gy, gt

    def inside(self, q: ArrayLike) -> BoolArray:
        poses, _ = as_poses(q)
        c = single_beacon_map(poses)
        dmu = wrap_angle(c[:, 1] - np.pi / 2)
        return (np.abs(dmu) < self.fov_half_rad) & (c[:, 2] > self.d_min_m) & (c[:, 2] < self.d_max_m)
