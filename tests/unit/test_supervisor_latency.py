"""The supervisor on a robot with RHex's discrete gaits and pipeline latency: the edge of Q, latency compensation
and settling before DONE (control/supervisor.py).

The closed loop here is the runtime's in miniature: the state machine at 30 Hz sees the true pose of a few
frames ago, its command is snapped to a gait speed, and the legs follow it with their first-order response
(sim_backend.robot_model, without slip so that the run is deterministic).
"""

from __future__ import annotations

from collections import deque
from dataclasses import replace

import numpy as np
import pytest

from control.camera_map import LINEAR_LANDMARK, camera_map
from control.errors import ControlError
from control.hybrid import ExperimentalParams
from control.navigation import ThreeBeaconNavigation
from control.sigma import ManifoldSigma, destabilising_sign
from control.stable_manifold import stable_manifold_for_navigation
from control.supervisor import Observation, State, Supervisor, SupervisorParams, fov_margin_rad, predict_pose
from sim_backend.motor_stack import snap_to_gait
from sim_backend.robot_model import RobotCommand, RobotModel, RobotModelConfig

GOAL = (0.0, -1.6, 0.0)
NAV = ThreeBeaconNavigation.from_goal_pose(LINEAR_LANDMARK, GOAL, kappa=1000.0, fov_half_rad=0.502)
_M = stable_manifold_for_navigation(NAV, 2)
SIGMA = ManifoldSigma(_M, destabilising_sign(NAV, _M))
GAITS = (0.0, 0.1, 0.2, 0.3)
EXPERIMENTAL = ExperimentalParams(beta=2.0, phi_target=0.9, speeds_mps=GAITS[1:], max_turn_radps=0.6)
OLD = SupervisorParams(gamma=0.001, epsilon=1e-5, min_dwell_f1_s=20.0, experimental=EXPERIMENTAL)
"""The settings of runtime/defaults/robot.toml before the edge, latency and settling rules."""
NEW = replace(OLD, edge_slow_rad=0.04, edge_turn_radps=0.3, edge_guard_rad=0.03, actuation_lag_s=0.12,
              settle_dwell_s=0.5)  # fmt: skip
"""... and with them (the values of robot.toml now)."""
NEAR_EDGE = (0.3, -2.5, 0.40)  # inside Q, beacon 3 about 0.02 rad inside the right field-of-view limit of φ


def make(params: SupervisorParams) -> Supervisor:
    sup = Supervisor(None, None, params)
    sup.set_goal(NAV, SIGMA, 0.0)
    return sup


def seen(q: tuple[float, float, float], t: float, frame_t: float | None = None) -> Observation:
    zbar = float(np.mean(camera_map(np.asarray(q), LINEAR_LANDMARK)))
    return Observation(t, q, True, True, zbar, frame_t_s=frame_t)


# ---------------------------------------------------------------------------------------------------------
# the edge of Q


def test_margin_is_the_outermost_beacon_inside_the_limits_of_phi() -> None:
    q = np.array([NEAR_EDGE])
    z = camera_map(q[0], LINEAR_LANDMARK)
    assert fov_margin_rad(NAV, q) == pytest.approx(min(NAV.zeta_max - z[0], z[2] - NAV.zeta_min))
    assert 0 < fov_margin_rad(NAV, q) < NEW.edge_guard_rad < NEW.edge_slow_rad
    assert fov_margin_rad(NAV, np.array([GOAL])) == pytest.approx(0.502 - np.arctan(0.5 / 1.6))  # ±0.30 rad


def test_near_the_edge_the_slowest_gait_and_a_lower_turn_limit() -> None:
    old, new = make(OLD).step(seen(NEAR_EDGE, 0.0)), make(NEW).step(seen(NEAR_EDGE, 0.0))
    assert old.state == new.state == State.F2
    assert abs(old.forward_mps) > GAITS[1] + 1e-9 or abs(old.turn_radps) > NEW.edge_turn_radps  # what it did
    assert abs(new.forward_mps) <= GAITS[1] + 1e-9 and abs(new.turn_radps) <= NEW.edge_turn_radps + 1e-9


def test_near_the_edge_f2_moves_back_inside_instead_of_along_the_level_set() -> None:
    """Entering f̂₂ at the edge fixes the level to hold at the current φ: without the guard the motion runs along
    that level set (φ̇ ≈ 0), which here skirts the limit; with it φ falls, i.e. the beacons move inwards."""
    q = np.array([NEAR_EDGE])
    _, grad, _ = NAV.evaluate(q)

    def phi_rate(d: object) -> float:
        th = q[0, 2]
        qdot = np.array([-np.sin(th) * d.forward_mps, np.cos(th) * d.forward_mps, d.turn_radps])  # type: ignore[attr-defined]
        return float(grad[0] @ qdot)

    old, new = make(OLD).step(seen(NEAR_EDGE, 0.0)), make(NEW).step(seen(NEAR_EDGE, 0.0))
    scale = float(np.linalg.norm(grad[0])) * GAITS[1]
    assert abs(phi_rate(old)) < 0.02 * scale
    assert phi_rate(new) < -0.05 * scale
    moved = np.asarray(NEAR_EDGE) + 0.2 * np.array([-np.sin(q[0, 2]) * new.forward_mps,
                                                    np.cos(q[0, 2]) * new.forward_mps, new.turn_radps])  # fmt: skip
    assert fov_margin_rad(NAV, moved[None]) > fov_margin_rad(NAV, q)


# ---------------------------------------------------------------------------------------------------------
# latency compensation


def test_predict_pose_integrates_arcs_exactly_over_the_window() -> None:
    q0 = (0.2, -2.0, 0.1)
    straight = predict_pose(q0, [(0.0, 0.2, 0.0)], 0.5, 1.5)
    assert straight == pytest.approx((0.2 - np.sin(0.1) * 0.2, -2.0 + np.cos(0.1) * 0.2, 0.1))
    arc = predict_pose(q0, [(0.0, 0.1, 0.0), (1.0, 0.2, 0.5)], 0.0, 2.0)
    first = predict_pose(q0, [(0.0, 0.1, 0.0)], 0.0, 1.0)
    r = 0.2 / 0.5
    expected = (first[0] + r * (np.cos(0.1 + 0.5) - np.cos(0.1)), first[1] + r * (np.sin(0.1 + 0.5) - np.sin(0.1)), 0.6)
    assert arc == pytest.approx(expected)
    assert predict_pose(q0, [(3.0, 0.3, 0.3)], 0.0, 2.0) == pytest.approx(q0)  # not yet sent: no motion


def test_control_acts_on_the_pose_predicted_past_the_latency() -> None:
    sup = make(NEW)
    q = (0.3, -2.8, 0.1)
    for k in range(10):
        sup.sent(k / 30, 0.3, 0.2)
    t, frame_t = 9 / 30, 5 / 30
    expected = predict_pose(q, sup._sent, frame_t - NEW.actuation_lag_s, t)
    assert sup.predicted(seen(q, t, frame_t)) == pytest.approx(expected)
    assert expected[1] > q[1] + 0.05  # ~0.25 s at 0.3 m/s
    assert sup.predicted(seen(q, t)) == q  # no frame time: nothing to compensate
    assert make(OLD).predicted(seen(q, t, frame_t)) == q  # actuation_lag_s = 0: off


def test_bad_parameters_name_the_field() -> None:
    for field, value in (("edge_slow_rad", -0.1), ("actuation_lag_s", float("nan")), ("settle_dwell_s", -1.0),
                         ("edge_turn_radps", 0.0), ("edge_guard_factor", 1.0)):  # fmt: skip
        with pytest.raises(ControlError, match=field):
            replace(NEW, **{field: value})


# ---------------------------------------------------------------------------------------------------------
# settling before DONE


def test_done_only_after_standing_still_inside_the_tolerances_for_the_dwell() -> None:
    sup = make(NEW)
    at_goal = (0.01, -1.61, 0.02)
    d = sup.step(seen(at_goal, 0.0))
    assert d.state == State.SETTLE and d.stop  # a stop (zero speed and turn), not DONE while still turning
    assert make(OLD).step(seen(at_goal, 0.0)).state == State.DONE  # what it did before
    for k in range(1, 15):  # 30 Hz, up to just before the dwell
        d = sup.step(seen(at_goal, k / 30))
        assert d.state == State.SETTLE and d.stop
    d = sup.step(seen(at_goal, NEW.settle_dwell_s + 1e-6))
    assert d.state == State.DONE and d.stop


def test_coasting_out_of_the_tolerances_while_settling_resumes_the_approach() -> None:
    sup = make(NEW)
    assert sup.step(seen((0.0, -1.6, 0.04), 0.0)).state == State.SETTLE
    t = 0.0
    d = None
    while t < NEW.settle_dwell_s - 1 / 30:  # the turn went on: heading 0.07 > 0.05 rad, but < 2× the tolerance
        t += 1 / 30
        d = sup.step(seen((0.0, -1.6, 0.07), t))
        assert d.state == State.SETTLE and d.stop  # judged on the mean, at the end of the dwell
    d = sup.step(seen((0.0, -1.6, 0.07), NEW.settle_dwell_s + 1e-6))
    assert d.state == State.F1 and not d.stop  # the mean stayed outside: resume the approach
    inside = (0.005, -1.605, 0.01)
    assert sup.step(seen(inside, 1.0)).state == State.SETTLE  # back inside: settle again, the dwell from zero
    assert sup.step(seen(inside, 1.0 + 0.9 * NEW.settle_dwell_s)).state == State.SETTLE
    assert sup.step(seen(inside, 1.0 + NEW.settle_dwell_s + 1e-6)).state == State.DONE


def test_clearly_coasting_out_leaves_settling_before_the_dwell_ends() -> None:
    sup = make(NEW)
    assert sup.step(seen((0.0, -1.6, 0.04), 0.0)).state == State.SETTLE
    states = [sup.step(seen((0.0, -1.6, 0.15), k / 30)).state for k in range(1, 5)]  # 3× the heading tolerance
    assert states[: NEW.settle_min_samples - 1] == [State.SETTLE] * (NEW.settle_min_samples - 1)
    assert State.F1 in states and states.index(State.F1) == NEW.settle_min_samples - 1


def test_settling_judges_the_mean_so_estimation_noise_does_not_restart_the_approach() -> None:
    """Standing 2.5 m from the landmark the estimate scatters by a few cm, more than the 3 cm tolerance: the
    mean of the samples decides. The rule before (every sample inside) restarts f₁ at the first outlier."""
    goal = (0.0, -1.6, 0.0)
    rng = np.random.default_rng(3)
    noisy = [(0.012 + 0.025 * rng.standard_normal(), -1.6 + 0.01 * rng.standard_normal(),
              0.02 * rng.standard_normal()) for _ in range(40)]  # fmt: skip
    assert any(np.hypot(x - goal[0], y - goal[1]) > NEW.goal_position_tol_m for x, y, _ in noisy)
    sup = make(NEW)
    assert sup.step(seen((0.01, -1.6, 0.0), 0.0)).state == State.SETTLE
    final = None
    for k, q in enumerate(noisy, start=1):
        final = sup.step(seen(q, k / 30)).state
        if final != State.SETTLE:
            break
    assert final == State.DONE

    def every_sample_rule(q: tuple[float, float, float]) -> bool:  # the rule before: one sample outside breaks it
        return bool(np.hypot(q[0] - goal[0], q[1] - goal[1]) <= NEW.goal_position_tol_m
                    and abs(q[2] - goal[2]) <= NEW.goal_heading_tol_rad)  # fmt: skip

    assert not all(every_sample_rule(q) for q in noisy[: int(NEW.settle_dwell_s * 30) + 1])


# ---------------------------------------------------------------------------------------------------------
# the closed loop with four frames of latency


def closed_loop(params: SupervisorParams, start: tuple[float, float, float], latency_frames: int, t_max: float = 40.0):
    """(emergency episodes, DONE time or None, final true pose one second after DONE or at t_max)."""
    sup = make(params)
    body = RobotModel(RobotModelConfig.noiseless(), start, seed=0)
    pipeline: deque[tuple[float, tuple[float, float, float]]] = deque()
    command, emergencies, done_t, last = RobotCommand(), 0, None, State.F2
    for k in range(int(t_max * 100)):
        t = k / 100
        if k % 3 == 0 and k % 10 != 5:  # ~30 Hz camera frames (3, 3, 4 physics steps)
            s = body.state
            pipeline.append((t, (s.x_m, s.y_m, s.theta_rad)))
        if len(pipeline) > latency_frames and k % 3 == 0 and k % 10 != 5:
            frame_t, q = pipeline.popleft()
            visible = bool(NAV.inside(np.array([q]))[0])
            zbar = float(np.mean(camera_map(np.asarray(q), LINEAR_LANDMARK)))
            obs = Observation(t, q if visible else None, True, visible, zbar, frame_t_s=frame_t)
            d = sup.step(obs)
            forward = 0.0 if d.stop else snap_to_gait(d.forward_mps, GAITS) or np.copysign(0.1, d.forward_mps)
            turn = 0.0 if d.stop else float(np.clip(d.turn_radps, -0.6, 0.6))
            if d.forward_mps == 0.0:
                forward = 0.0
            sup.sent(t, forward, turn)
            command = RobotCommand(forward, turn)
            if d.state == State.EMERGENCY_STOP and last != State.EMERGENCY_STOP:
                emergencies += 1
            last = d.state
            if d.state == State.DONE and done_t is None:
                done_t = t
        body.step(0.01, command)
        if done_t is not None and t >= done_t + 1.0:
            break
    s = body.state
    return emergencies, done_t, (s.x_m, s.y_m, s.theta_rad)


def errors(q: tuple[float, float, float]) -> tuple[float, float]:
    return float(np.hypot(q[0] - GOAL[0], q[1] - GOAL[1])), abs(float(np.angle(np.exp(1j * (q[2] - GOAL[2])))))


def test_from_the_default_start_with_latency_no_emergency_and_a_settled_goal() -> None:
    start = (0.4, -2.4, 0.15)  # [sim_robot] start
    emergencies, done_t, q = closed_loop(NEW, start, latency_frames=4)
    position, heading = errors(q)
    assert emergencies == 0
    assert done_t is not None
    assert position <= NEW.goal_position_tol_m and heading <= NEW.goal_heading_tol_rad  # measured 1 s after DONE
    before, _, _ = closed_loop(OLD, start, latency_frames=4)
    assert before > 0  # the same loop without the edge and latency rules leaves Q


@pytest.mark.parametrize("start", [(0.2, -2.8, 0.1), (-0.3, -2.8, -0.2), (0.4, -3.2, 0.2)])
def test_final_approach_converges_with_four_frames_of_latency(start: tuple[float, float, float]) -> None:
    emergencies, done_t, q = closed_loop(NEW, start, latency_frames=4)
    position, heading = errors(q)
    assert emergencies == 0 and done_t is not None
    assert position <= NEW.goal_position_tol_m and heading <= NEW.goal_heading_tol_rad


# ---------------------------------------------------------------------------------------------------------
# the pose filter


def test_the_pose_filter_shrinks_the_scatter_of_a_standing_robot() -> None:
    """K = 0.3 on white noise: std × sqrt(K / (2 − K)) ≈ 0.42; off (K = 1) control sees the raw scatter."""
    rng = np.random.default_rng(5)
    truth = (0.02, -2.5, 0.01)
    raw, out = [], []
    sup = make(replace(NEW, pose_filter_gain=0.3))
    for k in range(600):
        t = k / 30
        q = (truth[0] + 0.03 * rng.standard_normal(), truth[1] + 0.05 * rng.standard_normal(), truth[2])
        sup.sent(t, 0.0, 0.0)
        f = sup.filtered(seen(q, t, frame_t=t))
        raw.append(q)
        out.append(f)
    raw_a, out_a = np.asarray(raw)[100:], np.asarray(out)[100:]
    ratio = out_a[:, :2].std(axis=0) / raw_a[:, :2].std(axis=0)
    assert np.all(ratio < 0.55) and np.all(ratio > 0.3), ratio
    assert np.allclose(out_a[:, :2].mean(axis=0), truth[:2], atol=0.01)  # no bias
    off = make(NEW)
    assert off.filtered(seen(raw[0], 0.0, frame_t=0.0)) == raw[0]


def test_the_pose_filter_follows_a_walking_robot_by_dead_reckoning() -> None:
    """Walking at 0.2 m/s while turning, with exact measurements: the filtered pose stays on the truth (the
    prior is the previous estimate moved by the commands), where a plain low-pass would lag ~5 cm behind."""
    cmd = (0.2, 0.3)
    sup = make(replace(NEW, pose_filter_gain=0.3, actuation_lag_s=0.0))
    q = (0.0, -2.5, 0.0)
    worst = 0.0
    for k in range(90):
        t = k / 30
        f = sup.filtered(seen(q, t, frame_t=t))
        assert f is not None
        worst = max(worst, float(np.hypot(f[0] - q[0], f[1] - q[1])))
        sup.sent(t, *cmd)
        q = predict_pose(q, [(t, *cmd)], t, t + 1 / 30)
    assert worst < 1e-6


def test_the_pose_filter_restarts_after_a_gap() -> None:
    sup = make(replace(NEW, pose_filter_gain=0.3))
    sup.filtered(seen((0.0, -2.5, 0.0), 0.0, frame_t=0.0))
    assert sup.filtered(seen((0.1, -2.4, 0.1), 0.1, frame_t=0.1)) != (0.1, -2.4, 0.1)
    late = NEW.pose_filter_max_gap_s + 0.2
    assert sup.filtered(seen((0.3, -2.2, 0.2), late, frame_t=late)) == (0.3, -2.2, 0.2)


def test_pose_filter_gain_is_checked() -> None:
    for gain in (0.0, 1.5, float("nan")):
        with pytest.raises(ControlError, match="pose_filter_gain"):
            replace(NEW, pose_filter_gain=gain)
