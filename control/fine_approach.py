"""The end of a run, designed for accuracy: a short manoeuvre planned from the averaged pose near the goal.

Near the goal the paper's f₁ (eq. 40) regulates a unicycle only asymptotically (Brockett's condition: no
smooth time-invariant feedback stabilises it), and with RHex's discrete gait speeds (the slowest is 0.1 m/s)
and a saturated turn rate it hunts: the robot stops wherever it first crosses the tolerance, or circles a
few centimetres away. The fine approach replaces that last stretch by a plan made once, from the mean of
the poses measured while standing (SETTLE), executed with the pose estimate as feedback:

1. ``TILT`` — rotate in place to the goal heading tilted by ±α, chosen so that walking along it removes the
   lateral offset; α is at most ``max_tilt_rad`` and inside the headings that keep the beacons in Q;
2. ``SHIFT`` — walk backwards at the slowest gait (away from the landmark, where the beacons draw together and
   stay in Q), holding that heading, until the lateral offset (goal frame) changes sign;
3. ``ALIGN`` — rotate in place to the goal heading;
4. ``ADVANCE`` — walk straight forwards or backwards until the longitudinal offset changes sign;
5. then stand (SETTLE) and judge the mean pose again; the supervisor replans a bounded number of times.

With ``tilted_return`` the way back is tilted too, a V instead of a shift then a straight return: SHIFT ends as
soon as a straight walk the other way, at a tilt inside the window, leads to the goal position (the tilt
β = −atan(e_lat / e_lon) that does so shrinks as the shift goes on); ``TURN`` rotates to it and ``RETURN`` walks
it until the longitudinal offset changes sign; then ALIGN (and ADVANCE for what is left). A robot that stands
where such a walk already leads to the goal (far enough in front or behind for its lateral offset) takes it
at once: TURN, RETURN, ALIGN, no shift. For a lateral offset e and tilts α out, β back, the path is
e·(cos α + cos β) / sin(α + β): e / sin α for β = α, against e·(1 + cos α) / sin α ≈ 2e / sin α for the
straight return (β = 0) — half the walking for one more rotation.

Goal frame: the goal's heading θ* faces f = (−sin θ*, cos θ*) (the robot moves along body +y, eq. 11); its
lateral axis is l = (cos θ*, sin θ*). e_lon = (p − p*)·f, e_lat = (p − p*)·l. Walking with speed v at heading
θ* + α moves the robot by v·(−sin α) along l and v·cos α along f.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import StrEnum

from control.camera_map import wrap_angle
from control.checks import check_numbers


class Phase(StrEnum):
    TILT = "TILT"
    SHIFT = "SHIFT"
    TURN = "TURN"
    RETURN = "RETURN"
    ALIGN = "ALIGN"
    ADVANCE = "ADVANCE"
    DONE = "DONE"


@dataclass(frozen=True)
class FineParams:
    """Where the fine approach starts, what it aims at and how it steers (lengths in m, angles in rad)."""

    radius_m: float = 0.08  # start within this distance of the goal (0: off, the paper's ending) ...
    max_heading_rad: float = 0.3  # ... and this heading error
    position_tol_m: float = 0.01  # the aim; an offset under half of it skips the manoeuvre
    heading_tol_rad: float = 0.02  # the aim in heading (likewise)
    max_tilt_rad: float = 0.2  # largest tilt of the lateral shift's walk
    turn_gain: float = 2.0  # yaw rate per radian of heading error (1/s) ...
    max_turn_radps: float = 0.3  # ... clipped to this
    align_tol_rad: float = 0.005  # a rotation phase ends within this
    attempts: int = 4  # plans before giving up
    tilted_return: bool = False  # walk back to the goal on a tilt too (a V; false: straight back, ADVANCE)

    def __post_init__(self) -> None:
        check_numbers(self, nonnegative=("radius_m",), positive=("max_heading_rad", "position_tol_m",
                      "heading_tol_rad", "max_tilt_rad", "turn_gain", "max_turn_radps", "align_tol_rad"))
        if self.attempts < 1:
            raise ValueError(f"FineParams.attempts must be ≥ 1, got {self.attempts}")

    @property
    def enabled(self) -> bool:
        return self.radius_m > 0


@dataclass(frozen=True)
class Plan:
    """A fine-approach manoeuvre: the tilted heading of the shift and its direction (+1 forwards, −1 back)."""

    goal: tuple[float, float, float]
    shift_heading_rad: float
    shift_direction: float
    lateral_sign: float  # sign of e_lat when planned (the shift ends when it flips)
    longitudinal_sign: float  # sign of e_lon before ADVANCE or RETURN (its end when it flips)
    phase: Phase
    return_window: tuple[float, float] = (0.0, 0.0)  # tilted_return: the tilts from θ* the return may take
    return_heading_rad: float = 0.0  # TURN, RETURN: the return's heading


def wrap(a: float) -> float:
    """An angle wrapped to (−π, π] (``control.camera_map.wrap_angle`` for one float)."""
    return float(wrap_angle(a))


def goal_frame_errors(q: tuple[float, float, float], goal: tuple[float, float, float]) -> tuple[float, float, float]:
    """(e_lon, e_lat, heading error) of pose ``q`` in the goal's frame (m, m, rad)."""
    dx, dy = q[0] - goal[0], q[1] - goal[1]
    c, s = math.cos(goal[2]), math.sin(goal[2])
    return (-s * dx + c * dy, c * dx + s * dy, wrap(q[2] - goal[2]))


def plan(
    q: tuple[float, float, float], goal: tuple[float, float, float], params: FineParams,
    tilt_window: tuple[float, float] = (-math.inf, math.inf),
) -> Plan:
    """The manoeuvre from the averaged pose ``q``. ``tilt_window``: the rotations from θ* (rad, left positive)
    that keep the beacons in Q at the goal (empty → no tilt possible: align and advance only)."""
    e_lon, e_lat, _ = goal_frame_errors(q, goal)
    lon_sign = 1.0 if e_lon >= 0 else -1.0
    if abs(e_lat) <= 0.5 * params.position_tol_m or tilt_window[0] > tilt_window[1]:
        return Plan(goal, goal[2], 0.0, 0.0, lon_sign, Phase.ALIGN)
    lo, hi = tilt_window
    back = (max(lo, -params.max_tilt_rad), min(hi, params.max_tilt_rad)) if params.tilted_return else (0.0, 0.0)
    # tilted_return: straight to the goal position when a visible tilt leads there (no shift first)
    beta = return_tilt(e_lon, e_lat, lon_sign, back)
    if beta is not None:
        return Plan(goal, goal[2], lon_sign, 1.0 if e_lat > 0 else -1.0, lon_sign, Phase.TURN, back,
                    wrap(goal[2] + beta))  # fmt: skip
    # Backwards: away from the landmark (the goal faces it), where the beacons draw together, so a tilt that
    # keeps them in Q where the shift starts keeps them in Q all along it; ADVANCE then walks straight back.
    direction = -1.0
    # lateral velocity along l is −direction·v·sin α: it must have the sign of −e_lat
    tilt_sign = (1.0 if e_lat > 0 else -1.0) * direction
    alpha = params.max_tilt_rad
    alpha = min(alpha, hi) if tilt_sign > 0 else min(alpha, -lo)
    if alpha <= 0.02:  # the view does not allow a useful tilt that way: walk the other way round
        direction, tilt_sign = -direction, -tilt_sign
        alpha = min(params.max_tilt_rad, hi) if tilt_sign > 0 else min(params.max_tilt_rad, -lo)
        if alpha <= 0.02:
            return Plan(goal, goal[2], 0.0, 0.0, lon_sign, Phase.ALIGN)
    return Plan(goal, wrap(goal[2] + tilt_sign * alpha), direction, 1.0 if e_lat > 0 else -1.0, lon_sign, Phase.TILT,
                back)  # fmt: skip


def return_tilt(e_lon: float, e_lat: float, shift_direction: float, window: tuple[float, float]) -> float | None:
    """The tilt β from θ* of a straight walk against ``shift_direction`` from the goal-frame offset (e_lon,
    e_lat) to the goal position, if the robot is past the goal's line that way and β lies in ``window``; else
    None. Walking at θ* + β with direction d moves (d·cos β, −d·sin β) per metre in (lon, lat); with d =
    −shift_direction that reaches (0, 0) for β = −atan(e_lat / e_lon)."""
    if e_lon * shift_direction <= 0:
        return None
    beta = -math.atan(e_lat / e_lon)
    return beta if window[0] <= beta <= window[1] and window[0] < window[1] else None


def command(p: Plan, q: tuple[float, float, float], params: FineParams, speed_mps: float) -> tuple[Plan, float, float]:
    """Advance the plan with the current pose estimate ``q``; returns (plan, forward m/s, turn rad/s)."""
    e_lon, e_lat, _ = goal_frame_errors(q, p.goal)

    def turn_to(heading: float) -> float:
        err = wrap(heading - q[2])
        return max(-params.max_turn_radps, min(params.max_turn_radps, params.turn_gain * err))

    phase = p.phase
    if phase == Phase.TILT:
        if abs(wrap(p.shift_heading_rad - q[2])) <= params.align_tol_rad:
            phase = Phase.SHIFT
        else:
            return p, 0.0, turn_to(p.shift_heading_rad)
    if phase == Phase.SHIFT:
        beta = return_tilt(e_lon, e_lat, p.shift_direction, p.return_window)
        if e_lat * p.lateral_sign <= 0:
            phase = Phase.ALIGN
        elif beta is not None:
            p = replace(p, phase=Phase.TURN, return_heading_rad=wrap(p.goal[2] + beta),
                        longitudinal_sign=1.0 if e_lon >= 0 else -1.0)  # fmt: skip
            phase = Phase.TURN
        else:
            return replace(p, phase=Phase.SHIFT), p.shift_direction * speed_mps, turn_to(p.shift_heading_rad)
    if phase == Phase.TURN:
        if abs(wrap(p.return_heading_rad - q[2])) > params.align_tol_rad:
            return p, 0.0, turn_to(p.return_heading_rad)
        p = replace(p, phase=Phase.RETURN)
        phase = Phase.RETURN
    if phase == Phase.RETURN:
        if e_lon * p.longitudinal_sign > 0:
            return p, -p.shift_direction * speed_mps, turn_to(p.return_heading_rad)
        phase = Phase.ALIGN
    if phase == Phase.ALIGN:
        if abs(wrap(p.goal[2] - q[2])) > params.align_tol_rad:
            return replace(p, phase=Phase.ALIGN), 0.0, turn_to(p.goal[2])
        lon_sign = 1.0 if e_lon >= 0 else -1.0
        if abs(e_lon) <= 0.5 * params.position_tol_m:
            return replace(p, phase=Phase.DONE, longitudinal_sign=lon_sign), 0.0, 0.0
        p = replace(p, phase=Phase.ADVANCE, longitudinal_sign=lon_sign)
        phase = Phase.ADVANCE
    if phase == Phase.ADVANCE and e_lon * p.longitudinal_sign > 0:
        return p, -p.longitudinal_sign * speed_mps, turn_to(p.goal[2])
    return replace(p, phase=Phase.DONE), 0.0, 0.0
