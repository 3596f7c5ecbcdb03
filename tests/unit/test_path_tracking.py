"""Following a planned path (control.path_tracking): segment extraction and the rotate/walk law on a unicycle."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control import path_tracking as pt

P = pt.TrackParams()
DT = 0.05


def dense(*pieces: tuple[str, float]) -> np.ndarray:
    """Poses from (kind, amount) pieces: ("rot", rad) in place, ("walk", m) along the heading, from (0, 0, 0)."""
    q = np.zeros(3)
    out = [q.copy()]
    for kind, amount in pieces:
        n = max(2, int(abs(amount) / 0.01))
        for _ in range(n):
            if kind == "rot":
                q = q + np.array([0.0, 0.0, amount / n])
            else:
                q = q + np.array([-math.sin(q[2]), math.cos(q[2]), 0.0]) * amount / n
            out.append(q.copy())
    return np.asarray(out)


def test_segments_of_a_rotate_walk_rotate_walk_path() -> None:
    segs = pt.segments(dense(("rot", 0.5), ("walk", 1.0), ("rot", -0.8), ("walk", -0.6), ("rot", 0.3)))
    kinds = [("rot" if s.rotation else "walk", round(s.heading, 2), round(s.length_m, 2)) for s in segs]
    assert kinds == [("rot", 0.5, 0.0), ("walk", 0.5, 1.0), ("rot", -0.3, 0.0), ("walk", -0.3, -0.6),
                     ("rot", 0.0, 0.0)]  # fmt: skip


def test_a_direction_reversal_at_one_heading_splits_the_walk() -> None:
    segs = pt.segments(dense(("walk", 0.5), ("walk", -0.2)))
    assert [round(s.length_m, 2) for s in segs] == [0.5, -0.2]


def unicycle(q: np.ndarray, v: float, w: float, slip: float = 0.0) -> np.ndarray:
    """One step; ``slip``: sideways drift (to the right, world +x) as a fraction of the forward speed."""
    return q + DT * np.array([-math.sin(q[2]) * v + slip * abs(v), math.cos(q[2]) * v, w])


@pytest.mark.parametrize("slip", [0.0, 0.1])
def test_the_law_follows_the_path_to_its_end(slip: float) -> None:
    path = dense(("rot", 0.4), ("walk", 1.2), ("rot", -0.7), ("walk", 0.8), ("walk", -0.3), ("rot", 0.3))
    plan = pt.plan(path)
    q = np.array([0.01, -0.01, 0.02])
    worst = 0.0
    for k in range(4000):
        plan, v, w, status, _ = pt.command(plan, (float(q[0]), float(q[1]), float(q[2])), k * DT, P)
        if status is not pt.Status.TRACKING:
            break
        q = unicycle(q, v, w, slip)
        d = np.hypot(path[:, 0] - q[0], path[:, 1] - q[1]).min()
        worst = max(worst, float(d))
    assert status is pt.Status.DONE
    # a sideways slip of 10 % of the speed leaves an offset of tan(0.1)/k_y (the fine approach takes it up)
    tol = 0.01 + slip / P.k_cross * 1.2
    assert np.hypot(*(q[:2] - path[-1, :2])) < tol + 0.02
    assert abs(math.remainder(q[2] - path[-1, 2], 2 * math.pi)) < 0.05
    assert worst < tol + 0.03  # never far from the path


def test_pushed_off_the_line_it_reports_lost() -> None:
    plan = pt.plan(dense(("walk", 1.0)))
    plan, _, _, status, reason = pt.command(plan, (P.max_cross_m + 0.05, 0.2, 0.0), 0.0, P)
    assert status is pt.Status.LOST and "off segment 1's line" in reason
    plan = pt.plan(dense(("walk", 1.0)))
    _, _, _, status, reason = pt.command(plan, (0.0, 0.2, P.max_heading_rad + 0.1), 0.0, P)
    assert status is pt.Status.LOST and "heading" in reason


def test_the_steering_stays_inside_the_allowed_rotations() -> None:
    """Right of the line the law wants a left turn; if the beacons allow no rotation left, it does not turn left."""
    plan = pt.plan(dense(("walk", 1.0)))
    _, _, w_free, _, _ = pt.command(plan, (0.1, 0.2, 0.0), 0.0, P)
    _, _, w_held, _, _ = pt.command(plan, (0.1, 0.2, 0.0), 0.0, P, turn_limits=(-0.2, 0.0))
    assert w_free > 0 and w_held == 0.0


def test_a_stalled_segment_times_out() -> None:
    plan = pt.plan(dense(("walk", 0.5)))
    plan, *_ = pt.command(plan, (0.0, 0.0, 0.0), 0.0, P)
    _, _, _, status, reason = pt.command(plan, (0.0, 0.01, 0.0), 0.5 / P.slow_mps + P.patience_s + 1.0, P)
    assert status is pt.Status.LOST and "not walked" in reason


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(pt.ControlError, match="speed_mps"):
        pt.TrackParams(speed_mps=0.0)
    with pytest.raises(pt.ControlError, match="walk_through_rad"):
        pt.TrackParams(walk_through_rad=-0.1)
    with pytest.raises(pt.ControlError, match=r"\(N, 3\)"):
        pt.segments(np.zeros((3, 2)))


def test_slowing_at_the_end_of_every_walk_or_only_the_last() -> None:
    """Near the end of an intermediate walk: the slow gait with ``slow_every_walk``, full speed without it; the
    path's last walk slows down either way."""
    plan = pt.plan(dense(("walk", 0.5), ("rot", 0.4), ("walk", 0.5)))
    near_end = (0.0, 0.5 - P.slow_within_m / 2, 0.0)
    _, v_every, *_ = pt.command(plan, near_end, 0.0, P)
    lean = pt.TrackParams(slow_every_walk=False)
    _, v_last, *_ = pt.command(plan, near_end, 0.0, lean)
    assert v_every == pytest.approx(P.slow_mps) and v_last == pytest.approx(P.speed_mps)
    single = pt.plan(dense(("walk", 0.5)))
    _, v_final, *_ = pt.command(single, near_end, 0.0, lean)
    assert v_final == pytest.approx(P.slow_mps)


def test_a_rotation_before_a_walk_ends_at_rotate_exit_rad_and_runs_at_rotate_radps() -> None:
    path = dense(("rot", 0.4), ("walk", 0.5))
    quick = pt.TrackParams(rotate_exit_rad=0.05, rotate_radps=0.5, turn_radps=0.2)
    _, v, w, _, why = pt.command(pt.plan(path), (0.0, 0.0, 0.0), 0.0, quick)
    assert v == 0.0 and w == pytest.approx(0.5) and "rotating" in why  # the rotation cap, not the walk's
    # 0.03 rad short of the heading: with the default tolerance still rotating, with 0.05 already walking
    _, v_default, *_ = pt.command(pt.plan(path), (0.0, 0.0, 0.37), 0.0, P)
    _, v_quick, *_ = pt.command(pt.plan(path), (0.0, 0.0, 0.37), 0.0, quick)
    assert v_default == 0.0 and v_quick > 0
    # the goal's own heading (a final rotation) keeps the tight tolerance
    final = dense(("walk", 0.5), ("rot", 0.4))
    plan = pt.plan(final)
    plan, *_ = pt.command(plan, (0.0, 0.5, 0.0), 0.0, quick)  # the walk is done: on to the rotation
    _, v_end, w_end, status, _ = pt.command(plan, (0.0, 0.5, 0.37), 0.1, quick)
    assert status is pt.Status.TRACKING and v_end == 0.0 and w_end > 0
    with pytest.raises(pt.ControlError, match="rotate_exit_rad"):
        pt.TrackParams(rotate_exit_rad=0.01)
