"""Evidence for docs/paper-corrections.md where no other test shows the paper's printed form failing.

Each test computes what the paper prints next to what the code uses, from the code's own maps, so a change of
convention in the code makes the test fail. Misprint numbers are those of docs/paper-corrections.md.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from control.camera_map import (
    LINEAR_LANDMARK,
    Landmark,
    as_bearings,
    c_bc,
    c_bc_inverse,
    c_wb,
    camera_map,
    single_beacon_map,
    wrap_angle,
)
from control.errors import InvalidBearingsError
from control.fields import f1_parts
from control.navigation import NormNavigation, SingleBeaconNavigation, ThreeBeaconNavigation
from control.stable_manifold import approximate_stable_manifold, navigation_f1_field
from control.taylor import Jet

J = np.array([[0.0, -1.0], [1.0, 0.0]])  # J = R_{π/2}


def rot(a: float) -> np.ndarray:
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


POSES = np.array([[0.3, -1.2, 0.25], [-0.8, -2.5, -0.3], [1.1, -3.0, 0.4], [0.0, -0.9, 0.05]])
LANDMARKS = [LINEAR_LANDMARK, Landmark(0.4, 0.7, 1.2)]


# ---------------------------------------------------------------------------------------------------------
# conventions


def test_the_bearing_order_holds_only_in_front_of_the_landmark() -> None:
    # from y < 0 facing +y the beacons read 1, 2, 3 left to right; from y > 0 facing −y they read 3, 2, 1
    front = camera_map([0.2, -2.0, 0.0], LINEAR_LANDMARK)
    assert front[0] > front[1] > front[2]
    behind = camera_map([0.2, 2.0, math.pi], LINEAR_LANDMARK)
    assert behind[0] < behind[1] < behind[2]
    with pytest.raises(InvalidBearingsError, match="ordered"):
        as_bearings(behind)


# ---------------------------------------------------------------------------------------------------------
# misprint 1 (eq. 6) and misprint 2 (eqs. 7 and 67)


def eq7_r_and_psi(zeta: np.ndarray, lm: Landmark, *, printed_y_prime: bool) -> tuple[float, float]:
    """Eq. 7 literally: r = ‖Y†Y′ᵀJY′Y⊥‖/‖Y′Y⊥‖ and ψ = atan2 of R_φᵀJY′Y⊥ (up to the sign δ), φ = ζ₂ − π/2."""
    z1, z2, z3 = zeta
    a, r1, r2 = lm.alpha, lm.rho1, lm.rho2
    y = np.array([np.cos(zeta), np.sin(zeta)])  # eq. 5
    second = [math.cos(z1 - a), math.cos(z3 + a)] if printed_y_prime else [math.sin(z1 - a), math.sin(z3 + a)]
    y_prime = np.array([[r1 * math.cos(z1 - a), 0.0, r2 * math.cos(z3 + a)],
                        [r1 * second[0], 0.0, r2 * second[1]]])  # eq. 6
    y_dag = np.linalg.inv(y @ y.T) @ y
    y_perp = np.cross(y_dag[0], y_dag[1])
    v = y_prime @ y_perp
    r = float(np.linalg.norm(y_dag @ y_prime.T @ J @ v) / np.linalg.norm(v))
    u = rot(z2 - math.pi / 2).T @ J @ v
    return r, math.atan2(u[1], u[0])


@pytest.mark.parametrize("lm", LANDMARKS)
def test_eq6_needs_its_sin_row_or_r_collapses_to_zero(lm: Landmark) -> None:
    w_true = c_bc(c_wb(POSES))  # (φ, ψ, r) of each pose
    for q, (_, psi, r) in zip(POSES, w_true, strict=True):
        zeta = camera_map(q, lm)
        r_fixed, psi_fixed = eq7_r_and_psi(zeta, lm, printed_y_prime=False)
        assert r_fixed == pytest.approx(r, rel=1e-9)
        assert abs(wrap_angle(2.0 * (psi_fixed - psi))) < 1e-9  # ψ up to the sign δ of eq. 7 (ψ or ψ + π)
        r_printed, _ = eq7_r_and_psi(zeta, lm, printed_y_prime=True)
        assert r_printed < 1e-12 * r  # equal rows: Y′ᵀJY′ = 0


@pytest.mark.parametrize("lm", LANDMARKS)
def test_phi_is_zeta2_minus_half_pi_and_plus_half_pi_turns_the_heading_round(lm: Landmark) -> None:
    w = c_bc(c_wb(POSES))
    zeta = camera_map(POSES, lm)
    np.testing.assert_allclose(wrap_angle(zeta[:, 1] - np.pi / 2 - w[:, 0]), 0.0, atol=1e-12)
    # eq. 67 as printed: φ + π. Through the same inverse maps the position survives, the heading does not.
    printed = w.copy()
    printed[:, 0] = wrap_angle(w[:, 0] + np.pi)
    back = c_wb(c_bc_inverse(printed))
    np.testing.assert_allclose(back[:, :2], POSES[:, :2], atol=1e-12)
    np.testing.assert_allclose(np.abs(wrap_angle(back[:, 2] - POSES[:, 2])), np.pi, atol=1e-12)


# ---------------------------------------------------------------------------------------------------------
# misprint 4 (§III-E, the order-2 system)


SPD_M = np.array([[2.0, 0.6, -0.4], [0.6, 1.5, 0.3], [-0.4, 0.3, 1.0]])
SPD_GOAL = np.array([0.3, -0.2, 0.7])


def spd_f1(x: Any, y: Any, th: Any) -> tuple[Any, Any, Any]:
    """f₁ for φ = (q − q*)ᵀM(q − q*), M SPD and non-diagonal, θ* ≠ 0 (a tilted tangent plane)."""
    d = (x - SPD_GOAL[0], y - SPD_GOAL[1], th - SPD_GOAL[2])
    g = [2.0 * (SPD_M[r, 0] * d[0] + SPD_M[r, 1] * d[1] + SPD_M[r, 2] * d[2]) for r in range(3)]
    return f1_parts(g[0], g[1], g[2], th)


def sheared(x: Any, y: Any, th: Any) -> tuple[Any, Any, Any]:
    """Not a gradient flow: eigenvalues (−1, −2, 0) with non-orthogonal eigenvectors, so the in-plane block of
    the aligned Jacobian has an off-diagonal entry (f₁'s blocks are diagonal: its in-plane part is symmetric)."""
    return -x + 0.5 * y + 0.2 * th * th, -2.0 * y + 0.1 * x * th, x * y + 0.3 * x * x - 0.4 * y * y


NAV3 = ThreeBeaconNavigation.from_goal_pose(LINEAR_LANDMARK, np.array([0.2, -1.5, 0.1]))
FIELDS = {
    "norm": (navigation_f1_field(NormNavigation()), np.zeros(3)),
    "spd": (spd_f1, SPD_GOAL),
    "sheared": (sheared, np.zeros(3)),
    "three-beacon": (navigation_f1_field(NAV3), NAV3.goal),
}


@pytest.mark.parametrize("name", list(FIELDS))
def test_the_printed_order_2_system_is_right_once_its_premise_is_read_correctly(name: str) -> None:
    field, goal = FIELDS[name]
    m = approximate_stable_manifold(field, goal, 2)
    rot3 = m.rotation
    xs = Jet.variables(np.zeros(3), 2)
    world = [goal[r] + rot3[r, 0] * xs[0] + rot3[r, 1] * xs[1] + rot3[r, 2] * xs[2] for r in range(3)]
    hw = field(*world)
    h = [hw[0] * rot3[0, a] + hw[1] * rot3[1, a] + hw[2] * rot3[2, a] for a in range(3)]  # aligned ĥ (eq. 50)
    jac = np.array([c.gradient() for c in h])  # ∂ĥ_a/∂x_b at 0
    # "∂h/∂x₁ = ∂h/∂x₂ = 0" read literally would make the matrix below zero; what holds is that the x₃ row
    # vanishes (tangent plane invariant, zero eigenvalue) while the in-plane block is non-singular
    scale = float(np.abs(jac).max())
    np.testing.assert_allclose(jac[2], 0.0, atol=1e-9 * scale)
    lam = jac[:2, :2]
    assert abs(np.linalg.det(lam)) > 1e-6 * scale**2
    d = lam  # d[a, b] = ∂h_a/∂x_b, a, b ∈ {1, 2} (0-based here)
    printed = np.array([[d[1, 1], d[0, 1], 0.0],
                        [d[1, 0], d[0, 0] + d[1, 1], d[0, 1]],
                        [0.0, d[1, 0], d[0, 0]]])
    rhs = np.array([0.5 * h[2].derivative((0, 2, 0)), h[2].derivative((1, 1, 0)), 0.5 * h[2].derivative((2, 0, 0))])
    g02, g11, g20 = np.linalg.solve(printed, rhs)
    ref = max(1.0, abs(m.gammas[(0, 2)]), abs(m.gammas[(1, 1)]), abs(m.gammas[(2, 0)]))
    assert (g02, g11, g20) == pytest.approx((m.gammas[(0, 2)], m.gammas[(1, 1)], m.gammas[(2, 0)]), abs=1e-9 * ref)


# ---------------------------------------------------------------------------------------------------------
# misprint 11 (§III-G, the field of view of the single-beacon problem)


def test_the_single_beacon_view_is_centred_on_half_pi_and_q_must_pick_the_arc() -> None:
    # at (0, −1.5) the heading (−sin θ, cos θ) points at the beacon (the origin) for θ = 0: μ = π/2
    assert single_beacon_map([0.0, -1.5, 0.0])[1] == pytest.approx(math.pi / 2)
    nav = SingleBeaconNavigation(goal=np.array([0.0, -1.5, 0.0]), fov_half_rad=0.5)
    mu_m, mu_max = math.pi / 2 - 0.5, math.pi / 2 + 0.5
    mu = np.linspace(-math.pi, math.pi, 721)
    mu = mu[(np.abs(wrap_angle(mu - mu_m)) > 1e-3) & (np.abs(wrap_angle(mu - mu_max)) > 1e-3)]
    product = (1 - np.cos(mu - mu_m)) * (1 - np.cos(mu - mu_max))
    assert (product > 0).all()  # positive on both arcs: the denominator alone does not select the view
    # same position and distance, every heading: Q keeps exactly the arc around π/2
    theta = mu + math.atan2(-1.5, 0.0)  # μ = θ − η
    q = np.stack([np.zeros_like(theta), np.full_like(theta, -1.5), theta], axis=1)
    inside = nav.inside(q)
    assert np.array_equal(inside, np.abs(wrap_angle(mu - math.pi / 2)) < 0.5)
