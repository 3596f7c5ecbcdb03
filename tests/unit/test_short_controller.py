"""The short controller in the state machine: it tracks the planned shortest visible path from where Q is
entered, stays inside Q, falls back to f̂₂ when the bearings ahead would leave Q, and walks less than the
paper's controller. A unicycle at 30 Hz with exact bearings (the twin campaigns measure it with disturbances)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from control.camera_map import LINEAR_LANDMARK, camera_map
from control.fine_approach import FineParams
from control.goal import GoalSettings, plan_goal
from control.supervisor import Observation, State, Supervisor, SupervisorParams

GOAL = (0.0, -1.6, 0.0)
SETTINGS = GoalSettings(LINEAR_LANDMARK, fov_half_rad=0.5, d_max_m=4.0, nav_k=1, nav_kappa=1000.0, sigma="sigma3",
                        sigma_order=2, controller="shortest")  # fmt: skip
DT = 1 / 30
PARAMS = SupervisorParams(settle_dwell_s=0.5, fine=FineParams(radius_m=0.08))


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
        d = sup.step(obs)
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
    d = sup.step(Observation(0.0, (0.5, -2.5, 0.2), True, True, 1.5, seen=tuple(float(v) for v in z)))  # type: ignore[arg-type]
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
        d = sup.step(Observation(k * DT, tuple(q), True, True, 1.57, seen=tuple(float(v) for v in z)))  # type: ignore[arg-type]
        reasons.append(d.reason)
        if d.state == State.F2:
            break
        q = q + DT * np.array([-math.sin(q[2]) * d.forward_mps, math.cos(q[2]) * d.forward_mps, d.turn_radps])
        assert plan.nav.inside(q[None, :])[0], "the certificate let the pose leave Q"
    assert d.state == State.F2 and "fell back" in d.reason, reasons[-3:]
