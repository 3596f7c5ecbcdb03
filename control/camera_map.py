"""Camera maps of §II-A and Appendices I–II: world pose ↔ beacon bearings.

Conventions (``docs/paper-corrections.md``): world pose q = (x, y, θ), the robot moves along body +y; the bearing
ζᵢ of beacon i is the angle of the horizontal ray camera → beacon in the body frame, counter-clockwise from
body +x, so straight ahead is π/2 and beacons 1, 2, 3 appear left to right (ζ₁ > ζ₂ > ζ₃).

The ``_..._parts`` functions are the mathematics on scalar components. They use only arithmetic and numpy
ufuncs, so they run unchanged on float arrays (batches) and on truncated Taylor series (``control.taylor``),
which is how σ₃ gets exact high-order derivatives of these maps. Public functions validate and stack.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from control.errors import ControlError, InvalidBearingsError, InvalidPoseError, LandmarkError, NotInvertibleError

FloatArray = NDArray[np.float64]

# Tolerance on the re-projection of an inverted pose (rad). Exact inputs give ~1e-15.
_REPROJECTION_TOL_RAD = 1e-6
# |Θ| below this fraction of ρ₁ + ρ₂ counts as the obstacle set O (Appendix II breaks down).
_THETA_REL_TOL = 1e-9


@dataclass(frozen=True)
class Landmark:
    """Three-beacon landmark (ρ₁, ρ₂, α) of eq. 1: b₁ = ρ₁R_α e₂, b₂ = 0, b₃ = ρ₂R_αᵀ e₂ (metres, radians)."""

    rho1: float
    rho2: float
    alpha: float

    def __post_init__(self) -> None:
        for name in ("rho1", "rho2", "alpha"):
            value = getattr(self, name)
            if not isinstance(value, (int, float, np.floating, np.integer)) or not np.isfinite(value):
                raise LandmarkError(f"Landmark.{name} must be a finite number, got {value!r}")
            object.__setattr__(self, name, float(value))
        if self.rho1 <= 0.0:
            raise LandmarkError(f"Landmark.rho1 must be > 0 m, got {self.rho1}")
        if self.rho2 <= 0.0:
            raise LandmarkError(f"Landmark.rho2 must be > 0 m, got {self.rho2}")
        if not 0.0 < self.alpha < np.pi:
            raise LandmarkError(f"Landmark.alpha must lie in (0, π) rad, got {self.alpha}")

    @property
    def beacons(self) -> FloatArray:
        """World positions of b₁, b₂, b₃ as rows of a (3, 2) array (eq. 1)."""
        s, c = np.sin(self.alpha), np.cos(self.alpha)
        # R_α e₂ = (−sin α, cos α); R_αᵀ e₂ = (sin α, cos α)
        return np.array([[-self.rho1 * s, self.rho1 * c], [0.0, 0.0], [self.rho2 * s, self.rho2 * c]])

    @property
    def baseline_m(self) -> float:
        """Distance d_b between beacons 1 and 3 (used by ζ_d = 2 arcsin(d_b / 2d_max))."""
        b = self.beacons
        return float(np.hypot(*(b[0] - b[2])))


LINEAR_LANDMARK = Landmark(0.5, 0.5, np.pi / 2)
"""The paper's experimental landmark: ρ₁ = ρ₂ = 0.5 m, α = π/2 (beacons on the world x axis)."""


# ----------------------------------------------------------------------------------------------------------
# validation helpers


def _finite_triples(x: ArrayLike, name: str, error: type[ControlError]) -> tuple[FloatArray, bool]:
    """(x as an (N, 3) float array, whether x was a single triple); ``error`` for another shape or a non-finite
    entry, naming ``name`` and the rows."""
    arr = np.asarray(x, dtype=float)
    single = arr.ndim == 1
    if single:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise error(f"{name} must have shape (3,) or (N, 3), got {np.shape(x)}")
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        raise error(f"{name} has non-finite entries in rows {np.flatnonzero(bad).tolist()[:10]}")
    return arr, single


def as_poses(q: ArrayLike, name: str = "q") -> tuple[FloatArray, bool]:
    """Return (poses as (N, 3) float array, whether the input was a single pose). Raises on bad input."""
    return _finite_triples(q, name, InvalidPoseError)


def as_bearings(zeta: ArrayLike, name: str = "zeta") -> tuple[FloatArray, bool]:
    """Return (bearings as (N, 3) float array, single?). Raises on non-finite, mis-shaped or unordered input."""
    arr, single = _finite_triples(zeta, name, InvalidBearingsError)
    unordered = ~((arr[:, 0] > arr[:, 1]) & (arr[:, 1] > arr[:, 2]))
    if unordered.any():
        rows = np.flatnonzero(unordered).tolist()
        raise InvalidBearingsError(
            f"{name} must be ordered ζ₁ > ζ₂ > ζ₃ (beacons 1, 2, 3 left to right); rows {rows[:10]} are not"
        )
    return arr, single


def _out(arr: FloatArray, single: bool) -> FloatArray:
    return arr[0] if single else arr


def wrap_angle(a: ArrayLike) -> FloatArray:
    """Wrap angles to (−π, π]."""
    a = np.asarray(a, dtype=float)
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


# ----------------------------------------------------------------------------------------------------------
# the mathematics on components (float arrays or Taylor series)


def bearing_parts(x: Any, y: Any, theta: Any, bx: float, by: float) -> Any:
    """Bearing of a beacon at world (bx, by) from pose (x, y, θ): ζ = atan2(v, u), (u, v) = R_θᵀ(b − p)."""
    dx = bx - x
    dy = by - y
    c = np.cos(theta)
    s = np.sin(theta)
    return np.arctan2(c * dy - s * dx, c * dx + s * dy)


def camera_map_parts(x: Any, y: Any, theta: Any, landmark: Landmark) -> tuple[Any, Any, Any]:
    """c = c_ci ∘ c_bc ∘ c_wb (eq. 4) written directly in world coordinates (same map, fewer steps)."""
    b = landmark.beacons
    return tuple(bearing_parts(x, y, theta, b[i, 0], b[i, 1]) for i in range(3))


def camera_jacobian_parts(x: Any, y: Any, landmark: Landmark) -> list[tuple[Any, Any, Any]]:
    """Rows of Dc: ∂ζᵢ/∂(x, y, θ) = (d_yᵢ, −d_xᵢ, −‖dᵢ‖²)/‖dᵢ‖², dᵢ = bᵢ − p."""
    b = landmark.beacons
    rows = []
    for i in range(3):
        dx = b[i, 0] - x
        dy = b[i, 1] - y
        inv = 1.0 / (dx * dx + dy * dy)
        rows.append((dy * inv, -dx * inv, -1.0 + 0.0 * inv))
    return rows


# ----------------------------------------------------------------------------------------------------------
# public maps


def camera_map(q: ArrayLike, landmark: Landmark) -> FloatArray:
    """Bearings ζ = c(q) (eq. 4) for a pose of shape (3,) or poses (N, 3); returns (3,) or (N, 3) radians."""
    poses, single = as_poses(q)
    zeta = np.stack(camera_map_parts(poses[:, 0], poses[:, 1], poses[:, 2], landmark), axis=-1)
    return _out(zeta, single)


def camera_jacobian(q: ArrayLike, landmark: Landmark) -> FloatArray:
    """Dc(q): (3, 3) or (N, 3, 3), rows ∂ζᵢ/∂(x, y, θ). Used for ∇φ = Dcᵀ∇φ̄ (eq. 9)."""
    poses, single = as_poses(q)
    rows = camera_jacobian_parts(poses[:, 0], poses[:, 1], landmark)
    jac = np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)
    return jac[0] if single else jac


def c_wb(q: ArrayLike) -> FloatArray:
    """World → body (Appendix I): (x_b, y_b, θ_b) = (−R_θᵀ p, −θ), the landmark frame seen from the body.

    An involution: ``c_wb(c_wb(q)) == q``.
    """
    poses, single = as_poses(q)
    x, y, th = poses.T
    c, s = np.cos(th), np.sin(th)
    out = np.stack([-(c * x + s * y), -(-s * x + c * y), -th], axis=-1)
    return _out(out, single)


def c_bc(qb: ArrayLike) -> FloatArray:
    """Body → intermediate space (Appendix I): w = (φ, ψ, r) with (x_b, y_b) = r(−sin φ, cos φ), θ_b = φ + ψ."""
    poses, single = as_poses(qb, "qb")
    xb, yb, thb = poses.T
    phi = np.arctan2(-xb, yb)
    out = np.stack([phi, wrap_angle(thb - phi), np.hypot(xb, yb)], axis=-1)
    return _out(out, single)


def c_bc_inverse(w: ArrayLike) -> FloatArray:
    """(c_bc)⁻¹(φ, ψ, r) = (−r sin φ, r cos φ, φ + ψ) (Appendix I)."""
    arr, single = as_poses(w, "w")
    phi, psi, r = arr.T
    out = np.stack([-r * np.sin(phi), r * np.cos(phi), wrap_angle(phi + psi)], axis=-1)
    return _out(out, single)


def c_ci(w: ArrayLike, landmark: Landmark) -> FloatArray:
    """Intermediate camera map (eqs. 2–3): ζᵢ = atan2 ϱᵢ, ϱᵢ = R_φR_ψbᵢ + rR_φe₂."""
    arr, single = as_poses(w, "w")
    phi, psi, r = arr.T
    b = landmark.beacons
    out = []
    for i in range(3):
        # R_ψ b
        a = psi
        bx = np.cos(a) * b[i, 0] - np.sin(a) * b[i, 1]
        by = np.sin(a) * b[i, 0] + np.cos(a) * b[i, 1] + r  # + r e₂
        # R_φ (…)
        gx = np.cos(phi) * bx - np.sin(phi) * by
        gy = np.sin(phi) * bx + np.cos(phi) * by
        out.append(np.arctan2(gy, gx))
    return _out(np.stack(out, axis=-1), single)


def validity_theta(w: ArrayLike, landmark: Landmark) -> FloatArray | np.float64:
    """Θ(w) = ρ₁ sin(α − ψ) + ρ₂ sin(α + ψ) + r sin 2α; the obstacle set O is Θ = 0 (§II-A).

    A scalar for one pose w of shape (3,), an array of N values for shape (N, 3).
    """
    arr, single = as_poses(w, "w")
    _, psi, r = arr.T
    a = landmark.alpha
    theta: FloatArray = landmark.rho1 * np.sin(a - psi) + landmark.rho2 * np.sin(a + psi) + r * np.sin(2 * a)
    return theta[0] if single else theta


def intermediate_jacobian_det(w: ArrayLike, landmark: Landmark) -> FloatArray | np.float64:
    """det D_w c_ci for the ordering (φ, ψ, r) → (ζ₁, ζ₂, ζ₃).

    The paper prints ρ₁ρ₂Θ‖ϱ₁‖⁻²‖ϱ₃‖⁻²; the determinant is minus that (docs/paper-corrections.md, misprint 8).
    A quality measure for pose reconstruction: it vanishes on O. A scalar for one pose w of shape (3,), an
    array of N values for shape (N, 3).
    """
    arr, single = as_poses(w, "w")
    _, psi, r = arr.T
    b = landmark.beacons
    norms = []
    for i in (0, 2):
        bx = np.cos(psi) * b[i, 0] - np.sin(psi) * b[i, 1]
        by = np.sin(psi) * b[i, 0] + np.cos(psi) * b[i, 1] + r
        norms.append(bx * bx + by * by)
    det: FloatArray = -landmark.rho1 * landmark.rho2 * validity_theta(arr, landmark) / (norms[0] * norms[1])
    return det[0] if single else det


def inverse_camera_map(
    zeta: ArrayLike, landmark: Landmark, *, on_invalid: str = "raise"
) -> FloatArray:
    """Closed-form c⁻¹ (eq. 7, Appendix II, with misprints 1–2 of docs/paper-corrections.md corrected): ζ → (x, y, θ).

    With φ = ζ₂ − π/2 (eq. 67 corrected) and βᵢ = ζᵢ − φ, the rows of eq. 68 for beacons 1 and 3 read
    ρ₁cos(β₁ − α − ψ) + r cos β₁ = 0 and ρ₂cos(β₃ + α − ψ) + r cos β₃ = 0 (eq. 6 with its sin row restored).
    Eliminating r gives tan ψ; the branch of ψ (the sign δ of eq. 7) is the one with r > 0.

    Bearings that no pose produces — on the obstacle set O (Θ = 0), with r ≤ 0, or whose rays would point
    away from the beacons — raise :class:`NotInvertibleError` naming the rows, or with ``on_invalid="nan"``
    give NaN rows (the caller must then check ``np.isfinite``).
    """
    if on_invalid not in ("raise", "nan"):
        raise ValueError(f"on_invalid must be 'raise' or 'nan', got {on_invalid!r}")
    z, single = as_bearings(zeta)
    a, r1, r2 = landmark.alpha, landmark.rho1, landmark.rho2
    phi = z[:, 1] - np.pi / 2.0  # eq. 67, corrected sign
    b1 = z[:, 0] - phi
    b3 = z[:, 2] - phi
    c1, c3 = np.cos(b1), np.cos(b3)
    # [ρ₁c₃cos(β₁−α) − ρ₂c₁cos(β₃+α)] cos ψ + [ρ₁c₃sin(β₁−α) − ρ₂c₁sin(β₃+α)] sin ψ = 0
    p = r1 * c3 * np.cos(b1 - a) - r2 * c1 * np.cos(b3 + a)
    s = r1 * c3 * np.sin(b1 - a) - r2 * c1 * np.sin(b3 + a)
    psi = np.arctan2(-p, s)  # one root of p cos ψ + s sin ψ = 0; the other is ψ + π
    # r from both rows in the least-squares sense (well conditioned whichever cos βᵢ is small)
    num = r1 * np.cos(b1 - a - psi) * c1 + r2 * np.cos(b3 + a - psi) * c3
    den = c1 * c1 + c3 * c3
    with np.errstate(divide="ignore", invalid="ignore"):
        r = -num / den
    flip = r < 0.0
    psi = np.where(flip, wrap_angle(psi + np.pi), psi)
    r = np.abs(r)
    w = np.stack([phi, psi, r], axis=-1)
    with np.errstate(invalid="ignore"):
        theta_ok = np.abs(validity_theta(w, landmark)) > _THETA_REL_TOL * (r1 + r2)
    qb = np.stack([-r * np.sin(phi), r * np.cos(phi), phi + psi], axis=-1)  # (c_bc)⁻¹
    x_b, y_b, th_b = qb.T
    th = wrap_angle(-th_b)  # c_wb is an involution
    c, sn = np.cos(th), np.sin(th)
    q = np.stack([-(c * x_b - sn * y_b), -(sn * x_b + c * y_b), th], axis=-1)
    ok = theta_ok & (r > 0.0) & np.isfinite(q).all(axis=1)
    with np.errstate(invalid="ignore"):
        reproj = np.stack(camera_map_parts(q[:, 0], q[:, 1], q[:, 2], landmark), axis=-1)
        err = np.abs(wrap_angle(reproj - z)).max(axis=1)
    ok &= err < _REPROJECTION_TOL_RAD
    if not ok.all():
        rows = np.flatnonzero(~ok).tolist()
        if on_invalid == "raise":
            raise NotInvertibleError(
                f"bearings in rows {rows[:10]} cannot be inverted: on the obstacle set Θ = 0, r ≤ 0, "
                "or not produced by any pose viewing the landmark",
                rows,
            )
        q[~ok] = np.nan
    return _out(q, single)


# ----------------------------------------------------------------------------------------------------------
# single-beacon map (§III-G, eq. 54)


def single_beacon_parts(x: Any, y: Any, theta: Any) -> tuple[Any, Any, Any]:
    """(η, μ, d) = (atan2(y, x), θ − atan2(y, x), ‖p‖) with the beacon at the world origin (eq. 54)."""
    eta = np.arctan2(y, x)
    return eta, theta - eta, np.sqrt(x * x + y * y)


def single_beacon_map(q: ArrayLike) -> FloatArray:
    """Eq. 54 for a pose (3,) or poses (N, 3). μ is not wrapped (callers use cosines of it, §III-G)."""
    poses, single = as_poses(q)
    out = np.stack(single_beacon_parts(poses[:, 0], poses[:, 1], poses[:, 2]), axis=-1)
    out[:, 1] = wrap_angle(out[:, 1])
    return _out(out, single)


def single_beacon_jacobian_parts(x: Any, y: Any) -> list[tuple[Any, Any, Any]]:
    """Rows ∂(η, μ, d)/∂(x, y, θ)."""
    rr = x * x + y * y
    d = np.sqrt(rr)
    deta = (-y / rr, x / rr, 0.0 * rr)
    return [deta, (y / rr, -x / rr, 1.0 + 0.0 * rr), (x / d, y / d, 0.0 * rr)]


def single_beacon_inverse(c: ArrayLike) -> FloatArray:
    """Inverse of eq. 54: (η, μ, d) → (d cos η, d sin η, η + μ)."""
    arr, single = as_poses(c, "c")
    eta, mu, d = arr.T
    if (d <= 0).any():
        raise NotInvertibleError("single-beacon inverse needs d > 0", np.flatnonzero(d <= 0).tolist())
    out = np.stack([d * np.cos(eta), d * np.sin(eta), wrap_angle(eta + mu)], axis=-1)
    return _out(out, single)
