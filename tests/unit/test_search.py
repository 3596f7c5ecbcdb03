"""The search and recovery (control.search, and the state machine around it) on bearings alone.

A bearings-level camera: a beacon is seen when its bearing lies inside the lens's half field of view; the pose
is known (valid) only when all three are seen, as with the vision pipeline. The robot is a unicycle at 10 Hz.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from control.camera_map import LINEAR_LANDMARK, camera_map
from control.navigation import ThreeBeaconNavigation
from control.search import Situation, ViewGeometry, diagnose, heading_window, predicted_span, walk_turn
from control.sigma import ManifoldSigma, destabilising_sign
from control.stable_manifold import stable_manifold_for_navigation
from control.supervisor import Observation, State, Supervisor, SupervisorParams

LENS_HALF = math.atan(320 / 520)  # the default 640 px, fx = 520 px camera
NAV = ThreeBeaconNavigation.from_goal_pose(
    LINEAR_LANDMARK, [0.0, -1.6, 0.0], fov_half_rad=LENS_HALF - 0.05, d_max_m=4.0, kappa=1000.0
)
_M = stable_manifold_for_navigation(NAV, 2)
SIGMA = ManifoldSigma(_M, destabilising_sign(NAV, _M))
VIEW = ViewGeometry(NAV.zeta_max, NAV.zeta_min, NAV.zeta_d, LINEAR_LANDMARK, 0.03)
DT = 0.1


def seen_from(q: tuple[float, float, float]) -> tuple[float | None, float | None, float | None]:
    z = camera_map(np.asarray(q, dtype=float), LINEAR_LANDMARK)
    return tuple(float(v) if abs(v - math.pi / 2) < LENS_HALF else None for v in z)  # type: ignore[return-value]


def shortest_rotation_into_q(q: tuple[float, float, float]) -> float | None:
    """Brute force: the rotation (rad, left positive) of least magnitude that puts the pose inside Q."""
    a = np.linspace(0.0, math.pi, 3141)
    signed = np.stack([a, -a], axis=1).reshape(-1)  # 0, -0, a1, -a1, ... in order of magnitude
    poses = np.stack([np.full_like(signed, q[0]), np.full_like(signed, q[1]), q[2] + signed], axis=1)
    inside = NAV.inside(poses)
    return float(signed[np.argmax(inside)]) if inside.any() else None


# --------------------------------------------------------------------------------------------------- diagnose


def test_nothing_seen_sweeps_towards_the_side_last_seen() -> None:
    assert diagnose(None, VIEW).situation == Situation.NOTHING_SEEN
    assert diagnose((None, None, None), VIEW, last_turn_sign=-1.0).turn_sign == -1.0
    assert diagnose((math.nan, None, None), VIEW).turn_sign == 1.0  # NaN counts as not seen; default left


def test_missing_beacons_on_the_left_turn_left_and_on_the_right_turn_right() -> None:
    right_edge = math.pi / 2 - 0.3
    assert diagnose((None, None, right_edge), VIEW).situation == Situation.BEACONS_LEFT
    assert diagnose((None, None, right_edge), VIEW).turn_sign == 1.0
    assert diagnose((None, 1.5, 1.3), VIEW).turn_sign == 1.0
    assert diagnose((1.9, None, None), VIEW).situation == Situation.BEACONS_RIGHT
    assert diagnose((1.9, 1.7, None), VIEW).turn_sign == -1.0


@pytest.mark.parametrize("seed", range(3))
def test_search_direction_is_the_shortest_rotation_into_q(seed: int) -> None:
    """From random poses in front of the landmark with part of it out of view (but a rotation enters Q), the
    diagnosed turn is the direction of the shortest rotation into Q, found by brute force."""
    rng = np.random.default_rng(seed)
    checked = 0
    while checked < 40:
        q = (rng.uniform(-2.0, 2.0), rng.uniform(-3.8, -1.0), rng.uniform(-1.2, 1.2))
        seen = seen_from(q)
        n_seen = sum(z is not None for z in seen)
        if n_seen in (0, 3):
            continue
        a = shortest_rotation_into_q(q)
        if a is None or abs(a) < 1e-9:
            continue
        d = diagnose(seen, VIEW)
        assert d.situation in (Situation.BEACONS_LEFT, Situation.BEACONS_RIGHT), (q, seen, d)
        assert d.turn_sign == math.copysign(1.0, a), (q, seen, d, a)
        checked += 1


def test_all_three_past_a_limit_turn_towards_them() -> None:
    q = (0.0, -1.6, -0.22)  # turned right: b1 between Q's left limit and the lens's edge
    seen = seen_from(q)
    assert all(z is not None for z in seen) and not NAV.inside(np.asarray(q)[None, :])[0]
    d = diagnose(seen, VIEW)
    assert d.situation == Situation.BEACONS_LEFT and d.turn_sign == 1.0


@pytest.mark.parametrize(
    ("q", "expected"),
    [
        ((0.0, -4.3, 0.0), Situation.TOO_FAR),  # beyond the range barrier
        ((-2.5, -0.5, -1.3), Situation.TOO_FAR),  # facing the landmark obliquely: ζ₁ − ζ₃ is tiny
        ((2.4, -2.3, 0.75), Situation.TOO_FAR),
        ((0.0, -0.6, 0.0), Situation.TOO_CLOSE),  # b1 and b3 outside the lens on both sides
        ((0.1, -0.8, 0.25), Situation.TOO_CLOSE),
        ((0.0, -1.6, 0.0), Situation.IN_VIEW),
    ],
)
def test_recovery_situations_from_bearings_alone(q: tuple[float, float, float], expected: Situation) -> None:
    d = diagnose(seen_from(q), VIEW)
    assert d.situation == expected, d
    if expected != Situation.IN_VIEW:  # and no rotation alone could enter Q
        assert shortest_rotation_into_q(q) is None


def test_in_view_without_a_pose_turns_towards_the_centre_of_q() -> None:
    """All three inside Q's limits, but no usable pose (e.g. b3's blob touching the image border): turn so that
    the image of the landmark is centred between Q's limits — the way that gives both ends the most room."""
    centre = (VIEW.zeta_max + VIEW.zeta_min) / 2
    b3_near_right = (centre + 0.36, centre + 0.11, VIEW.zeta_min + 0.06)  # mean bearing left of centre, span right
    d = diagnose(b3_near_right, VIEW)
    assert d.situation == Situation.IN_VIEW
    assert d.turn_sign == -1.0  # right: every bearing grows, b3 leaves the right edge (the mean would say left)
    mirrored = tuple(2 * centre - z for z in reversed(b3_near_right))
    assert diagnose(mirrored, VIEW).turn_sign == 1.0
    assert diagnose((centre + 0.3, centre, centre - 0.3), VIEW).turn_sign == 0.0  # centred: rotation cannot help


def test_too_close_is_predicted_from_two_seen_beacons() -> None:
    q = (0.0, -0.75, 0.4)  # turned left: b1, b2 seen, b3 beyond the right edge; too close to fit all three
    seen = seen_from(q)
    assert seen[2] is None and seen[0] is not None and seen[1] is not None
    span = predicted_span(seen, LINEAR_LANDMARK)
    z = camera_map(np.asarray(q), LINEAR_LANDMARK)
    assert span == pytest.approx(z[0] - z[2], rel=0.15)  # the prediction is close to the truth
    assert diagnose(seen, VIEW).situation == Situation.TOO_CLOSE


def test_out_of_order_is_reported() -> None:
    assert diagnose((1.4, 1.5, 1.6), VIEW).situation == Situation.OUT_OF_ORDER


def test_walk_turn_keeps_the_seen_beacons_in_view() -> None:
    rng = np.random.default_rng(5)
    for _ in range(200):
        q = (rng.uniform(-2.5, 2.5), rng.uniform(-4.5, -0.4), rng.uniform(-0.8, 0.8))
        seen = seen_from(q)
        if any(z is None for z in seen):
            continue
        lo, hi = heading_window(seen, VIEW)
        for backwards in (False, True):
            delta = walk_turn(seen, VIEW, q, (0.0, -1.6), backwards, gain=1.0)
            if lo <= hi:
                assert lo - 1e-12 <= delta <= hi + 1e-12


def test_walk_turn_heads_for_the_target_when_the_view_allows() -> None:
    q = (0.0, -4.3, 0.2)  # the goal straight ahead at bearing π/2 + 0.2 after the turn: turn right by 0.2
    assert walk_turn(seen_from(q), VIEW, q, (0.0, -1.6), False, gain=1.0) == pytest.approx(-0.2)


# ----------------------------------------------------------------------------------------- the state machine


def observe(q: np.ndarray, t: float) -> Observation:
    seen = seen_from(tuple(q))  # type: ignore[arg-type]
    valid = all(z is not None for z in seen)
    vals = [z for z in seen if z is not None]
    return Observation(t, tuple(q) if valid else None, True, valid, float(np.mean(vals)) if vals else None,
                       seen=seen)


def move(q: np.ndarray, v: float, w: float) -> np.ndarray:
    return q + DT * np.array([-np.sin(q[2]) * v, np.cos(q[2]) * v, w])


def run(q0: tuple[float, float, float], steps: int, params: SupervisorParams | None = None
        ) -> tuple[np.ndarray, list[State], Supervisor]:
    sup = Supervisor(None, None, params or SupervisorParams())
    sup.set_goal(NAV, SIGMA, 0.0)
    q = np.asarray(q0, dtype=float)
    states: list[State] = []
    for k in range(steps):
        d = sup.step(observe(q, k * DT))
        states.append(d.state)
        if d.state in (State.DONE, State.FAILED):
            break
        q = move(q, d.forward_mps, d.turn_radps)
    return q, states, sup


@pytest.mark.parametrize(
    "start",
    [
        (-1.0, -3.0, 0.3),  # turned left of the landmark: only b1 in the image
        (-0.083, -1.93, 0.308),  # 0.34 m from the goal, one beacon just outside the image
        (1.262, -1.443, 0.748),
        (0.0, -4.3, 0.1),  # beyond the range barrier
        (2.438, -2.673, -0.405),  # far to the side: oblique
        (0.0, -0.6, 0.0),  # too close: backs away
    ],
)
def test_from_outside_q_enters_q_and_reaches_the_goal(start: tuple[float, float, float]) -> None:
    q, states, sup = run(start, 6000)
    assert State.F2 in states, f"never entered Q: {sup.search_report()}"
    first_servo = states.index(State.F2) if states[0] != State.F2 else 0
    assert states[-1] == State.DONE, (states[-1], sup.search_report(), q)
    assert math.hypot(q[0], q[1] + 1.6) < 0.05
    report = sup.search_report()
    assert report.failure is None and report.never_seen == ()
    assert first_servo < len(states)


def observe_with_edge_blobs(q: np.ndarray, t: float, edge_rad: float) -> Observation:
    """As :func:`observe`, but vision gives no pose while a beacon is within ``edge_rad`` of the lens's edge
    (its blob touches the image border: AT_IMAGE_EDGE), though every bearing is reported."""
    obs = observe(q, t)
    seen = obs.seen
    assert seen is not None
    at_edge = any(z is not None and abs(z - math.pi / 2) > LENS_HALF - edge_rad for z in seen)
    if not at_edge:
        return obs
    return Observation(t, None, True, False, obs.mean_bearing_rad, seen=seen)


@pytest.mark.parametrize("start", [(0.688, -0.609, 0.74), (0.6, -0.7, -0.2), (-0.5, -0.65, 0.55)])
def test_no_pose_with_all_three_in_view_is_not_an_endless_rotation(start: tuple[float, float, float]) -> None:
    """The deployed graph once ended "never seen in 6.6 rad" beside the landmark: all three bearings inside Q, a
    blob at the image border, and the old rule (centre the *mean* bearing) turning b3 further out, then back."""
    edge = 0.12  # wider than Q's margin to the lens edge (0.05): inside Q yet no pose, as near the landmark
    sup = Supervisor(None, None, SupervisorParams())
    sup.set_goal(NAV, SIGMA, 0.0)
    q = np.asarray(start, dtype=float)
    states: list[State] = []
    for k in range(3000):
        d = sup.step(observe_with_edge_blobs(q, k * DT, edge))
        states.append(d.state)
        if d.state in (State.DONE, State.FAILED):
            break
        q = move(q, d.forward_mps, d.turn_radps)
    report = sup.search_report()
    assert report.failure is None, report
    assert State.F2 in states
    assert report.turned_rad < 2 * math.pi


def test_the_search_turns_the_short_way() -> None:
    """(−1, −3, 0.3): a right turn of about 1 rad brings the landmark in; the search must not go left round."""
    _, _, sup = run((-1.0, -3.0, 0.3), 400)
    report = sup.search_report()
    assert report.tried[0] == Situation.BEACONS_RIGHT.value
    assert report.turned_rad < 1.5


def test_nothing_ever_seen_sweeps_one_turn_then_fails_with_the_reason() -> None:
    sup = Supervisor(None, None, SupervisorParams())
    sup.set_goal(NAV, SIGMA, 0.0)
    d = None
    for k in range(2000):
        d = sup.step(Observation(k * DT, None, True, False, None, seen=(None, None, None)))
        if d.state == State.FAILED:
            break
    assert d is not None and d.state == State.FAILED and d.stop
    r = sup.search_report()
    assert r.never_seen == (1, 2, 3) and r.tried == (Situation.NOTHING_SEEN.value,)
    assert "no beacon seen" in (r.failure or "")
    assert r.turned_rad == pytest.approx(sup.params.search_max_turn_rad, abs=0.1)
    t_expected = sup.params.emergency_stop_s + sup.params.search_max_turn_rad / sup.params.sweep_turn_radps
    assert r.search_s == pytest.approx(t_expected, abs=0.3)
    assert sup.step(Observation(999.0, None, True, False, None)).state == State.FAILED  # until a new goal
    sup.set_goal(NAV, SIGMA, 1000.0)
    assert sup.search_report().failure is None


def test_too_close_without_reverse_gaits_fails_with_the_reason() -> None:
    _, states, sup = run((0.0, -0.6, 0.0), 100, SupervisorParams(allow_reverse=False))
    assert states[-1] == State.FAILED
    assert "allow_reverse" in (sup.search_report().failure or "")


def test_a_recovery_walk_is_bounded_in_distance() -> None:
    params = SupervisorParams(recover_max_distance_m=0.3)
    _, states, sup = run((0.0, -5.5, 0.0), 600, params)  # 1.5 m beyond the barrier: 0.3 m cannot fix it
    assert states[-1] == State.FAILED and State.RECOVER in states
    r = sup.search_report()
    assert "TOO_FAR" in (r.failure or "") and r.walked_m == pytest.approx(0.3, abs=0.05)


def test_seen_from_behind_fails_after_the_timeout() -> None:
    sup = Supervisor(None, None, SupervisorParams())
    sup.set_goal(NAV, SIGMA, 0.0)
    states = []
    for k in range(60):
        d = sup.step(Observation(k * DT, None, True, False, 1.5, seen=(1.4, 1.5, 1.6)))
        states.append(d.state)
        assert d.stop
    assert states[-1] == State.FAILED and "behind" in (sup.search_report().failure or "")


def test_too_oblique_to_walk_in_with_the_beacons_in_view_sidesteps_by_dead_reckoning() -> None:
    """Beside the landmark line, facing it: walking towards the goal with the beacons in view is impossible (the
    goal's direction is outside the headings that keep them in Q), so the robot turns to face the goal, walks by
    dead reckoning, turns back, and the approach goes on from there."""
    theta = math.atan2(0.444, -2.827) - math.pi / 2  # facing the middle beacon from (2.827, −0.444)
    sup = Supervisor(None, None, SupervisorParams())
    sup.set_goal(NAV, SIGMA, 0.0)
    q = np.array([2.827, -0.444, theta])
    reasons, states = [], []
    for k in range(6000):
        d = sup.step(observe(q, k * DT))
        reasons.append(d.reason)
        states.append(d.state)
        if d.state in (State.DONE, State.FAILED):
            break
        q = move(q, d.forward_mps, d.turn_radps)
    assert any(r.startswith("SIDESTEP: walking") for r in reasons)
    assert states[-1] == State.DONE, sup.search_report()
    assert math.hypot(q[0], q[1] + 1.6) < 0.05


def test_the_sidestep_is_bounded_per_goal() -> None:
    theta = math.atan2(0.444, -2.827) - math.pi / 2
    for uses, expected in ((0, 0), (1, 1)):
        sup = Supervisor(None, None, SupervisorParams(sidestep_max_uses=uses))
        sup.set_goal(NAV, SIGMA, 0.0)
        q = np.array([2.827, -0.444, theta])
        walks = 0
        last = ""
        for k in range(3000):
            d = sup.step(observe(q, k * DT))
            if d.reason.startswith("SIDESTEP: turning to face") and not last.startswith("SIDESTEP: turning to face"):
                walks += 1
            last = d.reason
            if d.state in (State.DONE, State.FAILED):
                break
            q = move(q, d.forward_mps, d.turn_radps)
        assert walks == expected, (uses, walks)
