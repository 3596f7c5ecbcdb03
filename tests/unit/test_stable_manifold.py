"""σ₃'s stable-manifold approximation (control.stable_manifold, eqs. 48–52) against the closed form of the
norm-like case (docs/paper-corrections.md, misprint 5), the invariance order, finite differences, and numerically
integrated stable manifolds of a quadratic field and of the three-beacon f₁."""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.special import j0, j1

from control.camera_map import LINEAR_LANDMARK
from control.errors import InvalidPoseError
from control.fields import f1_parts
from control.navigation import NormNavigation, ThreeBeaconNavigation
from control.sigma import NormExactManifold, destabilising_sign
from control.stable_manifold import (
    StableManifoldApprox,
    StableManifoldError,
    aligned_rotation,
    approximate_stable_manifold,
    navigation_f1_field,
    stable_manifold_for_navigation,
)
from control.taylor import Jet, jet_of

# ---------------------------------------------------------------------------------------------------------
# fields


def norm_f1(x, y, th):
    """f₁ = −H∇φ for φ = ‖q‖² (eq. 53), unicycle H = I − AAᵀ, A = (cos θ, sin θ, 0)."""
    return f1_parts(2.0 * x, 2.0 * y, 2.0 * th, th)


SPD_M = np.array([[2.0, 0.6, -0.4], [0.6, 1.5, 0.3], [-0.4, 0.3, 1.0]])
SPD_GOAL = np.array([0.3, -0.2, 0.7])


def spd_f1(x, y, th):
    """f₁ for φ = (q − q*)ᵀM(q − q*), M SPD and non-diagonal, q* with θ* ≠ 0 (tilted tangent plane)."""
    d = (x - SPD_GOAL[0], y - SPD_GOAL[1], th - SPD_GOAL[2])
    g = [2.0 * (SPD_M[r, 0] * d[0] + SPD_M[r, 1] * d[1] + SPD_M[r, 2] * d[2]) for r in range(3)]
    return f1_parts(g[0], g[1], g[2], th)


NAV3 = ThreeBeaconNavigation.from_goal_pose(LINEAR_LANDMARK, np.array([0.2, -1.5, 0.1]))
NAV3_F1 = navigation_f1_field(NAV3)


def field_values(fn, q: np.ndarray) -> np.ndarray:
    q = np.atleast_2d(q)
    return np.stack(np.broadcast_arrays(*fn(q[:, 0], q[:, 1], q[:, 2])), axis=-1)


def exact_norm_manifold(q: np.ndarray) -> np.ndarray:
    """J₀(θ)l − J₁(θ)s, l = x cos θ + y sin θ, s = −x sin θ + y cos θ (docs/paper-corrections.md, misprint 5)."""
    x, y, th = np.atleast_2d(q).T
    c, s = np.cos(th), np.sin(th)
    return j0(th) * (x * c + y * s) - j1(th) * (-x * s + y * c)


# ---------------------------------------------------------------------------------------------------------
# norm-like case: closed form


# ĝ(y, θ) = −y·T(θ), T = θ/2 + θ³/48 − θ⁵/480 − 331θ⁷/645120: γ_{1,n} = −n!·[θⁿ]T
NORM_GAMMAS = {(1, 1): -0.5, (1, 3): -6 / 48, (1, 5): 120 / 480, (1, 7): 5040 * 331 / 645120}


@pytest.mark.parametrize("k", [1, 2, 4, 6, 8])
def test_norm_case_gammas_match_the_closed_form(k: int) -> None:
    m = approximate_stable_manifold(norm_f1, np.zeros(3), k)
    # eigenvalues (−2, −2, 0): x₁ = y, x₂ = θ, normal e₃ = +x
    np.testing.assert_allclose(m.rotation, [[0, 0, 1], [1, 0, 0], [0, 1, 0]], atol=1e-15)
    assert set(m.gammas) == {(i, n - i) for n in range(k + 1) for i in range(n + 1)}
    for key, value in m.gammas.items():
        assert value == pytest.approx(NORM_GAMMAS.get(key, 0.0), abs=1e-12), key


@pytest.mark.parametrize("k", [1, 2, 4, 6])
def test_norm_case_world_polynomial_is_the_corrected_section_iii_f_list(k: int) -> None:
    """G ∝ x + yθ/2 + yθ³/48 − yθ⁵/480 (k = 6; misprint 5 fixes the last sign); here G = −(that)."""
    m = approximate_stable_manifold(norm_f1, np.zeros(3), k)
    g = jet_of(m.G_parts, np.zeros(3), 8)
    assert g.coefficient((1, 0, 0)) == pytest.approx(-1.0)  # the sign convention: G = ĝ − x, e₃ = +x
    printed = {(1, 0, 0): 1.0, (0, 1, 1): 1 / 2, (0, 1, 3): 1 / 48, (0, 1, 5): -1 / 480}
    expected = {key: v for key, v in printed.items() if sum(key) <= k}
    for e in ((i, j, l) for i in range(9) for j in range(9 - i) for l in range(9 - i - j)):
        assert -g.coefficient(e) == pytest.approx(expected.get(e, 0.0), abs=1e-13), e


def test_the_closed_form_is_invariant_under_f1() -> None:
    """Premise of the norm tests: on J₀l − J₁s = 0 the field f₁ is tangent (finite-difference gradient)."""
    y, th = np.meshgrid(np.linspace(-0.6, 0.6, 4), np.linspace(-0.8, 0.8, 4))  # avoids the goal
    y, th = y.ravel(), th.ravel()
    x = y * (j1(th) * np.cos(th) - j0(th) * np.sin(th)) / (j0(th) * np.cos(th) + j1(th) * np.sin(th))
    q = np.stack([x, y, th], axis=-1)
    assert np.abs(exact_norm_manifold(q)).max() < 1e-15
    h = 1e-6
    grad = np.stack([(exact_norm_manifold(q + h * e) - exact_norm_manifold(q - h * e)) / (2 * h)
                     for e in np.eye(3)], axis=-1)
    f = field_values(norm_f1, q)
    assert np.abs(np.sum(grad * f, axis=1)).max() < 1e-8
    assert np.abs(np.sum(grad * f, axis=1) / np.linalg.norm(f, axis=1)).max() < 1e-8


def test_norm_case_error_to_the_exact_manifold_shrinks_with_k() -> None:
    angles = np.linspace(0, 2 * np.pi, 48, endpoint=False)
    errors = {}
    for k in (1, 2, 4, 6, 8):
        m = approximate_stable_manifold(norm_f1, np.zeros(3), k)
        on_approx = m.surface_point(0.5 * np.c_[np.cos(angles), np.sin(angles)])
        errors[k] = float(np.abs(exact_norm_manifold(on_approx)).max())
    values = [errors[k] for k in (1, 2, 4, 6, 8)]
    assert all(b < 0.1 * a for a, b in itertools.pairwise(values)), errors
    assert errors[6] < 1e-6


# ---------------------------------------------------------------------------------------------------------
# invariance: ∇Gᵀh = O(‖x‖^{k+1}) on ĝ_k


def invariance_slope(fn, m: StableManifoldApprox, radii: np.ndarray) -> float:
    angles = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    res = []
    for r in radii:
        q = m.surface_point(r * np.c_[np.cos(angles), np.sin(angles)])
        g = m.grad_G(q)
        res.append(np.max(np.abs(np.sum(g * field_values(fn, q), axis=1)) / np.linalg.norm(g, axis=1)))
    return float(np.polyfit(np.log(radii), np.log(res), 1)[0])


@pytest.mark.parametrize("k", [1, 2, 3, 4, 5, 6])
def test_invariance_residual_has_order_k_plus_1_for_a_quadratic_field(k: int) -> None:
    m = approximate_stable_manifold(spd_f1, SPD_GOAL, k)
    slope = invariance_slope(spd_f1, m, np.geomspace(0.02, 0.08, 4))
    assert k + 1 - 0.2 < slope < k + 1 + 0.3


@pytest.mark.parametrize("k", [1, 2, 3, 4])
def test_invariance_residual_has_order_k_plus_1_for_the_three_beacon_field(k: int) -> None:
    m = stable_manifold_for_navigation(NAV3, k)
    slope = invariance_slope(NAV3_F1, m, np.geomspace(3e-4, 2e-3, 4))
    assert k + 1 - 0.2 < slope < k + 1 + 0.2


@pytest.mark.parametrize("k", [2, 4, 6])
def test_invariance_residual_in_the_norm_case(k: int) -> None:
    """The exact ĝ has only even-degree terms, so for even k the residual is O(‖x‖^{k+2})."""
    m = approximate_stable_manifold(norm_f1, np.zeros(3), k)
    slope = invariance_slope(norm_f1, m, np.geomspace(0.05, 0.2, 4))
    assert k + 2 - 0.2 < slope < k + 2 + 0.2


# ---------------------------------------------------------------------------------------------------------
# comparison with W^s integrated numerically (shooting onto the goal)


def shoot_on_stable_manifold(fn, goal: np.ndarray, x12: np.ndarray) -> np.ndarray:
    """The point q* + R(x₁, x₂, z) of the true W^s: z such that the forward f₁ flow ends at q* itself, not at
    a neighbouring equilibrium of W^c (secant iteration on the end point's offset along e₃)."""
    tangent = approximate_stable_manifold(fn, goal, 1)  # only R: the tangent plane
    rot = tangent.rotation
    t_end = 40.0 / float(np.abs(tangent.eigenvalues[1].real))

    def offset(z: float) -> float:
        q0 = goal + rot @ np.array([x12[0], x12[1], z])
        sol = solve_ivp(lambda t, q: np.array(fn(q[0], q[1], q[2])), (0.0, t_end), q0,
                        method="LSODA", rtol=1e-12, atol=1e-14)
        assert sol.success, sol.message
        return float((sol.y[:, -1] - goal) @ rot[:, 2])

    z0, z1 = 0.0, 1e-3
    f0, f1 = offset(z0), offset(z1)
    for _ in range(12):
        z0, z1, f0 = z1, z1 - f1 * (z1 - z0) / (f1 - f0), f1
        f1 = offset(z1)
        if abs(z1 - z0) < 1e-14:
            break
    assert abs(f1) < 1e-12
    return goal + rot @ np.array([x12[0], x12[1], z1])


@pytest.mark.parametrize(
    ("fn", "goal", "radius", "floor"),
    [(spd_f1, SPD_GOAL, 0.3, 1e-6), (NAV3_F1, NAV3.goal, 0.03, 1e-9)],
    ids=["quadratic", "three-beacon"],
)
def test_approximation_converges_to_the_integrated_stable_manifold(fn, goal, radius, floor) -> None:
    angles = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    truth = np.array([shoot_on_stable_manifold(fn, goal, radius * np.array([np.cos(a), np.sin(a)]))
                      for a in angles])
    errors = [float(np.abs(approximate_stable_manifold(fn, goal, k).G(truth)).max()) for k in range(1, 7)]
    for k in range(1, 5):
        assert errors[k + 1] < 0.2 * errors[k - 1], errors  # two orders more: at least 5× closer
    assert errors[-1] < floor, errors


# ---------------------------------------------------------------------------------------------------------
# G, ∇G, G_parts


@pytest.fixture(scope="module")
def nav3_k4() -> StableManifoldApprox:
    return stable_manifold_for_navigation(NAV3, 4)


def test_grad_G_matches_finite_differences(nav3_k4: StableManifoldApprox) -> None:
    spd = approximate_stable_manifold(spd_f1, SPD_GOAL, 5)
    rng = np.random.default_rng(3)
    for m, scale in ((nav3_k4, 0.05), (spd, 0.5)):
        q = m.goal + scale * rng.uniform(-1, 1, size=(20, 3))
        h = 1e-6
        fd = np.stack([(m.G(q + h * e) - m.G(q - h * e)) / (2 * h) for e in np.eye(3)], axis=-1)
        np.testing.assert_allclose(m.grad_G(q), fd, rtol=1e-7, atol=1e-8)
        np.testing.assert_allclose(m.grad_G(q[0]), m.grad_G(q)[0], rtol=1e-15)
        assert m.grad_G(q[0]).shape == (3,)
        np.testing.assert_allclose(m.grad_G(m.goal), -m.normal, atol=1e-15)


def test_G_shapes_wrapping_and_parts(nav3_k4: StableManifoldApprox) -> None:
    m = nav3_k4
    rng = np.random.default_rng(4)
    q = m.goal + 0.05 * rng.uniform(-1, 1, size=(10, 3))
    g = m.G(q)
    assert g.shape == (10,) and isinstance(m.G(q[0]), float)
    assert m.G(q[0]) == pytest.approx(g[0], rel=1e-15)
    np.testing.assert_allclose(m.G(q + np.array([0.0, 0.0, 2 * np.pi])), g, atol=1e-12)  # angle wrapped
    np.testing.assert_allclose(m.G_parts(q[:, 0], q[:, 1], q[:, 2]), g, rtol=1e-12, atol=1e-15)
    wrapped = m.G_parts(float(q[0, 0]), float(q[0, 1]), float(q[0, 2]) - 2 * np.pi)
    assert wrapped == pytest.approx(g[0], abs=1e-12)
    jet = jet_of(m.G_parts, q[3], 3)
    assert isinstance(jet, Jet)
    assert jet.constant == pytest.approx(g[3], abs=1e-15)
    np.testing.assert_allclose(jet.gradient(), m.grad_G(q[3]), rtol=1e-12, atol=1e-14)
    assert m.G(m.goal) == 0.0
    on = m.surface_point(np.array([[0.01, -0.02], [0.0, 0.003]]))
    np.testing.assert_allclose(m.G(on), 0.0, atol=1e-16)
    for bad in (np.zeros(2), np.full(3, np.nan), np.zeros((2, 4))):
        with pytest.raises(InvalidPoseError):
            m.G(bad)


def test_the_goal_jacobian_and_the_aligned_frame(nav3_k4: StableManifoldApprox) -> None:
    m = nav3_k4
    r = m.rotation
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-14)
    assert np.linalg.det(r) == pytest.approx(1.0)
    lam = m.eigenvalues
    assert lam is not None and abs(lam[2]) < 1e-9 * abs(lam[0]) and (lam[:2].real < 0).all()
    # for f₁ = −H∇φ the plane is range(H) = A(q*)⊥, so the normal is ±A(q*) = ±(cos θ*, sin θ*, 0)
    th = m.goal[2]
    np.testing.assert_allclose(m.normal, [np.cos(th), np.sin(th), 0.0], atol=1e-12)
    # e₁ is the eigenvector of the largest |λ|
    jac = m.jacobian
    assert jac is not None
    np.testing.assert_allclose(jac @ r[:, 0], lam[0].real * r[:, 0], atol=1e-9 * abs(lam[0]))


def test_orientation_matches_the_exact_manifold_under_the_sigma_sign_rule() -> None:
    """With control.sigma's sign rule (eq. 47), s·G of the approximation and of the exact G agree in sign."""
    nav = NormNavigation()
    approx = stable_manifold_for_navigation(nav, 4)
    exact = NormExactManifold()
    s_approx, s_exact = destabilising_sign(nav, approx), destabilising_sign(nav, exact)
    rng = np.random.default_rng(5)
    q = rng.uniform(-0.4, 0.4, size=(200, 3))
    ga, ge = s_approx * approx.G(q), s_exact * exact.G(q)
    keep = np.abs(ge) > 1e-3
    assert (np.sign(ga[keep]) == np.sign(ge[keep])).all()


# ---------------------------------------------------------------------------------------------------------
# errors and validation


def test_construction_errors() -> None:
    with pytest.raises(StableManifoldError, match="not an equilibrium"):
        approximate_stable_manifold(norm_f1, np.array([0.1, 0.2, 0.3]), 2)
    for bad_order in (0, 9, 2.0, True):
        with pytest.raises(StableManifoldError, match="order"):
            approximate_stable_manifold(norm_f1, np.zeros(3), bad_order)
    with pytest.raises(StableManifoldError, match="goal"):
        approximate_stable_manifold(norm_f1, np.zeros(2), 2)
    with pytest.raises(StableManifoldError, match="no zero eigenvalue"):
        approximate_stable_manifold(lambda x, y, t: (-x, -2.0 * y, -3.0 * t), np.zeros(3), 2)
    with pytest.raises(StableManifoldError, match="fewer than two"):
        approximate_stable_manifold(lambda x, y, t: (0.0 * x, -y * y, -t), np.zeros(3), 2)
    with pytest.raises(StableManifoldError, match="3 components"):
        approximate_stable_manifold(lambda x, y, t: (x, y), np.zeros(3), 2)
    with pytest.raises(StableManifoldError, match="Taylor-expanded"):
        approximate_stable_manifold(lambda x, y, t: (np.floor(x), y, t), np.zeros(3), 2)


def test_a_resonant_saddle_is_reported_as_singular() -> None:
    """In-plane eigenvalues −1 and +1 with λ₃ = 0: at order 2 the x₁x₂ term has 1·λ₁ + 1·λ₂ = λ₃."""

    def saddle(x, y, t):
        return (0.0 * x + y * t, -y, t + x * x)

    with pytest.raises(StableManifoldError, match="singular"):
        approximate_stable_manifold(saddle, np.zeros(3), 2)
    assert approximate_stable_manifold(saddle, np.zeros(3), 1).gammas[(1, 0)] == 0.0


def test_aligned_rotation_is_canonical_for_a_distinct_spectrum() -> None:
    jac = np.array([[0.0, 0.0, 0.0], [0.0, -3.0, 1.0], [0.0, 1.0, -2.0]])
    r = aligned_rotation(jac)
    _, v = np.linalg.eigh(jac[1:, 1:])
    strong = np.r_[0.0, v[:, 0]]
    assert abs(r[:, 0] @ strong) == pytest.approx(1.0)
    np.testing.assert_allclose(r[:, 2], [1.0, 0.0, 0.0])
    assert r[np.argmax(np.abs(r[:, 0])), 0] > 0
    np.testing.assert_allclose(aligned_rotation(-jac), r)  # the sign of the field does not change the frame


def test_approx_object_is_frozen_and_validated(nav3_k4: StableManifoldApprox) -> None:
    m = nav3_k4
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.order = 3  # type: ignore[misc]
    with pytest.raises(ValueError):
        m.goal[0] = 1.0
    with pytest.raises(TypeError):
        m.gammas[(2, 0)] = 1.0  # type: ignore[index]
    same = StableManifoldApprox(order=m.order, goal=m.goal, rotation=m.rotation, gammas=dict(m.gammas))
    q = m.goal + np.array([0.01, 0.02, -0.03])
    assert same.G(q) == m.G(q) and same.eigenvalues is None
    with pytest.raises(StableManifoldError, match="rotation"):
        StableManifoldApprox(order=2, goal=np.zeros(3), rotation=np.diag([1.0, 1.0, -1.0]), gammas={})
    with pytest.raises(StableManifoldError, match="gammas key"):
        StableManifoldApprox(order=2, goal=np.zeros(3), rotation=np.eye(3), gammas={(2, 1): 1.0})
    with pytest.raises(StableManifoldError, match="order"):
        StableManifoldApprox(order=0, goal=np.zeros(3), rotation=np.eye(3), gammas={})
    sparse = StableManifoldApprox(order=2, goal=np.zeros(3), rotation=np.eye(3), gammas={(1, 1): 2.0})
    assert sparse.G(np.array([0.1, 0.2, 0.3])) == pytest.approx(2.0 * 0.1 * 0.2 - 0.3)
    assert sparse.gammas[(0, 2)] == 0.0 and math.isclose(sparse.g_hat(0.1, 0.2), 0.04)
