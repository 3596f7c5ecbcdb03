"""Benchmark and accuracy figures for σ₃'s stable-manifold approximation (control.stable_manifold).

Run: ``.venv/bin/python -m bench.stable_manifold``. Prints the jet cost of the three-beacon f₁, the time per
construction for k = 1 … 8, the norm case's coefficients against the closed form, and the distance of ĝ_k to
the exact (norm case) manifold.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.integrate import solve_ivp
from scipy.special import j0, j1

from control.camera_map import LINEAR_LANDMARK
from control.fields import f1_parts
from control.navigation import ThreeBeaconNavigation
from control.stable_manifold import approximate_stable_manifold, navigation_f1_field
from control.taylor import Jet


def _norm_f1(x, y, th):  # type: ignore[no-untyped-def]
    return f1_parts(2.0 * x, 2.0 * y, 2.0 * th, th)


def _count_jet_operations(fn, point: np.ndarray, order: int) -> tuple[int, float]:  # type: ignore[no-untyped-def]
    count = 0
    original = Jet._new.__func__  # type: ignore[attr-defined]

    def counting(cls, c, o):  # type: ignore[no-untyped-def]
        nonlocal count
        count += 1
        return original(cls, c, o)

    Jet._new = classmethod(counting)  # type: ignore[method-assign, assignment]
    try:
        fn(*Jet.variables(point, order))
    finally:
        Jet._new = classmethod(original)  # type: ignore[method-assign, assignment]
    tic = time.perf_counter()
    for _ in range(5):
        fn(*Jet.variables(point, order))
    return count, (time.perf_counter() - tic) / 5


def _timed(fn, goal: np.ndarray, k: int, repeat: int = 5) -> float:  # type: ignore[no-untyped-def]
    tic = time.perf_counter()
    for _ in range(repeat):
        approximate_stable_manifold(fn, goal, k)
    return (time.perf_counter() - tic) / repeat


def _shoot(fn, goal: np.ndarray, x12: np.ndarray) -> np.ndarray:  # type: ignore[no-untyped-def]
    """The true W^s point above (x₁, x₂): secant on z so that the forward flow ends at q*, not on W^c."""
    tangent = approximate_stable_manifold(fn, goal, 1)
    rot = tangent.rotation
    lam = tangent.eigenvalues
    assert lam is not None
    t_end = 40.0 / float(np.abs(lam[1].real))

    def offset(z: float) -> float:
        q0 = goal + rot @ np.array([x12[0], x12[1], z])
        sol = solve_ivp(lambda t, q: np.array(fn(q[0], q[1], q[2])), (0.0, t_end), q0,
                        method="LSODA", rtol=1e-12, atol=1e-14)
        return float((sol.y[:, -1] - goal) @ rot[:, 2])

    z0, z1 = 0.0, 1e-3
    f0, f1 = offset(z0), offset(z1)
    for _ in range(20):
        if f1 == f0:
            break
        z0, z1, f0 = z1, z1 - f1 * (z1 - z0) / (f1 - f0), f1
        f1 = offset(z1)
        if abs(z1 - z0) < 1e-14:
            break
    point: np.ndarray = goal + rot @ np.array([x12[0], x12[1], z1])
    return point


def main(argv: list[str] | None = None) -> None:
    nav = ThreeBeaconNavigation.from_goal_pose(LINEAR_LANDMARK, np.array([0.2, -1.5, 0.1]))
    f1 = navigation_f1_field(nav)
    for order in (6, 8):
        n, t = _count_jet_operations(f1, nav.goal, order)
        print(f"three-beacon f1 on jets, order {order}: {n} jet operations, {1e3 * t:.1f} ms per evaluation")
    print("\ntime per construction (ms)")
    print("k   norm   three-beacon")
    for k in range(1, 9):
        print(f"{k}  {1e3 * _timed(_norm_f1, np.zeros(3), k):6.1f}  {1e3 * _timed(f1, nav.goal, k):6.1f}")

    print("\nnorm case, world coefficients of −G (closed form: x + yθ/2 + yθ³/48 − yθ⁵/480 − 331yθ⁷/645120)")
    m = approximate_stable_manifold(_norm_f1, np.zeros(3), 8)
    g = m.G_parts(*Jet.variables(np.zeros(3), 8))
    closed = {(1, 0, 0): 1.0, (0, 1, 1): 1 / 2, (0, 1, 3): 1 / 48, (0, 1, 5): -1 / 480}
    closed[(0, 1, 7)] = -331 / 645120
    for e, want in closed.items():
        got = -g.coefficient(e)
        print(f"  x^{e[0]} y^{e[1]} θ^{e[2]}: {got: .12e}  closed form {want: .12e}  diff {got - want: .1e}")

    print("\nnorm case: max |J0(θ)l − J1(θ)s| on ĝ_k, ‖(y, θ)‖ = ρ")
    angles = np.linspace(0, 2 * np.pi, 96, endpoint=False)
    print("k   " + "  ".join(f"ρ={r:<7}" for r in (0.1, 0.3, 0.5, 1.0)))
    for k in (1, 2, 4, 6, 8):
        m = approximate_stable_manifold(_norm_f1, np.zeros(3), k)
        row = []
        for rho in (0.1, 0.3, 0.5, 1.0):
            q = m.surface_point(rho * np.c_[np.cos(angles), np.sin(angles)])
            x, y, th = q.T
            c, s = np.cos(th), np.sin(th)
            row.append(np.abs(j0(th) * (x * c + y * s) - j1(th) * (-x * s + y * c)).max())
        print(f"{k}   " + "  ".join(f"{v:.2e}" for v in row))

    print("\nthree-beacon f1 (goal (0.2, -1.5, 0.1)): max |G_k| on the integrated W^s, ‖(x1, x2)‖ = ρ")
    radii = (0.01, 0.03, 0.1)
    truth = {
        rho: np.array([_shoot(f1, nav.goal, rho * np.array([np.cos(a), np.sin(a)]))
                       for a in np.linspace(0, 2 * np.pi, 8, endpoint=False)])
        for rho in radii
    }
    print("k   " + "  ".join(f"ρ={r:<7}" for r in radii))
    for k in range(1, 9):
        m = approximate_stable_manifold(f1, nav.goal, k)
        print(f"{k}   " + "  ".join(f"{np.abs(m.G(truth[r])).max():.2e}" for r in radii))


if __name__ == "__main__":
    main()
