"""The supervisor process's pure parts: goals, message → Observation, stale → HOLD, Decision → GaitCommand."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from control import supervisor_core as sc
from control.camera_map import camera_map
from control.goal import GoalRefusedError, snapshot_bearings
from control.supervisor import Decision, State
from runtime.config import load_config
from runtime.messages import Bearings, ControllerState, GaitCommand, Goal, GoalReply, PoseEstimate, encode
from runtime.processes import supervisor as sup

CFG = load_config(None, ["supervisor.nav_kappa=1000.0", "supervisor.epsilon=1e-5", "supervisor.controller=paper"])
"""The paper's controller: these tests are about its F2/F1 semantics (the short controller: the last test)."""
GOAL = (0.0, -1.6, 0.0)
T0 = 10**12  # a monotonic time in ns
MAX_AGE_S = CFG.supervisor.max_pose_age_s


def header(seq: int = 0, stamp_ns: int = T0) -> dict[str, object]:
    return {"source": "test", "epoch_ns": 1, "seq": seq, "stamp_ns": stamp_ns}


def pose_msg(q: tuple[float, float, float] | None, frame_ns: int, *, status: str = "OK", seq: int = 0) -> PoseEstimate:
    if q is None:
        return PoseEstimate(
            **header(seq, frame_ns),
            valid=False,
            status=status,
            bearings_seq=seq,
            bearings_stamp_ns=frame_ns,
            frame_stamp_ns=frame_ns,
        )
    return PoseEstimate(
        **header(seq, frame_ns),
        valid=True,
        status="OK",
        x_m=q[0],
        y_m=q[1],
        theta_rad=q[2],
        bearings_seq=seq,
        bearings_stamp_ns=frame_ns,
        frame_stamp_ns=frame_ns,
    )


def bearings_msg(zeta: tuple[float, float, float] | None, frame_ns: int, seq: int = 0) -> Bearings:
    return Bearings(
        **header(seq, frame_ns),
        status="OK" if zeta is not None else "MISSING_BEACON",
        zeta=zeta,
        frame_seq=seq,
        frame_stamp_ns=frame_ns,
    )


def goal_msg(pose: tuple[float, float, float] | None) -> Goal:
    return Goal(**header(), kind="pose" if pose is not None else "snapshot", pose=pose)


# -- configuration → control core


def test_params_follow_the_configuration() -> None:
    cfg = load_config(None, ["supervisor.beta=3.0", "supervisor.f1_timeout_s=4.0", "gait.speeds_mps=[0.0, 0.15, 0.25]"])
    p = sup.supervisor_params(cfg)
    assert p.experimental.beta == 3.0
    assert p.min_dwell_f1_s == 4.0
    assert p.experimental.speeds_mps == (0.15, 0.25)  # level 0 (stand) is not a speed
    assert p.emergency_stop_s == cfg.supervisor.emergency_after_s
    assert p.experimental.max_turn_radps == cfg.gait.max_turn_radps
    nav = sup.navigation_for(cfg, camera_map(np.array(GOAL), sup.landmark_from_config(cfg)))
    assert nav.fov_half_rad == pytest.approx(cfg.camera.half_fov_rad - cfg.supervisor.fov_margin_rad)
    assert nav.kappa == cfg.supervisor.nav_kappa


@pytest.mark.parametrize("name", ["sigma1", "sigma2", "sigma3"])
def test_each_sigma_heuristic_can_be_chosen(name: str) -> None:
    cfg = load_config(None, [f"supervisor.sigma={name}"])
    plan = sup.plan_for(cfg, pose=GOAL)
    q = np.array([[0.3, -2.8, 0.1]])
    _, grad, ok = plan.nav.evaluate(q)
    assert ok[0]
    assert np.isfinite(plan.sigma(q, grad)).all()


# -- goals


def test_pose_goal_gives_its_bearings() -> None:
    plan = sup.plan_for(CFG, pose=GOAL)
    assert plan.kind == "pose"
    assert plan.pose == GOAL
    expected = camera_map(np.array(GOAL), sup.landmark_from_config(CFG))
    assert np.allclose(plan.zeta_goal, expected)
    assert plan.zeta_goal[0] > plan.zeta_goal[1] > plan.zeta_goal[2]


def test_snapshot_goal_recovers_the_pose_it_was_taken_at() -> None:
    zeta = camera_map(np.array([0.2, -2.0, 0.1]), sup.landmark_from_config(CFG))
    plan = sup.plan_for(CFG, zeta_goal=tuple(zeta))
    assert plan.kind == "snapshot"
    assert np.allclose(plan.pose, [0.2, -2.0, 0.1], atol=1e-9)


@pytest.mark.parametrize(
    ("pose", "words"),
    [
        ((0.0, 1.6, 0.0), "outside the visibility set"),  # behind the landmark
        ((0.0, -1.6, 1.2), "outside the visibility set"),  # beacons out of the field of view
        ((math.nan, -1.6, 0.0), "finite"),
    ],
)
def test_unreachable_goals_are_refused_with_the_reason(pose: tuple[float, float, float], words: str) -> None:
    with pytest.raises(GoalRefusedError, match=words):
        sup.plan_for(CFG, pose=pose)


def test_snapshot_uses_the_median_of_recent_ok_bearings_only() -> None:
    now = T0 + 10**9
    history = [
        bearings_msg((1.9, 1.6, 1.3), now - 10**8, 0),
        bearings_msg((1.8, 1.5, 1.2), now - 5 * 10**7, 1),
        bearings_msg((1.85, 1.55, 1.25), now - 2 * 10**7, 2),
        bearings_msg(None, now - 10**7, 3),  # not OK: ignored
        bearings_msg((0.1, 0.1, 0.1), now - 10**9, 4),  # too old: ignored
    ]
    assert snapshot_bearings(history, now) == pytest.approx((1.85, 1.55, 1.25))
    with pytest.raises(GoalRefusedError, match="no OK bearings"):
        snapshot_bearings(history[3:], now)


def test_core_goal_requests_reply_and_a_refusal_keeps_the_old_goal() -> None:
    core = sup.core_for(CFG)
    ok = core.request_goal(goal_msg(GOAL), T0)
    assert ok["accepted"] and ok["pose"] == GOAL
    GoalReply(**header(), **ok)  # a valid reply message
    core.step(None, T0)
    refused = core.request_goal(goal_msg((0.0, 1.6, 0.0)), T0)
    assert not refused["accepted"] and "visibility" in refused["reason"]
    encode(GoalReply(**header(), **refused))
    step = core.step(pose_msg((0.3, -2.8, 0.0), T0 + 10**7), T0 + 2 * 10**7)
    assert step.state["goal"] == GOAL


def test_snapshot_request_through_the_core() -> None:
    core = sup.core_for(CFG)
    refused = core.request_goal(goal_msg(None), T0)
    assert not refused["accepted"] and "no OK bearings" in refused["reason"]
    zeta = tuple(camera_map(np.array([0.1, -2.2, 0.05]), sup.landmark_from_config(CFG)))
    core.add_bearings(bearings_msg(zeta, T0 - 10**7))  # type: ignore[arg-type]
    reply = core.request_goal(goal_msg(None), T0)
    assert reply["accepted"]
    assert np.allclose(reply["pose"], [0.1, -2.2, 0.05], atol=1e-9)


# -- messages → Observation


def test_observation_from_a_fresh_valid_pose() -> None:
    obs = sc.observation(pose_msg((0.3, -2.8, 0.1), T0), T0 + 10**7, MAX_AGE_S, 1.6)
    assert obs.fresh and obs.visible and obs.q == (0.3, -2.8, 0.1)
    assert obs.t_s == pytest.approx((T0 + 10**7) / 1e9)
    assert obs.mean_bearing_rad == 1.6


def test_stale_missing_or_invalid_input_is_not_fresh() -> None:
    late = T0 + int((MAX_AGE_S + 0.01) * 1e9)
    assert not sc.observation(pose_msg((0.3, -2.8, 0.1), T0), late, MAX_AGE_S).fresh  # old frame behind it
    assert not sc.observation(None, T0, MAX_AGE_S).fresh
    for status in ("STALE_BEARINGS", "STALE_FRAME", "SOMETHING_NEW"):
        obs = sc.observation(pose_msg(None, T0, status=status), T0, MAX_AGE_S)
        assert not obs.fresh and obs.q is None, status


def test_landmark_statuses_mean_fresh_but_not_visible() -> None:
    frame = partial_bearings((1.9, None, None), T0)  # what the refused frame shows
    for status in ("MISSING_BEACON", "AT_IMAGE_EDGE", "NOT_INVERTIBLE", "OUT_OF_ORDER"):
        obs = sc.observation(pose_msg(None, T0, status=status), T0, MAX_AGE_S, None, frame)
        assert obs.fresh and not obs.visible and obs.q is None, status
        # without the frame's bearings what it shows is unknown: not fresh (hold), not "nothing seen"
        assert not sc.observation(pose_msg(None, T0, status=status), T0, MAX_AGE_S).fresh, status


def test_the_age_is_that_of_the_frame_behind_the_pose() -> None:
    fresh_pose_old_frame = PoseEstimate(
        **header(0, T0 + 10**9),
        valid=True,
        status="OK",
        x_m=0.3,
        y_m=-2.8,
        theta_rad=0.0,
        bearings_seq=0,
        bearings_stamp_ns=T0 + 10**9,
        frame_stamp_ns=T0,
    )
    assert not sc.observation(fresh_pose_old_frame, T0 + 10**9, MAX_AGE_S).fresh


# -- Decision → GaitCommand


def decision(stop: bool, forward: float, turn: float) -> Decision:
    return Decision(State.F2, stop, forward, turn, "test")


@pytest.mark.parametrize(
    ("forward", "level", "mps"),
    [(0.3, 3, 0.3), (0.21, 2, 0.2), (0.14, 1, 0.1), (0.02, 1, 0.1), (-0.2, -2, -0.2), (0.0, 0, 0.0)],
)
def test_forward_speed_snaps_to_a_gait_level_and_never_to_stand(forward: float, level: int, mps: float) -> None:
    fields = sc.gait_command_fields(decision(False, forward, 0.1), sup.gait_levels(CFG.gait), T0)
    assert fields["speed_level"] == level and fields["forward_mps"] == pytest.approx(mps)
    assert fields["frame_stamp_ns"] == T0
    encode(GaitCommand(**header(), **fields))  # passes the message's own cross-field checks


def test_backwards_requests_stand_when_reverse_is_not_allowed() -> None:
    cfg = load_config(None, ["gait.allow_reverse=false"])
    fields = sc.gait_command_fields(decision(False, -0.3, 0.2), sup.gait_levels(cfg.gait), None)
    assert fields["speed_level"] == 0 and fields["forward_mps"] == 0.0 and fields["turn_radps"] == 0.2
    assert not fields["stop"]


def test_stop_and_turn_clamping() -> None:
    stop = sc.gait_command_fields(decision(True, 0.0, 0.0), sup.gait_levels(CFG.gait), None)
    assert stop == {"speed_level": 0, "forward_mps": 0.0, "turn_radps": 0.0, "stop": True, "frame_stamp_ns": None}
    encode(GaitCommand(**header(), **stop))
    fast = sc.gait_command_fields(decision(False, 0.1, -5.0), sup.gait_levels(CFG.gait), None)
    assert fast["turn_radps"] == -CFG.gait.max_turn_radps


# -- the core's steps


def run_until(core: sc.SupervisorCore, q: tuple[float, float, float], t_ns: int, steps: int) -> sc.Step:
    step = core.step(pose_msg(q, t_ns), t_ns)
    for k in range(1, steps):
        t = t_ns + k * 33_000_000
        step = core.step(pose_msg(q, t, seq=k), t)
    return step


def test_no_goal_is_idle_and_stops() -> None:
    core = sup.core_for(CFG)
    step = core.step(pose_msg((0.3, -2.8, 0.0), T0), T0)
    assert step.state["mode"] == "idle" and step.command["stop"]


def test_stale_pose_holds_with_a_stop_command_then_resumes() -> None:
    core = sup.core_for(CFG)
    core.set_plan(sup.plan_for(CFG, pose=GOAL))
    moving = core.step(pose_msg((0.3, -2.8, 0.0), T0), T0 + 10**6)
    assert moving.state["mode"] == "f2" and not moving.command["stop"]
    assert moving.command["frame_stamp_ns"] == T0 and moving.state["frame_stamp_ns"] == T0
    late = T0 + int(0.5 * 1e9)
    held = core.step(pose_msg((0.3, -2.8, 0.0), T0), late)  # the same, now old, pose
    assert held.state["mode"] == "hold" and held.command["stop"]
    held = core.step(None, late)
    assert held.state["mode"] == "hold" and held.command["stop"]
    resumed = core.step(pose_msg((0.3, -2.8, 0.0), late, seq=1), late + 10**6)
    assert resumed.state["mode"] == "f2" and not resumed.command["stop"]
    ControllerState(**header(), **resumed.state)  # a valid message
    GaitCommand(**header(), **resumed.command)


def test_a_pose_outside_q_leads_to_the_rotation_not_a_standstill() -> None:
    core = sup.core_for(CFG)
    core.set_plan(sup.plan_for(CFG, pose=GOAL))
    core.add_bearings(bearings_msg((2.05, 1.80, 1.60), T0))  # beacons last seen on the left
    q = (0.106, -1.19, -0.034)  # in the lens's view, just outside the navigation function's Q
    first = run_until(core, q, T0, 1)
    assert first.state["mode"] == "emergency_stop" and first.command["stop"]
    later = run_until(core, q, T0 + 10**8, int(CFG.supervisor.emergency_after_s * 30) + 5)
    assert later.state["mode"] == "emergency_rotate"
    assert later.command["turn_radps"] > 0 and later.command["forward_mps"] == 0.0 and not later.command["stop"]
    assert core.outside_q > 0


def test_switches_count_f2_f1_changes_and_a_new_goal_restarts_on_f2() -> None:
    core = sup.core_for(CFG)
    core.set_plan(sup.plan_for(CFG, pose=GOAL))
    dt = 1 / 30
    q = np.array([0.0, -2.8, 0.0])
    modes = []
    for k in range(30 * 30):
        t = T0 + int(k * dt * 1e9)
        step = core.step(pose_msg(tuple(q), t, seq=k), t)  # type: ignore[arg-type]
        modes.append(step.state["mode"])
        if step.state["mode"] == "done":
            break
        v, w = step.command["forward_mps"], step.command["turn_radps"]
        q = q + dt * np.array([-np.sin(q[2]) * v, np.cos(q[2]) * v, w])
    assert modes[0] == "f2" and "f1" in modes and modes[-1] == "done"
    changes = sum(1 for a, b in itertools.pairwise(modes) if {a, b} == {"f1", "f2"})
    assert core.switches == changes >= 1
    assert np.hypot(q[0] - GOAL[0], q[1] - GOAL[1]) < 0.05
    core.set_plan(sup.plan_for(CFG, pose=(0.2, -1.8, 0.0)))
    again = core.step(pose_msg(tuple(q), T0 + 10**11), T0 + 10**11 + 1)  # type: ignore[arg-type]
    assert again.state["mode"] == "f2" and again.state["goal"] == (0.2, -1.8, 0.0)


# -- the search from a partly seen landmark (issue "Start anywhere")


def partial_bearings(seen: tuple[float | None, float | None, float | None], frame_ns: int, seq: int = 0) -> Bearings:
    return Bearings(**header(seq, frame_ns), status="MISSING_BEACON", seen_zeta=seen, frame_seq=seq,
                    frame_stamp_ns=frame_ns)  # fmt: skip


def test_observation_carries_the_per_beacon_bearings_of_a_fresh_frame() -> None:
    b = partial_bearings((1.9, None, None), T0)
    obs = sc.observation(pose_msg(None, T0, status="MISSING_BEACON"), T0 + 10**7, MAX_AGE_S, None, b)
    assert obs.fresh and not obs.visible and obs.seen == (1.9, None, None)
    old = sc.observation(pose_msg(None, T0, status="MISSING_BEACON"), T0 + 10**9, MAX_AGE_S, None, b)
    assert old.seen is None  # an old frame says nothing about where the beacons are now


def test_one_beacon_seen_on_the_left_edge_turns_right_towards_the_others() -> None:
    """(−1, −3, 0.3): only b1 in the image; b2 and b3 lie to its right. The search turns right (it used to
    default to a left turn of 5.3 rad)."""
    core = sup.core_for(CFG)
    core.set_plan(sup.plan_for(CFG, pose=GOAL))
    step = None
    for k in range(30):
        t = T0 + int(k / 30 * 1e9)
        core.add_bearings(partial_bearings((math.pi / 2 - 0.465, None, None), t, seq=k))
        step = core.step(pose_msg(None, t, status="MISSING_BEACON", seq=k), t)
    assert step is not None and step.state["mode"] == "emergency_rotate"
    assert step.command["turn_radps"] < 0 and step.command["forward_mps"] == 0.0
    assert step.state["situation"] == "BEACONS_RIGHT" and step.state["never_seen"] == (2, 3)
    assert step.state["tried"] == ("BEACONS_RIGHT",) and step.state["search_s"] > 0
    ControllerState(**header(), **step.state)  # a valid message


def test_a_stale_frame_report_does_not_hide_the_beacons_the_last_frame_showed() -> None:
    """A loaded machine: after the frame that shows b1 near the right edge (the others to its right), the vision
    says STALE_FRAME (no fresh frame) naming that same frame. The search must still turn right — not read the
    report as "no beacon in the image" and sweep the way the beacons were seen long ago (left)."""
    core = sup.core_for(CFG)
    core.set_plan(sup.plan_for(CFG, pose=GOAL))
    core.add_bearings(bearings_msg((2.05, 1.80, 1.60), T0 - 10**9))  # long ago, on the left
    step = None
    for k in range(30):
        t = T0 + int(k / 30 * 1e9)
        core.add_bearings(partial_bearings((math.pi / 2 - 0.465, None, None), t, seq=k))
        core.add_bearings(Bearings(**header(k, t), status="STALE_FRAME", frame_seq=k, frame_stamp_ns=t))
        step = core.step(pose_msg(None, t, status="MISSING_BEACON", seq=k), t)
    assert step is not None and step.state["mode"] == "emergency_rotate"
    assert step.state["tried"][0] == "BEACONS_RIGHT" and step.command["turn_radps"] < 0, step.state


def test_a_refused_frame_without_its_bearings_holds_instead_of_sweeping_blindly() -> None:
    """A starved machine: the pose node's report of a refused frame arrives, its bearings message does not (lost
    or late). What the frame shows is unknown: hold still — read as "no beacon in the image" the search swept a
    full turn the wrong way (CI failure at test_up_sim's search start (-0.083, -1.93, 0.308)). Once the
    bearings arrive, the search turns the way they say."""
    core = sup.core_for(CFG)
    core.set_plan(sup.plan_for(CFG, pose=GOAL))
    for k in range(10):
        t = T0 + int(k / 30 * 1e9)
        step = core.step(pose_msg(None, t, status="MISSING_BEACON", seq=k), t)
        assert step.state["mode"] == "hold" and step.command["stop"], step.state
        assert not step.state["tried"], step.state
    step = None
    for k in range(10, 40):
        t = T0 + int(k / 30 * 1e9)
        core.add_bearings(partial_bearings((math.pi / 2 - 0.465, None, None), t, seq=k))
        step = core.step(pose_msg(None, t, status="MISSING_BEACON", seq=k), t)
    assert step is not None and step.state["mode"] == "emergency_rotate"
    assert step.state["tried"][0] == "BEACONS_RIGHT" and step.command["turn_radps"] < 0, step.state


def test_a_visible_pose_beyond_the_range_barrier_walks_forwards_not_spins() -> None:
    core = sup.core_for(CFG)
    core.set_plan(sup.plan_for(CFG, pose=GOAL))
    q = (0.0, -4.3, 0.0)
    z = tuple(float(v) for v in camera_map(np.asarray(q), sup.landmark_from_config(CFG)))
    step = None
    for k in range(30):
        t = T0 + int(k / 30 * 1e9)
        core.add_bearings(bearings_msg(z, t, seq=k))  # type: ignore[arg-type]
        step = core.step(pose_msg(q, t, seq=k), t)
    assert step is not None and step.state["mode"] == "recover" and step.state["situation"] == "TOO_FAR"
    assert step.command["speed_level"] > 0 and "range barrier" in step.state["reason"]


def test_the_default_controller_tracks_the_shortest_visible_path() -> None:
    assert load_config(None).supervisor.controller == "shortest"
    cfg = load_config(None, ("supervisor.plan_build_latency_s=0",))  # the paths at once (test_path_queries: later)
    core = sup.core_for(cfg)
    core.set_plan(sup.plan_for(cfg, pose=GOAL))
    latency_ns = round(cfg.supervisor.track_query_latency_s * 1e9)
    steps = []
    for k in range(int(latency_ns / 1e9 * 30) + 3):  # 30 Hz, a fresh frame each step, the robot standing
        t = T0 + int(k / 30 * 1e9)
        steps.append(core.step(pose_msg((0.3, -2.8, 0.0), t, seq=k), t + 10**6))
    waiting = [s for s in steps if s.state["path_answers"] == 0]
    assert waiting and all(s.state["mode"] == "f2" and s.command["stop"] for s in waiting)  # stood for the path
    assert (len(waiting) - 1) / 30 <= cfg.supervisor.track_query_latency_s <= len(waiting) / 30
    step = steps[-1]
    assert step.state["mode"] == "track" and not step.command["stop"], step.state["reason"]
    assert step.state["path_answers"] == 1
