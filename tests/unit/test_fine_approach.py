"""The fine approach (control/fine_approach.py) alone and inside the state machine."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control import fine_approach as fa
from control.camera_map import LINEAR_LANDMARK
from control.navigation import ThreeBeaconNavigation
from control.sigma import ManifoldSigma, destabilising_sign
from control.stable_manifold import stable_manifold_for_navigation
from control.supervisor import Observation, State, Supervisor, SupervisorParams

GOAL = (0.0, -1.6, 0.0)
P = fa.FineParams()
DT = 1 / 30


def move(q: tuple[float, float, float], v: float, w: float, dt: float = DT) -> tuple[float, float, float]:
    return (q[0] - math.sin(q[2]) * v * dt, q[1] + math.cos(q[2]) * v * dt, q[2] + w * dt)


def execute(plan: fa.Plan, q: tuple[float, float, float], steps: int = 3000, params: fa.FineParams = P,
            walked: list[float] | None = None, phases: list[fa.Phase] | None = None) -> tuple[float, float, float]:
    for _ in range(steps):
        plan, v, w = fa.command(plan, q, params, 0.1)
        if phases is not None and (not phases or phases[-1] != plan.phase):
            phases.append(plan.phase)
        if plan.phase == fa.Phase.DONE:
            return q
        q = move(q, v, w)
        if walked is not None:
            walked.append(abs(v) * DT)
    raise AssertionError(f"plan did not finish: {plan}")


def test_goal_frame_errors() -> None:
    assert fa.goal_frame_errors((0.05, -1.58, 0.1), GOAL) == pytest.approx((0.02, 0.05, 0.1))
    # a goal facing −x (θ* = π/2): its lateral axis is +y, its forward axis −x
    assert fa.goal_frame_errors((0.0, 1.0, math.pi / 2), (0.0, 0.0, math.pi / 2)) == pytest.approx((0.0, 1.0, 0.0))
    expected = (2.0, 0.0, 2.0 - math.pi / 2)
    assert fa.goal_frame_errors((-2.0, 0.0, 2.0), (0.0, 0.0, math.pi / 2)) == pytest.approx(expected)


@pytest.mark.parametrize("q0", [(0.05, -1.6, 0.0), (-0.06, -1.55, 0.1), (0.03, -1.67, -0.2), (-0.02, -1.62, 0.05),
                                (0.0, -1.65, 0.0), (0.004, -1.6, 0.15)])  # fmt: skip
def test_the_manoeuvre_ends_at_the_goal_without_noise(q0: tuple[float, float, float]) -> None:
    plan = fa.plan(q0, GOAL, P)
    q = execute(plan, q0)
    e_lon, e_lat, dth = fa.goal_frame_errors(q, GOAL)
    assert math.hypot(e_lon, e_lat) < 0.005 and abs(dth) < 0.01, (q0, q)


V = fa.FineParams(tilted_return=True)


@pytest.mark.parametrize("q0", [(0.05, -1.6, 0.0), (-0.06, -1.55, 0.1), (0.03, -1.67, -0.2), (-0.02, -1.62, 0.05),
                                (0.0, -1.65, 0.0), (0.004, -1.6, 0.15), (0.03, -1.75, 0.0)])  # fmt: skip
def test_the_tilted_return_ends_at_the_goal_on_about_half_the_path(q0: tuple[float, float, float]) -> None:
    straight: list[float] = []
    execute(fa.plan(q0, GOAL, P), q0, walked=straight)
    tilted: list[float] = []
    phases: list[fa.Phase] = []
    q = execute(fa.plan(q0, GOAL, V, tilt_window=(-0.25, 0.25)), q0, params=V, walked=tilted, phases=phases)
    e_lon, e_lat, dth = fa.goal_frame_errors(q, GOAL)
    assert math.hypot(e_lon, e_lat) < 0.005 and abs(dth) < 0.01, (q0, q)
    e_lat0 = fa.goal_frame_errors(q0, GOAL)[1]
    if abs(e_lat0) > P.position_tol_m:  # a real shift: the V (e / sin α) against the shift and return (≈ 2e / sin α)
        assert fa.Phase.RETURN in phases, phases
        assert sum(tilted) < 0.75 * sum(straight), (sum(tilted), sum(straight))
    else:
        assert sum(tilted) <= sum(straight) + 1e-9


def test_with_the_tilted_return_a_robot_far_enough_behind_walks_straight_to_the_goal() -> None:
    q0 = (0.03, -1.75, 0.0)  # 15 cm behind, 3 cm to the side: atan(0.2) is inside the window
    plan = fa.plan(q0, GOAL, V, tilt_window=(-0.25, 0.25))
    assert plan.phase == fa.Phase.TURN and plan.return_heading_rad == pytest.approx(math.atan(0.03 / 0.15))
    walked: list[float] = []
    phases: list[fa.Phase] = []
    q = execute(plan, q0, params=V, walked=walked, phases=phases)
    assert fa.Phase.SHIFT not in phases and math.hypot(q[0] - GOAL[0], q[1] - GOAL[1]) < 0.005
    assert sum(walked) == pytest.approx(math.hypot(0.03, 0.15), abs=0.01)  # the straight line, no detour
    # the same start with a window too narrow for that tilt: shift first
    assert fa.plan(q0, GOAL, V, tilt_window=(-0.1, 0.1)).phase == fa.Phase.TILT


def test_the_return_tilt_is_the_straight_way_to_the_goal_inside_the_window() -> None:
    # behind the goal (e_lon < 0) after a backward shift, 2 cm to the left: β = −atan(0.02 / −0.1) = +0.197
    beta = fa.return_tilt(-0.1, 0.02, -1.0, (-0.25, 0.25))
    assert beta is not None and beta == pytest.approx(math.atan(0.2))
    # walking forwards at θ* + β from there moves (cos β, −sin β) per metre: onto the goal
    s = 0.1 / math.cos(beta)
    assert (-0.1 + s * math.cos(beta), 0.02 - s * math.sin(beta)) == pytest.approx((0.0, 0.0), abs=1e-12)
    assert fa.return_tilt(-0.1, 0.05, -1.0, (-0.25, 0.25)) is None  # atan(0.5) is outside the window
    assert fa.return_tilt(0.1, 0.02, -1.0, (-0.25, 0.25)) is None  # not yet past the goal's line
    assert fa.return_tilt(-0.1, 0.02, -1.0, (0.0, 0.0)) is None  # tilted_return off: an empty window


def test_the_tilt_respects_the_window_of_visible_headings() -> None:
    plan = fa.plan((0.05, -1.6, 0.0), GOAL, P, tilt_window=(-0.06, 0.3))
    assert plan.shift_direction == -1.0  # the shift walks away from the landmark, where the beacons draw together
    assert abs(plan.shift_heading_rad - GOAL[2]) <= 0.06 + 1e-12
    q = execute(plan, (0.05, -1.6, 0.0), steps=6000)
    assert math.hypot(q[0] - GOAL[0], q[1] - GOAL[1]) < 0.006
    none = fa.plan((0.05, -1.6, 0.0), GOAL, P, tilt_window=(0.1, -0.1))  # no tilt allowed at all
    assert none.phase == fa.Phase.ALIGN


def test_bad_parameters() -> None:
    with pytest.raises(ValueError, match="max_tilt_rad"):
        fa.FineParams(max_tilt_rad=0.0)
    with pytest.raises(ValueError, match="attempts"):
        fa.FineParams(attempts=0)


# ------------------------------------------------------------------------------------ in the state machine

NAV = ThreeBeaconNavigation.from_goal_pose(LINEAR_LANDMARK, list(GOAL), fov_half_rad=0.5, kappa=1000.0)
_M = stable_manifold_for_navigation(NAV, 2)
SIGMA = ManifoldSigma(_M, destabilising_sign(NAV, _M))


def run(start: tuple[float, float, float], params: SupervisorParams, noise_m: float, seed: int
        ) -> tuple[tuple[float, float, float], list[State]]:
    """30 Hz, the gait speeds of RHex (0.1/0.2/0.3 m/s), a pose estimate with Gaussian noise."""
    rng = np.random.default_rng(seed)
    sup = Supervisor(None, None, params)
    sup.set_goal(NAV, SIGMA, 0.0)
    q = start
    states: list[State] = []
    for k in range(30 * 120):
        meas = (q[0] + rng.normal(0, noise_m), q[1] + rng.normal(0, noise_m), q[2] + rng.normal(0, noise_m))
        d = sup.step(Observation(k * DT, meas, True, True, None, frame_t_s=k * DT))
        states.append(d.state)
        if d.state == State.DONE:
            break
        speeds = (0.1, 0.2, 0.3)
        v = 0.0 if d.forward_mps == 0 else math.copysign(min(speeds, key=lambda s: abs(s - abs(d.forward_mps))),
                                                         d.forward_mps)  # fmt: skip
        q = move(q, v, d.turn_radps)
    return q, states


@pytest.mark.parametrize("start", [(0.3, -2.8, 0.1), (-0.4, -2.2, -0.2), (0.2, -1.9, 0.0)])
def test_with_the_fine_approach_the_robot_stops_within_a_centimetre(start: tuple[float, float, float]) -> None:
    params = SupervisorParams(settle_dwell_s=0.5, fine=fa.FineParams(), pose_filter_gain=0.3)
    q, states = run(start, params, 0.002, 1)
    assert states[-1] == State.DONE and State.FINE in states
    # DONE when the standing mean is within 1 cm; the truth adds the estimate's noise (2 mm a frame here)
    assert math.hypot(q[0] - GOAL[0], q[1] - GOAL[1]) < 0.015
    assert abs(q[2] - GOAL[2]) < 0.03


def test_radius_zero_keeps_the_papers_ending() -> None:
    params = SupervisorParams(settle_dwell_s=0.5, pose_filter_gain=0.3)
    _, states = run((0.3, -2.8, 0.1), params, 0.002, 1)
    assert State.FINE not in states and states[-1] == State.DONE
