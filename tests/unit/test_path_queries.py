"""The short controller's path queries: asked by the state machine, answered by the core (at once, in a thread,
or where replay says), used no sooner than ``track_query_latency_s`` after the question, given up after
``track_query_timeout_s``; the robot stands meanwhile and the control loop never waits for the planner."""

from __future__ import annotations

import threading
from dataclasses import replace

import numpy as np

from control import supervisor_core as sc
from control.supervisor import PathQuery
from runtime.config import load_config
from runtime.messages import PoseEstimate
from runtime.processes import supervisor as sup

CFG = load_config(None, ("supervisor.plan_build_latency_s=0",))  # the short controller, its paths at once
GOAL = (0.0, -1.6, 0.0)
START = (0.3, -2.8, 0.0)
T0 = 10**12
PERIOD_NS = round(1e9 / 30)


def pose(k: int) -> PoseEstimate:
    t = T0 + k * PERIOD_NS
    x, y, th = START
    return PoseEstimate(source="test", epoch_ns=1, seq=k, stamp_ns=t, valid=True, status="OK", x_m=x, y_m=y,
                        theta_rad=th, bearings_seq=k, bearings_stamp_ns=t, frame_stamp_ns=t)  # fmt: skip


def core(paths: sc.PathsMode, planner: object = None) -> sc.SupervisorCore:
    c = sup.core_for(CFG, paths=paths)
    plan = sup.plan_for(CFG, pose=GOAL)  # with its paths: the planner is there from the first step
    c.set_plan(plan)
    if planner is not None:
        c.set_plan(replace(plan, paths=None, fallback_paths=None))
        c.step(pose(0), T0)  # adopts the goal; then the planner under test replaces the paths' query
        c.supervisor.set_planner(planner)  # type: ignore[arg-type]
    return c


def run(c: sc.SupervisorCore, steps: range) -> list[sc.Step]:
    return [c.step(pose(k), T0 + k * PERIOD_NS + 10**6) for k in steps]


def test_the_answer_is_used_after_the_modelled_latency_and_the_robot_stands_meanwhile() -> None:
    c = core("now")
    out = run(c, range(30))
    modes = [(s.state["mode"], s.command["stop"], s.state["path_answers"]) for s in out]
    waiting = [m for m in modes if m[2] == 0]
    assert all(m[:2] == ("f2", True) for m in waiting), modes
    latency = CFG.supervisor.track_query_latency_s
    early = [k for k in range(30) if k * PERIOD_NS < round(latency * 1e9)]  # steps before asked + latency
    assert len(waiting) == len(early) > 0, (len(waiting), latency)
    assert modes[-1] == ("track", False, 1)


def test_an_unanswered_query_is_given_up_and_the_paper_controller_walks_on() -> None:
    """Mode manual with nobody answering: the wait fails after track_query_timeout_s (a wait that can fail)."""
    c = core("manual")
    timeout = CFG.supervisor.track_query_timeout_s
    out = run(c, range(int(timeout * 30) + 5))
    assert all(s.command["stop"] for s in out[: int(timeout * 30)]), [s.state["reason"] for s in out[:3]]
    last = out[-1]
    assert last.state["mode"] == "f2" and not last.command["stop"], last.state["reason"]
    assert any("no answer to the path query" in s.state["reason"] for s in out), [s.state["reason"] for s in out[-6:]]
    assert last.state["path_answers"] == 0
    assert c.answer_query() is False or c.supervisor.query is None  # nothing asked any more (replan not due)


def test_a_late_answer_to_a_question_given_up_is_dropped() -> None:
    c = core("manual")
    run(c, range(2))
    asked = c.supervisor.query
    assert isinstance(asked, PathQuery)
    run(c, range(2, int(CFG.supervisor.track_query_timeout_s * 30) + 5))  # given up
    assert c.supervisor.answer(asked.ident, np.zeros((2, 3))) is False
    assert c.supervisor.query is None


def test_in_the_background_the_loop_steps_while_the_planner_works() -> None:
    """A planner that cannot finish until the test lets it: every step still returns (standing), and the
    answer, once there, is tracked — the step never called the planner itself."""
    plan = sup.plan_for(CFG, pose=GOAL)
    release, started = threading.Event(), threading.Event()

    def slow(q: tuple[float, float, float]) -> np.ndarray | None:
        started.set()
        if not release.wait(timeout=30):
            raise AssertionError("never released")
        return plan.path_from(q)

    c = core("background", slow)
    out = run(c, range(1, 20))  # 0.6 s of steps with the planner blocked
    assert started.wait(timeout=30), "the query never reached the planner"
    assert all(s.command["stop"] and s.state["path_answers"] == 0 for s in out)
    release.set()
    for _ in range(3000):  # until the thread's answer is in (the steps stand meanwhile); bounded
        with c._lock:
            if c._asked is None or c._asked.done:
                break
        threading.Event().wait(0.01)
    else:
        raise AssertionError("the planner thread never answered")
    after = run(c, range(20, 23))
    assert after[-1].state["mode"] == "track" and after[-1].state["path_answers"] == 1, after[-1].state["reason"]


def test_replay_answers_where_the_recording_says_and_steps_identically() -> None:
    recorded = run(core("now"), range(40))
    replay = core("manual")
    for k, st in enumerate(recorded):
        while st.state["path_answers"] > replay.path_answers and replay.answer_query():
            pass
        again = replay.step(pose(k), T0 + k * PERIOD_NS + 10**6)
        assert again.state == st.state and again.command == st.command, k
    assert recorded[-1].state["path_answers"] == 1


def test_a_goals_paths_are_used_after_the_modelled_build_time_the_robot_standing_meanwhile() -> None:
    cfg = load_config(None)
    build = cfg.supervisor.plan_build_latency_s
    assert build > 0
    c = sup.core_for(cfg)  # mode now: built with the goal, used when the process would have them
    c.set_plan(sup.plan_for(cfg, pose=GOAL))
    out = run(c, range(int(build * 30) + 20))
    before = [s for s in out if not s.state["planner"]]
    assert before and all(s.state["mode"] == "f2" and s.command["stop"] for s in before)  # stands, not f̂₂
    assert "waiting for the paths" in before[0].state["reason"] and not before[-1].state["paths_built"]
    early = [k for k in range(len(out)) if k * PERIOD_NS < round(build * 1e9)]  # the goal was adopted at step 0
    assert len(before) == len(early), (len(before), len(early))
    assert out[-1].state["mode"] == "track" and out[-1].state["path_answers"] == 1


def test_a_build_that_never_ends_is_given_up_and_the_paper_controller_takes_the_goal() -> None:
    """Mode manual with nobody attaching the paths: the wait fails after track_build_timeout_s."""
    cfg = load_config(None, ("supervisor.track_build_timeout_s=1.0",))
    c = sup.core_for(cfg, paths="manual")
    c.set_plan(c.plan_goal(pose=GOAL))
    out = run(c, range(45))
    assert all(s.command["stop"] for s in out[:30]), [s.state["reason"] for s in out[:2]]
    assert out[-1].state["mode"] == "f2" and not out[-1].command["stop"], out[-1].state["reason"]
    assert any("no paths to the goal in 1 s" in s.state["reason"] for s in out)


def test_a_goal_without_paths_stops_the_wait_when_the_build_says_so() -> None:
    """A build that finds no paths (add_paths hands the plan back without them for a goal too near Q's edge
    for the margin) ends the wait at once: the paper's controller walks."""
    c = sup.core_for(CFG, paths="manual")
    c.set_plan(c.plan_goal(pose=GOAL))
    first = run(c, range(1))[0]
    assert first.command["stop"] and not first.state["paths_built"]
    plan = c.plan
    assert plan is not None
    c._paths_ready(plan)  # what the build thread hands over when add_paths finds none
    after = run(c, range(1, 3))
    assert after[-1].state["paths_built"] and not after[-1].state["planner"]
    assert after[-1].state["mode"] == "f2" and not after[-1].command["stop"], after[-1].state["reason"]
