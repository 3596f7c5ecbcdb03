"""Navigation functions, H, A, f₁, f₂, ξ, σ heuristics and the hybrid/experimental controllers."""

from __future__ import annotations

import numpy as np
import pytest

from control.camera_map import LINEAR_LANDMARK
from control.errors import ControlError, InvalidPoseError
from control.fields import (
    constraint_A,
    f1_general,
    f1_parts,
    f2_general,
    f2_parts,
    projection_H,
    stack,
    unicycle_B,
    xi_parts,
)
from control.hybrid import (
    ExperimentalParams,
    HybridParams,
    Mode,
    discrete_speed_scaling,
    hybrid_inputs,
    hybrid_transition,
    regulated_f2_inputs,
)
from control.navigation import (
    NormNavigation,
    SingleBeaconNavigation,
    ThreeBeaconNavigation,
    zeta_d_from_distance,
)
from control.sigma import (
    DivergenceSigma,
    ManifoldSigma,
    NormExactManifold,
    XiAscentSigma,
    center_direction,
    destabilising_sign,
)

NAV3 = ThreeBeaconNavigation.from_goal_pose(LINEAR_LANDMARK, [0.0, -1.6, 0.0], kappa=1000.0)
NAV1 = SingleBeaconNavigation(goal=np.array([0.0, -1.5, 0.0]))
NORM = NormNavigation()


def inside_samples(nav, n: int, box, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    lo, hi = np.array(box[0]), np.array(box[1])
    q = rng.uniform(lo, hi, size=(40 * n, 3))
    q = q[nav.inside(q)]
    assert len(q) >= n
    return q[:n]


SAMPLES = {
    "three": (NAV3, inside_samples(NAV3, 200, ([-3, -4.5, -1], [3, -0.2, 1]))),
    "single": (NAV1, inside_samples(NAV1, 200, ([-4, -4, -3], [4, 4, 3]))),
    "norm": (NORM, inside_samples(NORM, 200, ([-2, -2, -2], [2, 2, 2]))),
}


@pytest.mark.parametrize("name", list(SAMPLES))
def test_gradient_matches_finite_differences(name: str) -> None:
    nav, q = SAMPLES[name]
    phi, grad, ok = nav.evaluate(q)
    assert ok.all() and (phi >= 0).all()
    h = 1e-7
    fd = np.stack([(nav.evaluate(q + h * e)[0] - nav.evaluate(q - h * e)[0]) / (2 * h) for e in np.eye(3)], axis=1)
    scale = np.maximum(np.abs(grad).max(axis=1, keepdims=True), 1e-9)
    assert np.max(np.abs(fd - grad) / scale) < 1e-5


def test_navigation_function_properties() -> None:
    assert NAV3.value(NAV3.goal) == pytest.approx(0.0, abs=1e-15)
    np.testing.assert_allclose(NAV3.gradient(NAV3.goal), 0.0, atol=1e-12)
    _, q = SAMPLES["three"]
    phi, _, _ = NAV3.evaluate(q)
    assert (phi > 0).all() and (phi < 1).all()
    # outside Q: φ = 1 and no gradient in the batch form, an exception in the strict form
    out = np.array([[0.0, -1.6, 1.2]])  # turned away: the beacons leave the field of view
    phi, grad, ok = NAV3.evaluate(out)
    assert not ok[0] and phi[0] == 1.0 and np.isnan(grad).all()
    with pytest.raises(InvalidPoseError):
        NAV3.value(out)
    assert zeta_d_from_distance(1.0, 4.0) == pytest.approx(2 * np.arcsin(1 / 8))
    with pytest.raises(ControlError):
        zeta_d_from_distance(1.0, 0.4)


def test_navigation_explodes_near_the_field_of_view() -> None:
    # approaching the visibility boundary φ → 1
    qs = np.array([[0.0, -1.6, t] for t in np.linspace(0, 0.2, 5)])
    phi = NAV3.evaluate(qs)[0]
    assert np.all(np.diff(phi) > 0)
    edge = np.array([[0.0, -1.6, 0.5 - np.arctan(0.5 / 1.6) - 1e-6]])
    assert NAV3.evaluate(edge)[0][0] > 0.99


def test_H_idempotent_symmetric_and_A_is_its_kernel() -> None:
    th = np.random.default_rng(1).uniform(-3, 3, 100)
    B = unicycle_B(th)
    H = projection_H(B)
    np.testing.assert_allclose(H @ H, H, atol=1e-14)
    np.testing.assert_allclose(H, np.transpose(H, (0, 2, 1)), atol=1e-14)
    A = constraint_A(B)
    np.testing.assert_allclose(A, np.stack([np.cos(th), np.sin(th), np.zeros_like(th)], axis=1), atol=1e-14)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", H, A), 0, atol=1e-14)


@pytest.mark.parametrize("name", list(SAMPLES))
def test_f2_is_phi_invariant_and_f1_descends(name: str) -> None:
    nav, q = SAMPLES[name]
    _, g, _ = nav.evaluate(q)
    th = q[:, 2]
    f1 = stack(f1_parts(*g.T, th))
    f2 = stack(f2_parts(*g.T, th))
    B = unicycle_B(th)
    np.testing.assert_allclose(f1, f1_general(B, g), atol=1e-12)
    np.testing.assert_allclose(f2, f2_general(B, g), atol=1e-12)
    scale = np.sum(g * g, axis=1)
    lf2 = np.sum(g * f2, axis=1)  # L_f₂ φ (eq. 24)
    assert np.max(np.abs(lf2) / scale) < 1e-14
    lf1 = np.sum(g * f1, axis=1)  # φ̇ = −‖H∇φ‖² (eq. 19)
    assert (lf1 <= 0).all()
    np.testing.assert_allclose(lf1, -np.sum(f1 * f1, axis=1), rtol=1e-10, atol=1e-300)
    # both satisfy the constraint A(q)ᵀq̇ = 0 (eq. 13)
    A = constraint_A(B)
    assert np.abs(np.sum(A * f1, axis=1)).max() < 1e-12 * np.sqrt(scale).max()
    assert np.abs(np.sum(A * f2, axis=1)).max() < 1e-12 * np.sqrt(scale).max()
    xi = xi_parts(*g.T, th)
    assert ((xi >= 0) & (xi <= 1 + 1e-12)).all()


def test_f1_never_increases_phi_along_its_flow() -> None:
    _, q = SAMPLES["three"]
    q = q[:50].copy()
    phi_prev = NAV3.evaluate(q)[0]
    for _ in range(200):
        _, g, _ = NAV3.evaluate(q)
        d = stack(f1_parts(*g.T, q[:, 2])) / np.linalg.norm(g, axis=1, keepdims=True)
        q = q + 1e-4 * d
        phi = NAV3.evaluate(q)[0]
        assert (phi <= phi_prev * (1 + 1e-12)).all()
        phi_prev = phi


def test_sigma1_is_divergence_of_f2() -> None:
    nav, q = SAMPLES["three"]
    q = q[:30]
    _, g, _ = nav.evaluate(q)
    h = 1e-6

    def f2_at(p: np.ndarray) -> np.ndarray:
        gg = nav.evaluate(p)[1]
        return stack(f2_parts(*gg.T, p[:, 2]))

    div = sum((f2_at(q + h * e)[:, i] - f2_at(q - h * e)[:, i]) / (2 * h) for i, e in enumerate(np.eye(3)))
    s1 = DivergenceSigma()(q, g)
    np.testing.assert_allclose(s1, div, rtol=1e-4, atol=1e-6 * np.abs(div).max())


def test_sigma2_is_derivative_of_xi_along_f2() -> None:
    nav, q = SAMPLES["three"]
    q = q[:30]
    _, g, _ = nav.evaluate(q)
    s2 = XiAscentSigma(nav)(q, g)
    f2 = stack(f2_parts(*g.T, q[:, 2]))

    def xi_at(p: np.ndarray) -> np.ndarray:
        gg = nav.evaluate(p)[1]
        return xi_parts(*gg.T, p[:, 2])

    h = 1e-7
    fd = (xi_at(q + h * f2) - xi_at(q - h * f2)) / (2 * h)
    np.testing.assert_allclose(s2, fd, rtol=1e-4, atol=1e-6 * np.abs(fd).max())


def test_sigma3_sign_destabilises_center_manifold() -> None:
    # docs/paper-corrections.md misprint 6: the printed sign stabilises W^c; the rule picks the opposite.
    m = NormExactManifold()
    s = destabilising_sign(NORM, m)
    assert s == -1.0
    v0 = center_direction(NORM)
    np.testing.assert_allclose(np.abs(v0), [1, 0, 0], atol=1e-12)  # W^c of ‖q‖² is the x axis
    # start next to W^c (the x axis) at x = −0.5 and follow sign(σ)f₂: with the chosen sign the distance to W^c
    # grows, with the printed (opposite) sign it shrinks
    def distance_after(sign: float) -> float:
        sigma = ManifoldSigma(m, sign)
        q = np.array([[-0.5, 1e-3, 1e-3]])
        for _ in range(4000):
            _, g, _ = NORM.evaluate(q)
            q = q + 1e-3 * stack(f2_parts(*g.T, q[:, 2])) * np.sign(sigma(q, g))[:, None]
        return float(np.hypot(q[0, 1], q[0, 2]))

    d0 = np.hypot(1e-3, 1e-3)
    assert distance_after(s) > 5 * d0
    assert distance_after(-s) < 0.5 * d0


def test_hybrid_transitions() -> None:
    p = HybridParams(gamma=0.01, delta=0.5, epsilon=1e-3)
    mode = np.array([Mode.F1, Mode.F1, Mode.F2, Mode.F2, Mode.F2, Mode.F1])
    phi = np.array([0.5, 0.5, 0.5, 0.5, 0.5, 1e-4])
    xi = np.array([0.005, 0.2, 0.6, 0.2, 0.2, 0.3])
    flipped = np.array([False, False, False, True, False, False])
    new = hybrid_transition(mode, phi, xi, flipped, p)
    assert new.tolist() == [Mode.F2, Mode.F1, Mode.F1, Mode.F1, Mode.F2, Mode.DONE]
    with pytest.raises(ControlError):
        HybridParams(gamma=0.5, delta=0.2)


def test_hybrid_inputs_reproduce_fields() -> None:
    _, q = SAMPLES["three"]
    _, g, _ = NAV3.evaluate(q)
    th = q[:, 2]
    sig = np.ones(len(q))
    for mode, parts in ((Mode.F1, f1_parts), (Mode.F2, f2_parts)):
        u = hybrid_inputs(g, th, sig, np.full(len(q), mode))
        qdot = np.stack([-np.sin(th) * u[:, 0], np.cos(th) * u[:, 0], u[:, 1]], axis=1)
        np.testing.assert_allclose(qdot, stack(parts(*g.T, th)), atol=1e-12)


def test_regulated_f2_moves_phi_towards_target() -> None:
    _, q = SAMPLES["three"]
    phi, g, _ = NAV3.evaluate(q)
    th = q[:, 2]
    params = ExperimentalParams(beta=1.0, phi_target=0.5)
    u = regulated_f2_inputs(g, th, phi, np.ones(len(q)), params)
    qdot = np.stack([-np.sin(th) * u[:, 0], np.cos(th) * u[:, 0], u[:, 1]], axis=1)
    phidot = np.sum(g * qdot, axis=1)  # eq. 62 without noise: βγ(φ* − φ)
    expected = params.beta * (params.phi_target - phi) * np.sum(stack(f1_parts(*g.T, th)) ** 2, axis=1)
    np.testing.assert_allclose(phidot, expected, rtol=1e-9, atol=1e-12)
    assert (np.sign(phidot[np.abs(phi - 0.5) > 0.01]) == np.sign(0.5 - phi[np.abs(phi - 0.5) > 0.01])).all()


def test_discrete_speed_scaling() -> None:
    u = np.array([[0.02, 0.01], [-0.5, 0.1], [0.0, 0.3], [0.01, 5.0]])
    out = discrete_speed_scaling(u, speed_mps=0.2, max_turn_radps=0.6)
    assert out[0, 0] == pytest.approx(0.2) and out[0, 1] == pytest.approx(0.1)
    assert out[1, 0] == pytest.approx(-0.2)
    assert out[2, 0] == 0 and out[2, 1] == pytest.approx(0.6)
    assert abs(out[3, 1]) == pytest.approx(0.6) and out[3, 0] < 0.2  # saturated turn shrinks both
    assert np.isfinite(out).all()
