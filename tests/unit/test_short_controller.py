"""The short controller in the state machine: it tracks the planned shortest visible path from where Q is
entered, stays inside Q, falls back to f̂₂ when the bearings ahead would leave Q, and walks less than the
paper's controller. A unicycle at 30 Hz with exact bearings (the twin campaigns measure it with disturbances)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from control.camera_map import LINEAR_LANDMARK, camera_map
from control.errors import ControlError
from control.fine_approach import FineParams
from control.goal import GoalSettings, plan_goal
from control.supervisor import Decision, Observation, State, Supervisor, SupervisorParams

GOAL = (0.0, -1.6, 0.0)
SETTINGS = GoalSettings(LINEAR_LANDMARK, fov_half_rad=0.5, d_max_m=4.0, nav_k=1, nav_kappa=1000.0, sigma="sigma3",
                        sigma_order=2, controller="shortest")  # fmt: skip
DT = 1 / 30
PARAMS = SupervisorParams(settle_dwell_s=0.5, fine=FineParams(radius_m=0.08))


def step(sup: Supervisor, obs: Observation) -> Decision:
    """One step, its path question (if it asked one) answered at once, used at the next step — what
    ``control.supervisor_core`` does with a latency of 0 (its own tests cover the latency and the thread)."""
    d = sup.step(obs)
    if sup.query is not None and sup.planner is not None:
        sup.answer(sup.query.ident, sup.planner(sup.query.q))
    return d


def run(start: tuple[float, float, float], controller: str, steps: int = 6000) -> tuple[float, list[State], bool]:
    plan = plan_goal(replace(SETTINGS, controller=controller), pose=GOAL)
    sup = Supervisor(None, None, PARAMS)
    sup.set_goal(plan.nav, plan.sigma, 0.0, plan.path_from if plan.paths is not None else None)
    q = np.asarray(start, dtype=float)
    path, states, always_in_q = 0.0, [], True
    for k in range(steps):
        z = camera_map(q, LINEAR_LANDMARK)
        obs = Observation(k * DT, (float(q[0]), float(q[1]), float(q[2])), True, True, float(np.mean(z)),
                          seen=(float(z[0]), float(z[1]), float(z[2])))  # fmt: skip
        d = step(sup, obs)
        states.append(d.state)
        if d.state in (State.DONE, State.FAILED):
            break
        nxt = q + DT * np.array([-math.sin(q[2]) * d.forward_mps, math.cos(q[2]) * d.forward_mps, d.turn_radps])
        path += float(np.hypot(*(nxt[:2] - q[:2])))
        q = nxt
        always_in_q &= bool(plan.nav.inside(q[None, :])[0])
    assert states[-1] == State.DONE, (controller, start, states[-1], q)
    assert math.hypot(q[0] - GOAL[0], q[1] - GOAL[1]) < 0.03
    return path, states, always_in_q


@pytest.mark.parametrize("start", [(0.8, -3.0, 0.3), (0.3, -1.6, 0.0), (-0.6, -2.0, -0.3)])
def test_it_tracks_the_path_stays_in_q_and_walks_less_than_the_paper(start: tuple[float, float, float]) -> None:
    short, states, in_q = run(start, "shortest")
    paper, paper_states, _ = run(start, "paper")
    assert State.TRACK in states and State.TRACK not in paper_states
    assert in_q
    assert short < 0.85 * paper, (short, paper)


def test_without_a_path_from_here_the_paper_controller_takes_the_goal() -> None:
    plan = plan_goal(SETTINGS, pose=GOAL)
    sup = Supervisor(None, None, PARAMS)
    sup.set_goal(plan.nav, plan.sigma, 0.0, lambda q: None)
    z = camera_map(np.asarray((0.5, -2.5, 0.2)), LINEAR_LANDMARK)
    obs = Observation(0.0, (0.5, -2.5, 0.2), True, True, 1.5, seen=tuple(float(v) for v in z))  # type: ignore[arg-type]
    asked = step(sup, obs)
    assert asked.state == State.F2 and asked.stop and "asked for the path" in asked.reason
    d = step(sup, replace(obs, t_s=DT))
    assert d.state == State.F2 and not d.stop


def test_a_command_whose_bearings_would_leave_q_falls_back_to_f2() -> None:
    """A path that heads straight out of Q: the certificate refuses the first walk and f̂₂ takes over."""
    plan = plan_goal(SETTINGS, pose=GOAL)
    out_of_q = np.array([[0.0, -2.2, 0.0], [0.0, -2.2, 1.2], [-1.5, -1.5, 1.2]])  # turn far left, then walk
    sup = Supervisor(None, None, replace(PARAMS, track_max_plans=1))
    sup.set_goal(plan.nav, plan.sigma, 0.0, lambda q: out_of_q)
    q = np.array([0.0, -2.2, 0.0])
    reasons = []
    for k in range(200):
        z = camera_map(q, LINEAR_LANDMARK)
        d = step(sup, Observation(k * DT, tuple(q), True, True, 1.57, seen=tuple(float(v) for v in z)))  # type: ignore[arg-type]
        reasons.append(d.reason)
        if d.state == State.F2 and not d.stop:  # (step 0 stood, asking for the path)
            break
        q = q + DT * np.array([-math.sin(q[2]) * d.forward_mps, math.cos(q[2]) * d.forward_mps, d.turn_radps])
        assert plan.nav.inside(q[None, :])[0], "the certificate let the pose leave Q"
    assert d.state == State.F2 and "fell back" in d.reason, reasons[-3:]


def test_walking_beside_the_edge_it_turns_to_keep_the_beacons_in_view() -> None:
    """Beacon 3 0.005 rad inside Q's right limit; walking straight on would take it out within the check's
    horizon (−0.009 rad in 0.15 s). The tracker turns right while walking instead of handing over to f̂₂."""
    plan = plan_goal(SETTINGS, pose=GOAL)
    th = -0.02 + (camera_map(np.array([-0.6, -2.0, -0.02]), LINEAR_LANDMARK)[2] - plan.nav.zeta_min - 0.005)
    q0 = np.array([-0.6, -2.0, th])
    z = camera_map(q0, LINEAR_LANDMARK)
    assert z[2] - plan.nav.zeta_min == pytest.approx(0.005, abs=1e-4)
    straight = np.array([q0, q0 + np.array([-math.sin(th), math.cos(th), 0.0])])  # one walk along the heading, 1 m
    sup = Supervisor(None, None, PARAMS)
    sup.set_goal(plan.nav, plan.sigma, 0.0, lambda q: straight)
    obs = Observation(0.0, tuple(q0), True, True, float(np.mean(z)), seen=tuple(float(v) for v in z))  # type: ignore[arg-type]
    step(sup, obs)  # asks for the path, standing
    d = step(sup, obs)
    assert d.state == State.TRACK and d.forward_mps > 0, d.reason
    h, margin = PARAMS.track_horizon_s, PARAMS.track_view_margin_rad
    assert d.turn_radps < 0  # right: a rotation by Δ moves every bearing to ζ − Δ
    ahead = q0 + h * np.array([-math.sin(th) * d.forward_mps, math.cos(th) * d.forward_mps, 0.0])
    assert camera_map(ahead, LINEAR_LANDMARK)[2] - h * d.turn_radps >= plan.nav.zeta_min + margin - 1e-3


def test_a_query_that_finds_no_path_does_not_use_up_the_goals_plans() -> None:
    """At the edge of the planner's shrunk Q a query finds no path; it is asked again track_replan_s later, and
    the goal's one plan (track_max_plans = 1) is still there for the query that finds one."""
    plan = plan_goal(SETTINGS, pose=GOAL)
    asked: list[float] = []

    def planner(q: tuple[float, float, float]) -> np.ndarray | None:
        asked.append(q[0])
        return None if len(asked) < 3 else plan.path_from(q)

    params = replace(PARAMS, track_max_plans=1)
    sup = Supervisor(None, None, params)
    sup.set_goal(plan.nav, plan.sigma, 0.0, planner)
    q = (0.5, -2.5, 0.2)
    z = camera_map(np.asarray(q), LINEAR_LANDMARK)
    states = []
    for k in range(int(3 * params.track_replan_s / DT) + 2):
        d = step(sup, Observation(k * DT, q, True, True, 1.5, seen=tuple(float(v) for v in z)))  # type: ignore[arg-type]
        states.append(d.state)  # the robot is held in place: only the planning is under test
    assert len(asked) == 3 and states[-1] == State.TRACK, (asked, states[-5:])


def test_with_whole_beacons_the_planner_keeps_away_from_an_outer_beacon() -> None:
    """Near beacon 3 the beacon's rim reaches past the image's top and bottom (the vision refuses such frames): with
    ``whole_beacons`` the planned paths stay out of there, and the configuration builds it from the camera."""
    from control.goal import WholeBeacons
    from runtime.config import load_config
    from runtime.processes.supervisor import goal_settings, whole_beacons

    cfg = load_config(None)
    wb = whole_beacons(cfg)
    assert wb is not None and goal_settings(cfg).whole_beacons == wb
    assert whole_beacons(load_config(None, ("supervisor.plan_whole_beacons=false",))) is None
    near, far = np.array([[0.86, -0.48, 0.9]]), np.array([[1.04, -0.72, 0.9]])  # 0.6 and 0.9 m from b3
    assert not wb.ok(near, LINEAR_LANDMARK)[0] and wb.ok(far, LINEAR_LANDMARK)[0]
    assert wb.ok(np.array([GOAL]), LINEAR_LANDMARK)[0]
    plain = plan_goal(SETTINGS, pose=GOAL)
    kept = plan_goal(replace(SETTINGS, whole_beacons=wb), pose=GOAL)
    assert plain.paths is not None and kept.paths is not None
    assert plain.paths.inside(near)[0] and not kept.paths.inside(near)[0]
    start = (1.247, -0.396, 1.385)  # beside beacon 3: the plain shortest path passes within 0.7 m of it
    before, path = plain.path_from(start), kept.path_from(start)
    assert before is not None and not wb.ok(before, LINEAR_LANDMARK).all()
    assert path is not None and wb.ok(path, LINEAR_LANDMARK).all()
    # a start 0.63 m from beacon 1, inside Q: no path of the constrained field leaves from there; the fallback's does
    inside_zone = (-0.963, -0.424, -1.238)
    assert not wb.ok(np.array([inside_zone]), LINEAR_LANDMARK)[0] and kept.fallback_paths is not None
    with pytest.raises(ControlError):
        kept.paths.path(inside_zone)
    out = kept.path_from(inside_zone)
    assert out is not None and np.allclose(out[0], inside_zone)
    assert plain.fallback_paths is None
    # with the zigzag planner the fallback stays the lattice's (a zigzag from there lost the view at the bearings
    # level: docs/results/tilted-return)
    zigzag = plan_goal(replace(SETTINGS, whole_beacons=wb, plan_zigzag_leg_m=0.3), pose=GOAL)
    assert zigzag.paths is not None and zigzag.paths.spec.zigzag_leg_m == 0.3
    assert zigzag.fallback_paths is not None and zigzag.fallback_paths.spec.zigzag_leg_m == 0.0
    with pytest.raises(ControlError, match="margin"):
        WholeBeacons(0.25, 0.25, 0.43, 0.43, 0.04, margin_rad=0.5)


def test_at_the_edge_of_q_the_robot_walks_inwards_rather_than_stand_for_the_planner() -> None:
    """Standing for the paths (or a path's answer) is for a robot well inside Q. Near the range barrier the
    estimate flickers across Q's edge, and standing there made every frame judged outside an emergency stop (a
    pixel-level run stood 10 s); there f̂₂ walks inwards and the robot stands once it has room."""
    plan = plan_goal(SETTINGS, pose=GOAL)
    params = replace(PARAMS, edge_guard_rad=0.03)
    ys = np.linspace(-3.0, -4.5, 1501)
    room = [Supervisor(plan.nav, plan.sigma, params)._edge_room(np.array([[0.0, y, 0.0]])) for y in ys]
    edge_y = next(float(y) for y, r in zip(ys, room, strict=True) if r is not None and 0 < r < 0.01)
    assert plan.nav.inside(np.array([[0.0, edge_y, 0.0]]))[0]

    def first(q: tuple[float, float, float], planner: object = None) -> Decision:
        sup = Supervisor(None, None, params)
        sup.set_goal(plan.nav, plan.sigma, 0.0, planner, paths_coming=planner is None)  # type: ignore[arg-type]
        z = camera_map(np.asarray(q), LINEAR_LANDMARK)
        return sup.step(Observation(0.0, q, True, True, float(np.mean(z)), seen=tuple(float(v) for v in z)))  # type: ignore[arg-type]

    inside, edge = (0.3, -2.8, 0.0), (0.0, edge_y, 0.0)
    assert first(inside).stop and "waiting for the paths" in first(inside).reason
    at_edge = first(edge)
    assert at_edge.state == State.F2 and not at_edge.stop and "f̂₂" in at_edge.reason, at_edge.reason
    assert at_edge.forward_mps or at_edge.turn_radps
    asked = first(inside, plan.path_from)
    assert asked.stop and "asked for the path" in asked.reason
    walks = first(edge, plan.path_from)
    assert walks.state == State.F2 and not walks.stop, walks.reason
