"""Following a planned visible path: rotations in place and straight walks, one segment after another.

The shortest visible path of the planar objective (``control.shortest_path``) is a sequence of rotations in
place and straight translations along the heading (forwards or backwards: a unicycle moves only along its
heading). :func:`segments` turns its dense poses into that sequence; :func:`command` follows it:

* **rotate** to the segment's heading at up to ``rotate_radps`` (proportional to the error), until within
  ``rotate_tol_rad`` (``rotate_exit_rad`` when a walk follows: its steering takes up the rest); a rotation
  of at most ``walk_through_rad`` between two walks is not stopped for: the lattice's heading steps make
  many such small rotations, which the next walk's steering takes up;
* **walk** along the segment's line at ``speed_mps`` (``slow_mps`` for the last ``slow_within_m`` of the
  path's last walk, or of every walk with ``slow_every_walk``: an intermediate walk that ends at full speed
  coasts a few cm past its end, which the next segment's progress and steering absorb), steering
  towards the line: the desired heading is the segment's plus sign(v)·atan(k_y·e_y) (e_y the distance to the
  right of the line, at most ``max_steer_rad``), and ω = k_θ × its error — so a sideways slip leaves only an
  offset of tan(slip angle)/k_y — until the progress along the segment reaches its length.

It gives up — status LOST, with the reason — when the robot is farther than ``max_cross_m`` from the line or
``max_heading_rad`` off the segment's heading while walking, or a segment takes longer than its length at the
slow speed allows (plus ``patience_s``): the caller then falls back to a controller that needs no path. Pure:
the plan is a frozen value, advanced by returning a new one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import StrEnum

import numpy as np
from numpy.typing import ArrayLike

from control.camera_map import wrap_angle
from control.checks import check_numbers
from control.errors import ControlError


class Status(StrEnum):
    TRACKING = "tracking"
    DONE = "done"
    LOST = "lost"


@dataclass(frozen=True)
class Segment:
    """A rotation in place to ``heading`` (``length_m`` 0), or a straight walk from ``start`` of signed
    ``length_m`` (negative: backwards) along ``heading`` (the forward direction is (−sin θ, cos θ))."""

    heading: float  # θ (rad)
    start: tuple[float, float]  # (x, y) (m)
    length_m: float  # signed; 0: a rotation

    @property
    def rotation(self) -> bool:
        return self.length_m == 0.0


@dataclass(frozen=True)
class TrackParams:
    speed_mps: float = 0.3
    slow_mps: float = 0.1
    slow_within_m: float = 0.04
    turn_radps: float = 0.6  # while walking
    rotate_radps: float = 0.6  # rotating in place
    k_heading: float = 4.0  # 1/s
    k_cross: float = 3.0  # 1/m: steer atan(k·e_y) towards the line …
    max_steer_rad: float = 0.2  # … at most this far off the segment's heading
    rotate_tol_rad: float = 0.02
    rotate_exit_rad: float = 0.02  # a rotation followed by a walk ends this close to its heading (≥ rotate_tol_rad)
    slow_every_walk: bool = True  # False: slow down only at the end of the path's last walk
    walk_through_rad: float = 0.08  # a rotation smaller than this between two walks is steered while walking
    min_turn_radps: float = 0.05
    max_cross_m: float = 0.35  # the pose estimate scatters by several cm a few metres from the landmark
    max_heading_rad: float = 0.5
    patience_s: float = 8.0
    min_segment_m: float = 0.01  # shorter translations are merged away
    min_rotation_rad: float = 0.02  # smaller heading changes are not a rotation segment

    def __post_init__(self) -> None:
        check_numbers(self, nonnegative=("walk_through_rad",), error=ControlError,
                      positive=("speed_mps", "slow_mps", "turn_radps", "k_heading", "k_cross", "max_steer_rad",
                                "rotate_tol_rad", "max_cross_m", "max_heading_rad", "patience_s", "min_turn_radps",
                                "min_segment_m", "min_rotation_rad", "rotate_radps", "rotate_exit_rad"))  # fmt: skip
        if self.rotate_exit_rad < self.rotate_tol_rad:
            raise ControlError(f"rotate_exit_rad ({self.rotate_exit_rad}) must be ≥ rotate_tol_rad "
                               f"({self.rotate_tol_rad})")  # fmt: skip


@dataclass(frozen=True)
class Plan:
    """Where the robot is in the path: the segments, the current one, and when it began (s)."""

    segments: tuple[Segment, ...]
    index: int = 0
    segment_started_s: float | None = None

    @property
    def done(self) -> bool:
        return self.index >= len(self.segments)

    @property
    def length_m(self) -> float:
        return float(sum(abs(s.length_m) for s in self.segments))


def _forward(theta: float) -> np.ndarray:
    return np.array([-math.sin(theta), math.cos(theta)])


def segments(poses: ArrayLike, params: TrackParams = TrackParams()) -> tuple[Segment, ...]:
    """The rotate/walk sequence of a path given as dense poses (N, 3) from its start to its goal.

    A step that moves the position is a translation along the heading it ends with; a heading change larger
    than ``min_rotation_rad`` between translations becomes a rotation in place, and a change of the direction
    of travel (forwards/backwards) ends a walk.
    """
    p = np.asarray(poses, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 1 or not np.isfinite(p).all():
        raise ControlError(f"a path is a finite (N, 3) array of poses, got shape {p.shape}")
    out: list[Segment] = []
    heading = float(p[0, 2])
    anchor = p[0, :2].copy()
    direction = 0.0
    for k in range(1, len(p)):
        d = p[k, :2] - p[k - 1, :2]
        if float(np.hypot(*d)) < 1e-9:
            continue  # a rotation in place: the heading change is taken at the next translation or the end
        step_heading = float(p[k, 2])
        if abs(float(wrap_angle(step_heading - heading))) > params.min_rotation_rad:
            _close_walk(out, anchor, p[k - 1, :2], heading, params)
            out.append(Segment(step_heading, (float(p[k - 1, 0]), float(p[k - 1, 1])), 0.0))
            heading, anchor, direction = step_heading, p[k - 1, :2].copy(), 0.0
        sign = 1.0 if float(d @ _forward(heading)) >= 0 else -1.0
        if direction != 0.0 and sign != direction:
            _close_walk(out, anchor, p[k - 1, :2], heading, params)
            anchor = p[k - 1, :2].copy()
        direction = sign
    _close_walk(out, anchor, p[-1, :2], heading, params)
    final = float(p[-1, 2])
    if abs(float(wrap_angle(final - heading))) > params.min_rotation_rad:
        out.append(Segment(final, (float(p[-1, 0]), float(p[-1, 1])), 0.0))
    return tuple(out)


def _close_walk(out: list[Segment], a: np.ndarray, b: np.ndarray, heading: float, params: TrackParams) -> None:
    length = float((b - a) @ _forward(heading))
    if abs(length) >= params.min_segment_m:
        out.append(Segment(heading, (float(a[0]), float(a[1])), length))


def plan(poses: ArrayLike, params: TrackParams = TrackParams()) -> Plan:
    """A plan that starts at the first segment of the path ``poses``."""
    return Plan(segments(poses, params))


def command(plan: Plan, q: tuple[float, float, float], t_s: float, params: TrackParams,
            turn_limits: tuple[float, float] | None = None) -> tuple[Plan, float, float, Status, str]:  # fmt: skip
    """(plan advanced, forward m/s, turn rad/s, status, reason) at pose ``q`` and time ``t_s``.

    ``turn_limits``: the rotations (lo, hi) from the current heading allowed here (``control.search.
    heading_window``: those that keep the beacons in view); the desired heading is clamped into them.
    """
    lo, hi = turn_limits if turn_limits is not None and turn_limits[0] <= turn_limits[1] else (-math.pi, math.pi)
    x, y, th = q
    while not plan.done:
        seg = plan.segments[plan.index]
        if plan.segment_started_s is None:
            plan = replace(plan, segment_started_s=t_s)
        elapsed = t_s - float(plan.segment_started_s)  # type: ignore[arg-type]
        err = float(wrap_angle(seg.heading - th))
        if seg.rotation:
            before = plan.segments[plan.index - 1] if plan.index > 0 else None
            between_walks = (
                before is not None
                and not before.rotation
                and plan.index + 1 < len(plan.segments)
                and not plan.segments[plan.index + 1].rotation
                and abs(float(wrap_angle(seg.heading - before.heading))) <= params.walk_through_rad
            )
            walk_next = plan.index + 1 < len(plan.segments) and not plan.segments[plan.index + 1].rotation
            tol = params.rotate_exit_rad if walk_next else params.rotate_tol_rad
            if abs(err) <= tol or between_walks:
                plan = replace(plan, index=plan.index + 1, segment_started_s=None)
                continue
            if elapsed > abs(err) / params.rotate_radps + params.patience_s:
                return plan, 0.0, 0.0, Status.LOST, f"rotation to {seg.heading:.3f} rad not finished in {elapsed:.1f} s"
            cap = params.rotate_radps
            w = float(np.clip(params.k_heading * min(max(err, lo), hi), -cap, cap))
            if abs(w) < params.min_turn_radps:
                w = math.copysign(params.min_turn_radps, w)  # a gait turn slower than this barely moves
            return plan, 0.0, w, Status.TRACKING, f"track: rotating to segment {plan.index + 1}/{len(plan.segments)}"
        fwd = _forward(seg.heading)
        rel = np.array([x - seg.start[0], y - seg.start[1]])
        direction = math.copysign(1.0, seg.length_m)
        progress = float(rel @ fwd) * direction  # along the segment, in its direction of travel
        cross = float(rel @ np.array([fwd[1], -fwd[0]]))  # to the right of the heading line (m)
        remaining = abs(seg.length_m) - progress
        if remaining <= 0.005:
            plan = replace(plan, index=plan.index + 1, segment_started_s=None)
            continue
        if abs(cross) > params.max_cross_m:
            return plan, 0.0, 0.0, Status.LOST, f"{abs(cross):.3f} m off segment {plan.index + 1}'s line"
        if abs(err) > params.max_heading_rad:
            return plan, 0.0, 0.0, Status.LOST, f"{abs(err):.3f} rad off segment {plan.index + 1}'s heading"
        if elapsed > abs(seg.length_m) / params.slow_mps + params.patience_s:
            return plan, 0.0, 0.0, Status.LOST, f"segment {plan.index + 1} not walked in {elapsed:.1f} s"
        last_walk = params.slow_every_walk or not any(not g.rotation for g in plan.segments[plan.index + 1:])
        speed = params.slow_mps if remaining < params.slow_within_m and last_walk else params.speed_mps
        v = direction * speed
        # steer towards the line: right of it (cross > 0) walking forwards, head left of the segment's heading
        # (backwards: right), by atan(k_y·e_y) up to max_steer_rad; a sideways slip then leaves an offset of
        # only tan(slip angle)/k_y
        cap = params.max_steer_rad
        steer = direction * float(np.clip(math.atan(params.k_cross * cross), -cap, cap))
        w = params.k_heading * min(max(float(wrap_angle(seg.heading + steer - th)), lo), hi)
        w = float(np.clip(w, -params.turn_radps, params.turn_radps))
        return plan, v, w, Status.TRACKING, f"track: walking segment {plan.index + 1}/{len(plan.segments)}"
    return plan, 0.0, 0.0, Status.DONE, "track: path done"
