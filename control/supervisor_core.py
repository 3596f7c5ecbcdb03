"""The supervisor's core: goals, the recent bearings, the §IV-A.4 state machine, and what each step publishes.

No I/O and no middleware: the supervisor process (``runtime.processes.supervisor``) feeds it from Zenoh, the
lockstep twin (``runtime.twin``) from its scheduler, replay (``runtime.replay``) from a recording — the same
object, so there is one implementation of every decision. Its inputs are read structurally (:class:`PoseLike`,
:class:`BearingsLike`: the fields of ``runtime.messages.PoseEstimate`` and ``Bearings``); its outputs are the
field dicts of ``ControllerState`` and ``GaitCommand``.

Times are monotonic nanoseconds given by the caller.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from dataclasses import dataclass, replace
from typing import Any, Literal, Protocol

import numpy as np

from control.gait_levels import GaitLevels, quantise
from control.goal import GoalPlan, GoalRefusedError, GoalSettings, add_paths, plan_goal, snapshot_bearings
from control.pose_estimate import NOT_INVERTIBLE, BearingsLike
from control.supervisor import (
    Decision,
    Observation,
    PathQuery,
    Planner,
    SearchReport,
    State,
    Supervisor,
    SupervisorParams,
)

STATUS_OK = "OK"

LANDMARK_NOT_SEEN = frozenset(
    {
        "TOO_DARK",
        "MISSING_BEACON",
        "AMBIGUOUS",
        "MERGED",
        "AT_IMAGE_EDGE",
        "PARTIALLY_OCCLUDED",
        "TILTED",
        "NOT_COLLINEAR",
        "OUT_OF_ORDER",
        NOT_INVERTIBLE,
    }
)
"""Statuses of an invalid pose that mean "the frame is fresh but the landmark is not usable in it" (the vision
pipeline's statuses, and the inverse map's NOT_INVERTIBLE): the state machine's emergency (stop, then search,
§IV-A.3). Any other invalid status (stale or missing input, an unknown reason) makes it HOLD."""


class PoseLike(Protocol):
    """The fields of a pose estimate the core reads (``runtime.messages.PoseEstimate``)."""

    @property
    def seq(self) -> int: ...
    @property
    def valid(self) -> bool: ...
    @property
    def status(self) -> str: ...
    @property
    def x_m(self) -> float | None: ...
    @property
    def y_m(self) -> float | None: ...
    @property
    def theta_rad(self) -> float | None: ...
    @property
    def frame_stamp_ns(self) -> int: ...
    @property
    def replayed(self) -> bool: ...


class GoalLike(Protocol):
    """The fields of a goal request (``runtime.messages.Goal``): ``kind`` "pose" (with ``pose``) or "snapshot"."""

    @property
    def kind(self) -> str: ...
    @property
    def pose(self) -> tuple[float, float, float] | None: ...


@dataclass(frozen=True)
class CoreSettings:
    """Everything the core needs: the state machine's parameters, goal planning, the gaits, and the age beyond
    which a pose (by its frame's stamp) is stale (s)."""

    params: SupervisorParams
    goal: GoalSettings
    levels: GaitLevels
    max_pose_age_s: float
    # a path query's answer is used no sooner than this after it was asked, and a goal's paths no sooner than
    # path_build_latency_s after the goal: what the twin takes the planner's time to be, and the least the
    # process waits (so that the two agree while the planner keeps up)
    path_query_latency_s: float = 0.0
    path_build_latency_s: float = 0.0


# ---------------------------------------------------------------------------------------------------------
# messages → Observation, Decision → GaitCommand (pure)


def observation(
    pose: PoseLike | None,
    now_ns: int,
    max_age_s: float,
    mean_bearing_rad: float | None = None,
    bearings: BearingsLike | None = None,
) -> Observation:
    """What the state machine sees at ``now_ns`` (monotonic ns) given the newest pose estimate.

    The age is that of the *frame* behind the pose (``frame_stamp_ns``): older than ``max_age_s``, missing, or
    invalid for a reason other than the landmark (stale or missing upstream input) → not fresh (HOLD). Invalid
    because the landmark is not usable in a fresh frame (:data:`LANDMARK_NOT_SEEN`) → fresh but not visible
    (emergency) when the bearings of a fresh frame say what it shows; without them, not fresh. Valid and fresh →
    the pose, also outside Q (the state machine decides what that means).
    ``bearings``: the newest bearings; its per-beacon ``seen_zeta`` becomes the observation's ``seen`` when its
    frame is at most ``max_age_s`` old (what the search turns by).
    """
    t_s = now_ns / 1e9
    seen = None
    if bearings is not None and now_ns - bearings.frame_stamp_ns <= max_age_s * 1e9:
        seen = bearings.zeta if bearings.zeta is not None else bearings.seen_zeta
    if pose is None or now_ns - pose.frame_stamp_ns > max_age_s * 1e9:
        return Observation(t_s, None, False, False, mean_bearing_rad)
    if pose.valid:
        q = (float(pose.x_m), float(pose.y_m), float(pose.theta_rad))  # type: ignore[arg-type]
        return Observation(t_s, q, True, True, mean_bearing_rad, frame_t_s=pose.frame_stamp_ns / 1e9, seen=seen)
    if pose.status in LANDMARK_NOT_SEEN and seen is not None:
        return Observation(t_s, None, True, False, mean_bearing_rad, seen=seen)
    # a refused frame whose content is not here (its bearings message lost or late on a starved machine): what
    # it shows is unknown, and read as "no beacon" the search would sweep blindly — wait for the next frame
    return Observation(t_s, None, False, False, mean_bearing_rad)


def gait_command_fields(decision: Decision, levels: GaitLevels, frame_stamp_ns: int | None) -> dict[str, Any]:
    """The GaitCommand fields for a decision: an explicit stop, or a gait level and a clamped turn rate.

    Quantised by ``control.gait_levels.quantise`` with ``never_stand`` (see there why a non-zero request never
    rounds to stand); a backwards request stands unless the gaits allow reverse.
    """
    if decision.stop:
        return {"speed_level": 0, "forward_mps": 0.0, "turn_radps": 0.0, "stop": True, "frame_stamp_ns": frame_stamp_ns}
    q = quantise(decision.forward_mps, decision.turn_radps, levels, never_stand=True)
    return {
        "speed_level": q.speed_level,
        "forward_mps": q.forward_mps,
        "turn_radps": q.turn_radps,
        "stop": False,
        "frame_stamp_ns": frame_stamp_ns,
    }


def search_fields(decision: Decision, report: SearchReport) -> dict[str, Any]:
    """The ControllerState fields that say what the search saw and did (texts cut to the message's limits)."""
    return {
        "reason": decision.reason[:256],
        "situation": None if decision.situation is None else decision.situation.value,
        "never_seen": report.never_seen,
        "search_s": round(report.search_s, 3),
        "tried": report.tried[:16],
        "failure": None if report.failure is None else report.failure[:256],
    }


def mode_name(state: State) -> str:
    """The ControllerState ``mode`` for a state: ``idle``, ``f2``, ``f1``, ``done``, ``hold``, ``emergency_stop``..."""
    return state.value.lower()


# ---------------------------------------------------------------------------------------------------------
# the core: goal + state machine + bookkeeping


@dataclass(frozen=True)
class Step:
    """One control step's outputs: the ControllerState and GaitCommand fields, and the decision behind them."""

    decision: Decision
    state: dict[str, Any]
    command: dict[str, Any]


PathsMode = Literal["now", "background", "manual"]
"""When the short controller's paths to a goal are built (about a second), and its path queries answered:
``now`` with the goal, and each query when asked (the twin, tests: the answer is used
``path_query_latency_s`` later on the caller's clock); ``background`` in a thread while the robot stands (the
state machine's ``paths_coming``), each query in a thread (the supervisor process: planning must not stall the
loop, the goal's reply or the driver's deadman); ``manual`` only when :meth:`SupervisorCore.attach_paths` and
:meth:`SupervisorCore.answer_query` are called (replay: at the steps the recording says)."""

log = logging.getLogger(__name__)


@dataclass
class _Asked:
    """A path query being answered: the question, the planner it went to, the earliest step to use the answer
    at (asked + ``path_query_latency_s``), and the answer once ``done``."""

    query: PathQuery
    planner: Planner
    ready_ns: int
    path: np.ndarray | None = None
    done: bool = False


class SupervisorCore:
    """The supervisor without middleware: adopts goals, keeps the recent bearings, steps the state machine.

    Thread-safe: :meth:`request_goal` may run on a callback thread while :meth:`step` runs in the loop. Every
    ControllerState says whether the short controller's paths were in use (``planner``), so that replay
    attaches them at the same step.
    """

    def __init__(self, settings: CoreSettings, paths: PathsMode = "now") -> None:
        self.settings = settings
        self.paths_mode: PathsMode = paths
        self.planner_ready = False
        self.paths_built = False  # the current goal's path build has finished (with paths or without)
        self._ready_paths: GoalPlan | None = None  # built in the background, adopted at the next step ...
        self._paths_not_before_ns = 0  # ... at or after this (the goal's step + path_build_latency_s)
        self.build_s: float | None = None  # how long the last goal's paths took to build (s of wall time)
        self.query_s: float | None = None  # how long the last path query took
        self.params = settings.params
        self.supervisor = Supervisor(None, None, self.params)
        self.plan: GoalPlan | None = None
        self.switches = 0
        self.outside_q = 0
        self._last_moving: State | None = None
        self._pending: GoalPlan | None = None
        self._bearings: deque[BearingsLike] = deque(maxlen=64)
        self._mean_bearing: float | None = None
        self._latest_bearings: BearingsLike | None = None
        self._bearings_seq: int | None = None
        self._asked: _Asked | None = None
        self.path_answers = 0  # path queries answered so far (ControllerState.path_answers: replay answers there)
        self._lock = threading.Lock()

    # -- inputs

    def add_bearings(self, bearings: BearingsLike) -> None:
        """Remember a bearings message (for snapshots and for which side the beacons were last seen)."""
        with self._lock:
            self._bearings.append(bearings)
            # only a report of what a frame shows: the vision's STALE_FRAME (no fresh frame) names the last
            # frame it had, and taken as that frame's content it read as "no beacon in the image" — a loaded
            # machine's search then swept the wrong way
            shows_frame = bearings.status == STATUS_OK or bearings.status in LANDMARK_NOT_SEEN
            if shows_frame and (
                self._latest_bearings is None or bearings.frame_stamp_ns >= self._latest_bearings.frame_stamp_ns
            ):
                self._latest_bearings = bearings
            self._bearings_seq = bearings.seq
            seen = [z for z in (bearings.zeta or bearings.seen_zeta) if z is not None]
            if seen:  # partial detections count: they say on which side the landmark is
                self._mean_bearing = float(np.mean(seen))

    def plan_goal(self, *, pose: object = None, zeta_goal: object = None) -> GoalPlan:
        """Plan a goal with this core's settings (GoalRefusedError saying why it cannot be adopted); with the
        paths only in mode ``now``."""
        return plan_goal(self.settings.goal, pose=pose, zeta_goal=zeta_goal, with_paths=self.paths_mode == "now")

    def attach_paths(self) -> None:
        """Build the current goal's paths now and use them from the next step (mode ``manual``)."""
        with self._lock:
            plan = self._pending or self.plan
        if plan is not None:
            self._paths_ready(add_paths(plan, self.settings.goal))

    def _paths_ready(self, plan: GoalPlan) -> None:
        with self._lock:
            self._ready_paths = plan

    def _build_in_background(self, plan: GoalPlan) -> None:
        if self.settings.goal.controller != "shortest" or plan.paths is not None:
            return
        goal_settings = self.settings.goal

        def build() -> None:
            t0 = time.monotonic()
            try:
                built = add_paths(plan, goal_settings)
            except Exception:  # a planner bug must not leave the robot standing: no paths → the paper's controller
                log.exception("building the paths to %s failed", plan.pose)
                built = plan
            self.build_s = time.monotonic() - t0
            self._paths_ready(built)

        threading.Thread(target=build, name="path-planner", daemon=True).start()

    def answer_query(self) -> bool:
        """Answer the pending path query now (mode ``manual``: replay, at the step the recording answered it);
        False when there is none."""
        asked = self._asked
        if asked is None:
            return False
        self._asked = None
        self.path_answers += 1
        self.supervisor.answer(asked.query.ident, asked.planner(asked.query.q))
        return True

    def _take_answer(self, now_ns: int) -> None:
        with self._lock:
            asked = self._asked
            if asked is None or not asked.done or now_ns < asked.ready_ns:
                return
            self._asked = None
        self.path_answers += 1
        self.supervisor.answer(asked.query.ident, asked.path)

    def _dispatch(self, now_ns: int) -> None:
        """Send the state machine's new path question (if any) to its planner, by :data:`PathsMode`."""
        query, planner = self.supervisor.query, self.supervisor.planner
        if query is None or planner is None:
            self._asked = None  # given up (or none): a late answer is dropped
            return
        if self._asked is not None and self._asked.query.ident == query.ident:
            return
        asked = _Asked(query, planner, now_ns + round(self.settings.path_query_latency_s * 1e9))
        self._asked = asked
        if self.paths_mode == "now":
            asked.path, asked.done = planner(query.q), True
        elif self.paths_mode == "background":
            threading.Thread(target=self._answer_in_background, args=(asked,), name="path-query",
                             daemon=True).start()  # fmt: skip

    def _answer_in_background(self, asked: _Asked) -> None:
        t0 = time.monotonic()
        try:
            path = asked.planner(asked.query.q)
        except Exception:  # a planner bug must not leave the robot standing: no path → f̂₂
            log.exception("path query from %s failed", asked.query.q)
            path = None
        self.query_s = time.monotonic() - t0
        with self._lock:
            asked.path, asked.done = path, True

    def request_goal(self, goal: GoalLike, now_ns: int) -> dict[str, Any]:
        """Handle a goal request; returns the GoalReply fields. The goal takes effect at the next step."""
        try:
            if goal.kind == "pose":
                plan = self.plan_goal(pose=goal.pose)
            else:
                with self._lock:
                    history = list(self._bearings)
                plan = self.plan_goal(zeta_goal=snapshot_bearings(history, now_ns, ok=STATUS_OK))
        except GoalRefusedError as e:
            return {"accepted": False, "reason": str(e)[:256], "pose": None, "zeta_goal": None}
        self.set_plan(plan)
        return {
            "accepted": True,
            "reason": f"{plan.kind} goal adopted",
            "pose": plan.pose,
            "zeta_goal": plan.zeta_goal,
        }

    def set_plan(self, plan: GoalPlan) -> None:
        """Adopt a goal at the next step (as request_goal does once the goal is planned)."""
        with self._lock:
            self._pending = plan
        if self.paths_mode == "background":
            self._build_in_background(plan)

    # -- the control step

    def step(self, pose: PoseLike | None, now_ns: int) -> Step:
        """Advance the state machine with the newest pose (or None) at ``now_ns``; return what to publish."""
        with self._lock:
            pending, self._pending = self._pending, None
            mean_bearing = self._mean_bearing
            latest_bearings = self._latest_bearings
            bearings_seq = self._bearings_seq
        latency_ns = round(self.settings.path_build_latency_s * 1e9)
        if pending is not None:
            shortest = self.settings.goal.controller == "shortest"
            if self.paths_mode == "now" and shortest and latency_ns > 0:
                self._paths_ready(pending)  # built with the goal (or none); used when the process would have them
                pending = replace(pending, paths=None, fallback_paths=None)
            self.plan = pending
            planner = pending.path_from if pending.paths is not None else None
            self.supervisor.set_goal(pending.nav, pending.sigma, now_ns / 1e9, planner,
                                     paths_coming=shortest and planner is None)  # fmt: skip
            self.planner_ready = planner is not None
            self.paths_built = planner is not None or not shortest
            self._paths_not_before_ns = now_ns + latency_ns if self.paths_mode != "manual" else 0
        with self._lock:  # after the goal's step is known: paths built faster than the model wait for it
            ready = None
            if self._ready_paths is not None and now_ns >= self._paths_not_before_ns:
                ready, self._ready_paths = self._ready_paths, None
        if ready is not None and self.plan is not None and ready.nav is self.plan.nav:
            self.paths_built = True
            if ready.paths is not None:
                self.plan = ready  # the paths to the current goal are ready: tracked from the next F2 step
                self.supervisor.set_planner(ready.path_from)
                self.planner_ready = True
                self._last_moving = None
            else:  # none (a goal too near Q's edge for the margin): the paper's controller, without waiting
                self.supervisor.set_planner(None)
        self._take_answer(now_ns)
        obs = observation(pose, now_ns, self.settings.max_pose_age_s, mean_bearing, latest_bearings)
        if obs.q is not None and self.plan is not None and not bool(self.plan.nav.inside([obs.q])[0]):
            self.outside_q += 1  # the camera sees the beacons, from outside Q: the state machine searches
        decision = self.supervisor.step(obs)
        self._dispatch(now_ns)
        frame_stamp = pose.frame_stamp_ns if pose is not None else None
        command = gait_command_fields(decision, self.settings.levels, frame_stamp)
        command["replayed"] = bool(pose.replayed) if pose is not None else False  # the driver decides on it
        self.supervisor.sent(now_ns / 1e9, command["forward_mps"], command["turn_radps"])
        if decision.state in (State.F1, State.F2):
            if self._last_moving is not None and decision.state != self._last_moving:
                self.switches += 1
            self._last_moving = decision.state
        plan = self.plan
        state = {
            "mode": mode_name(decision.state),
            "phi": decision.phi,
            "xi": decision.xi,
            "sigma": decision.sigma,
            "u_forward_mps": command["forward_mps"],
            "u_turn_radps": command["turn_radps"],
            "goal": plan.pose if plan is not None else None,
            "zeta_goal": plan.zeta_goal if plan is not None else None,
            "switches": self.switches,
            "pose_seq": pose.seq if pose is not None else None,
            "frame_stamp_ns": frame_stamp,
            **search_fields(decision, self.supervisor.search_report()),
            "step_ns": now_ns,
            "bearings_seq": bearings_seq,
            "planner": self.planner_ready,
            "paths_built": self.paths_built,
            "path_answers": self.path_answers,
        }
        return Step(decision, state, command)

