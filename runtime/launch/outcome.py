"""The verdict of one run, from ``sim/truth`` and ``control/state``: what ``rhex-servo up`` prints.

The lockstep twin and the stack campaigns use the same :class:`OutcomeTracker`, so a graph run and a twin
run are judged by one rule.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from runtime.messages import ControllerState, SimTruth

SETTLE_S = 1.0
"""After the supervisor reports DONE, the run goes on this long (the body settles) before it is judged."""


def wrap_angle(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


@dataclass
class Outcome:
    """What ``up`` prints. Errors are from the simulated truth (``sim/truth``) against the goal pose.

    ``reached``: the supervisor reported DONE and the true final pose is within ``tolerance_m`` and
    ``tolerance_rad`` of the goal (on a real robot, without truth: the supervisor reported DONE).
    ``duration_s``: from the goal being accepted to DONE (or to the end).
    ``switches``: f̄₂ ↔ f₁ switches of the state machine. ``visibility_lost``: some truth sample had a beacon
    outside the camera's field of view (counted only after the supervisor first saw the landmark in Q, so a
    start outside the view does not count). ``start``: the first true pose (the robot where it was put down),
    also when the run fails. ``search_s``: time the supervisor spent searching or recovering; ``failure``,
    ``never_seen`` (beacons 1–3 never seen) and ``tried`` (the search situations acted on): why a search gave up.
    """

    reached: bool = False
    final_position_error_m: float | None = None
    final_heading_error_rad: float | None = None
    duration_s: float | None = None
    switches: int = 0
    visibility_lost: bool = False
    done: bool = False
    stopped_by: str = ""
    start: list[float] | None = None
    goal: list[float] | None = None
    final_pose: list[float] | None = None
    tolerance_m: float = 0.0
    tolerance_rad: float = 0.0
    path_length_m: float = 0.0
    arc_length_ratio: float | None = None
    visibility_lost_samples: int = 0
    truth_samples: int = 0
    modes: dict[str, float] = field(default_factory=dict)
    emergencies: int = 0
    holds: int = 0
    search_s: float = 0.0
    failure: str | None = None
    never_seen: list[int] = field(default_factory=list)
    tried: list[str] = field(default_factory=list)
    failed_process: str | None = None
    exit_codes: dict[str, int | None] = field(default_factory=dict)
    can_bus: str = ""
    recording: str | None = None
    viewer_url: str | None = None
    logs: str | None = None


class OutcomeTracker:
    """Accumulates truth and controller-state messages into an :class:`Outcome`."""

    def __init__(
        self, goal: Sequence[float], tolerance_m: float, tolerance_rad: float, truth_required: bool = True
    ) -> None:
        self.goal = tuple(float(v) for v in goal)
        self.truth_required = truth_required
        self.tolerance_m = tolerance_m
        self.tolerance_rad = tolerance_rad
        self.first: SimTruth | None = None
        self.last: SimTruth | None = None
        self.path_length_m = 0.0
        self.samples = 0
        self.invisible = 0
        self.switches = 0
        self.mode = ""
        self.mode_since_ns: int | None = None
        self.mode_time: dict[str, float] = {}
        self.emergencies = 0
        self.holds = 0
        self.goal_set_ns: int | None = None
        self.done_ns: int | None = None
        self.failed_ns: int | None = None
        self.in_view = False  # the supervisor has servoed (f1/f2) at least once: visibility counts from then
        self.search_s = 0.0
        self.failure: str | None = None
        self.never_seen: list[int] = [1, 2, 3]
        self.tried: list[str] = []

    def set_goal(self, goal: Sequence[float], now_ns: int) -> None:
        self.goal = tuple(float(v) for v in goal)
        self.goal_set_ns = now_ns

    def add_truth(self, t: SimTruth) -> None:
        if self.last is not None:
            self.path_length_m += math.hypot(t.x_m - self.last.x_m, t.y_m - self.last.y_m)
        if self.first is None:
            self.first = t
        self.last = t
        self.samples += 1
        if self.in_view and not all(t.visible):
            self.invisible += 1

    def add_state(self, s: ControllerState) -> None:
        self.switches = max(self.switches, s.switches)
        after_goal = self.goal_set_ns is not None and s.stamp_ns >= self.goal_set_ns
        if after_goal:
            self.search_s, self.never_seen, self.tried = s.search_s, list(s.never_seen), list(s.tried)
            if s.mode in ("f1", "f2", "track"):
                self.in_view = True
            if s.mode == "failed" and self.failed_ns is None:
                self.failed_ns, self.failure = s.stamp_ns, s.failure or s.reason
        if s.mode != self.mode:
            if self.mode_since_ns is not None and self.mode:
                self.mode_time[self.mode] = self.mode_time.get(self.mode, 0.0) + (s.stamp_ns - self.mode_since_ns) / 1e9
            if s.mode.startswith("emergency") and not self.mode.startswith("emergency"):
                self.emergencies += 1
            if s.mode == "hold" and self.goal_set_ns is not None:
                self.holds += 1
            self.mode, self.mode_since_ns = s.mode, s.stamp_ns
        if (
            s.mode == "done"
            and self.done_ns is None
            and self.goal_set_ns is not None
            and s.stamp_ns >= self.goal_set_ns
        ):
            self.done_ns = s.stamp_ns

    def errors(self) -> tuple[float | None, float | None]:
        if self.last is None:
            return None, None
        gx, gy, gt = self.goal
        return math.hypot(self.last.x_m - gx, self.last.y_m - gy), abs(wrap_angle(self.last.theta_rad - gt))

    def outcome(self, now_ns: int) -> Outcome:
        pos, head = self.errors()
        done = self.done_ns is not None
        end = self.done_ns if self.done_ns is not None else now_ns
        modes = dict(self.mode_time)
        if self.mode and self.mode_since_ns is not None:
            modes[self.mode] = modes.get(self.mode, 0.0) + max(0.0, (now_ns - self.mode_since_ns) / 1e9)
        ratio = None
        if self.first is not None:
            d0 = math.hypot(self.first.x_m - self.goal[0], self.first.y_m - self.goal[1])
            ratio = self.path_length_m / d0 if d0 > 1e-9 else None
        if self.samples == 0 and not self.truth_required:
            reached = done  # a real robot: no truth to judge by, the supervisor's verdict is all there is
        else:
            reached = bool(
                done and pos is not None and head is not None and pos <= self.tolerance_m and head <= self.tolerance_rad
            )
        return Outcome(
            reached=reached,
            final_position_error_m=None if pos is None else round(pos, 4),
            final_heading_error_rad=None if head is None else round(head, 4),
            duration_s=None if self.goal_set_ns is None else round((end - self.goal_set_ns) / 1e9, 3),
            switches=self.switches,
            visibility_lost=self.invisible > 0,
            done=done,
            start=None if self.first is None else [self.first.x_m, self.first.y_m, self.first.theta_rad],
            goal=list(self.goal),
            final_pose=None if self.last is None else [self.last.x_m, self.last.y_m, self.last.theta_rad],
            tolerance_m=self.tolerance_m,
            tolerance_rad=self.tolerance_rad,
            path_length_m=round(self.path_length_m, 4),
            arc_length_ratio=None if ratio is None else round(ratio, 3),
            visibility_lost_samples=self.invisible,
            truth_samples=self.samples,
            modes={k: round(v, 3) for k, v in modes.items()},
            emergencies=self.emergencies,
            holds=self.holds,
            search_s=round(self.search_s, 3),
            failure=self.failure,
            never_seen=self.never_seen,
            tried=self.tried,
        )
