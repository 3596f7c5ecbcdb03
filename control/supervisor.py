"""The supervisory state machine of §IV-A.4 with the experimental controller of §IV-B, as a pure object.

States and transitions (each transition names its reason in the returned :class:`Decision`):

    IDLE ──goal──► F2 (f̂₂, eq. 61/63)
    F2 ──a planner is set and gives a path from here (the short controller, control.path_tracking)──► TRACK
    TRACK ──the path's end──► F1; ──off the path, a stalled segment, or bearings ahead that would leave Q──► F2
    F2 ──σ crosses zero (the stable-manifold approximation), confirmed on `flip_confirm` samples──► F1
    F1 ──ξ ≤ γ (center manifold) outside the goal set, after `min_dwell_f1_s`──► F2
    F1, F2 ──φ < ε, or position and heading within tolerance──► SETTLE (stop, so that no turn is still going on)
    SETTLE ──after `settle_dwell_s`, the mean of the poses measured while standing inside the tolerances──► DONE
           (stop; stays there until a new goal)
    SETTLE ──that mean outside them at the end of the dwell, or beyond `settle_exit_scale` × them earlier (the
           robot coasted on)──► F1 (resume the approach)
    F1, F2 ──landmark not visible, or pose outside Q──► EMERGENCY_STOP ──after `emergency_stop_s`──► the search:
    EMERGENCY_ROTATE (turn in place towards the beacons, or sweep when none is seen) or RECOVER (walk towards or
           away from the landmark when no rotation can enter Q: too far, too oblique, too close), chosen on every
           frame by :func:`control.search.diagnose` from the bearings seen (``docs/search.md``)
    EMERGENCY_ROTATE ──landmark visible with the pose inside Q──► F2 (restart as at the beginning)
    RECOVER ──pose inside Q with ``search_margin_rad`` to spare──► F2
    EMERGENCY_*, RECOVER ──a bound exceeded (a full turn with nothing found, the walk's distance or time, the
           landmark seen from behind for ``out_of_order_timeout_s``)──► FAILED (stop, with the reason; stays
           there until a new goal). :meth:`Supervisor.search_report` says what was seen and tried.
    any moving state ──no fresh pose (stale or missing input)──► HOLD (stop) ──fresh pose──► the state it left

A goal is accepted without any pose: the machine starts on F2, holds while there is no fresh input and
searches as soon as frames arrive in which the landmark is not usable.

Every output is either a finite command or an explicit stop: the object never returns NaN. Times are seconds on
the caller's monotonic clock; the object keeps no clock of its own.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from enum import StrEnum
from typing import TypedDict, Unpack

import numpy as np

from control import fine_approach as fa
from control import path_tracking as pt
from control.camera_map import camera_map, inverse_camera_map
from control.checks import check_numbers
from control.errors import ControlError
from control.fields import escape_input, xi_parts
from control.hybrid import ExperimentalParams, discrete_speed_scaling, regulated_f2_inputs
from control.navigation import NavigationFunction
from control.search import (
    ROTATIONS,
    WALKS,
    Diagnosis,
    Situation,
    ViewGeometry,
    diagnose,
    heading_window,
    seen_bearings,
    walk_turn,
)
from control.sigma import Sigma


class State(StrEnum):
    IDLE = "IDLE"
    F2 = "F2"
    F1 = "F1"
    TRACK = "TRACK"
    SETTLE = "SETTLE"
    FINE = "FINE"
    DONE = "DONE"
    HOLD = "HOLD"
    EMERGENCY_STOP = "EMERGENCY_STOP"
    EMERGENCY_ROTATE = "EMERGENCY_ROTATE"
    RECOVER = "RECOVER"
    FAILED = "FAILED"


MOVING = (State.F1, State.F2)
Planner = Callable[[tuple[float, float, float]], np.ndarray | None]
"""A path planner for the short controller: a pose → the path's poses (N, 3) to the goal, or None."""


@dataclass(frozen=True)
class PathQuery:
    """A question the state machine asks its planner: the path from ``q``, asked at ``t_s``. The state machine
    never calls the planner itself (a zigzag query takes up to a quarter of a second, longer than the driver's
    deadman): whoever runs it (``control.supervisor_core``) answers with :meth:`Supervisor.answer`, and
    ``ident`` tells the answer to this question from a late one to a question given up."""

    ident: int
    q: tuple[float, float, float]
    t_s: float


SEARCHING = (State.EMERGENCY_STOP, State.EMERGENCY_ROTATE, State.RECOVER)


@dataclass(frozen=True)
class SupervisorParams:
    """Thresholds and timings of the state machine (units in the names)."""

    gamma: float = 0.02  # F1 → F2 at ξ ≤ γ (discrete gait steps never settle closer to W^c than this)
    epsilon: float = 1e-5  # goal set φ < ε …
    goal_position_tol_m: float = 0.03  # … or position and heading both within these tolerances
    goal_heading_tol_rad: float = 0.05
    min_dwell_f1_s: float = 2.0  # F1 lasts at least this long before going back to F2
    flip_confirm: int = 2  # consecutive samples with σ of the other sign before F2 → F1
    emergency_stop_s: float = 0.5  # stand still this long before rotating in place
    # A fresh frame the vision refuses (the landmark not usable: a blob's quantised shape read as an occlusion,
    # a beacon merged for a frame) within refusal_hold_s of the last accepted one: hold still (HOLD) and resume
    # the state the robot was in when frames are accepted again; only a longer refusal is an emergency. 0: off
    # (the paper: any frame without the landmark stops the robot and starts the search).
    refusal_hold_s: float = 0.0
    emergency_turn_radps: float = 0.4  # rotation rate while searching for the landmark
    slow_below_phi: float = 1e-3  # use the slowest gait below this level of φ
    # Near the field-of-view limits of φ (the edge of Q) the discrete gaits and the latency carry the robot over
    # the thin barrier of φ before φ can react; there: the slowest gait, a lower turn-rate limit, and (F2) a
    # regulation target below the current level, so that f̂₂ moves back inside instead of along the edge.
    edge_slow_rad: float = 0.0  # a beacon this close (rad) to a field-of-view limit of φ → slowest gait …
    edge_turn_radps: float = 0.6  # … and at most this turn rate
    edge_guard_rad: float = 0.0  # F2: a beacon this close → regulate towards edge_guard_factor·φ
    edge_guard_factor: float = 0.3
    # Latency compensation: control acts on the pose predicted from the measured one by dead reckoning over the
    # commands already sent but not yet visible in it (those since frame time − actuation_lag_s).
    actuation_lag_s: float = 0.0  # command → motion delay of the legs (their first-order response); 0: off
    # Settling (before DONE): command a standstill, then declare DONE only if the measured pose stays within
    # the goal tolerances for settle_dwell_s; otherwise resume the approach on f₁.
    settle_dwell_s: float = 0.0
    # While the robot stands, the estimates differ only by noise (several cm at 2.5 m from the landmark, more
    # than the tolerance), so the judgement is on their mean; a single noisy sample neither ends nor breaks it.
    # Pose filter: the estimate scatters by centimetres at a few metres from the landmark, enough to flip the
    # sign of f₁'s forward speed from frame to frame (the robot dithers short of the goal). Control acts on
    # q̂ ← q̂⁻ + K (q_measured − q̂⁻), q̂⁻ the previous q̂ dead-reckoned (eq. 11) over the commands sent between
    # the two frames; K = 1 turns it off. The field-of-view test (Q) always uses the measured pose.
    pose_filter_gain: float = 1.0
    pose_filter_max_gap_s: float = 0.5  # restart from the measurement after a gap this long (hold, emergency)
    settle_exit_scale: float = 2.0  # leave SETTLE early once the mean of ≥ settle_min_samples is this far out
    settle_min_samples: int = 3
    # The search and recovery (control.search): rotate at emergency_turn_radps towards beacons partly seen, at
    # sweep_turn_radps when none is; give up after search_max_turn_rad of rotation in one episode. Recovery walks
    # at recover_speed_mps (backwards only with allow_reverse), at most recover_max_distance_m and
    # recover_timeout_s per episode, until the pose is search_margin_rad inside Q's limits.
    sweep_turn_radps: float = 0.5  # rotation rate with no beacon in view
    search_max_turn_rad: float = 2 * np.pi + 0.3  # give up after this much rotation in one episode
    search_margin_rad: float = 0.03  # search and recovery end this far inside Q's limits
    recover_speed_mps: float = 0.2
    recover_turn_radps: float = 0.3  # largest turn rate while walking
    recover_max_distance_m: float = 3.0  # per episode
    recover_timeout_s: float = 60.0  # per episode
    # Too far *and* too oblique to walk towards the goal with the beacons in view (the goal's direction lies more
    # than sidestep_trigger_rad outside the headings that keep them in Q): turn to face the goal, walk at most
    # sidestep_max_m by dead reckoning without the beacons, turn back towards the landmark (turn-walk-turn);
    # at most sidestep_max_uses times per goal.
    sidestep_trigger_rad: float = 0.1
    sidestep_max_m: float = 1.5
    sidestep_max_uses: int = 2
    out_of_order_timeout_s: float = 2.0
    allow_reverse: bool = True
    # The fine approach (control.fine_approach): within fine.radius_m of the goal, stand (SETTLE), then walk a
    # manoeuvre planned from the averaged pose; radius 0 keeps the paper's ending (f₁ down to the tolerance).
    fine: fa.FineParams = field(default_factory=lambda: fa.FineParams(radius_m=0.0))
    # The short controller (control.path_tracking): with a planner (``set_goal(..., planner=)``), follow the
    # shortest visible path from where Q is entered; the navigation function stays the safety certificate:
    # the steering is clamped to the headings that keep the beacons in Q, and a command whose bearings
    # ``track_horizon_s`` ahead would leave Q, a robot off the path, or a stalled segment → f̂₂ takes over
    # (TRACK → F2), planning again at most ``track_max_plans`` times per goal, ``track_replan_s`` apart (a query
    # that finds no path is retried and does not count).
    track: pt.TrackParams = field(default_factory=pt.TrackParams)
    track_horizon_s: float = 0.15  # about the legs' lag and one control period: the next step checks again
    track_view_margin_rad: float = 0.015  # walking, turn so the bearings that far ahead stay this far inside Q
    track_max_plans: int = 3
    track_replan_s: float = 2.0
    track_query_timeout_s: float = 2.0  # standing for a path's answer at most this long, then f̂₂ walks on
    track_build_timeout_s: float = 10.0  # standing for a goal's paths (set_goal paths_coming) at most this long
    track_max_segments: int = 120  # a path of more rotate/walk pieces (cusps near the landmark) is left to f̂₂
    escape_input: tuple[float, float] = (0.0, 0.2)  # u₃ = (α₁ m/s, α₂ rad/s) of eq. 39, used where f̄₂ vanishes (on W^c)
    experimental: ExperimentalParams = field(default_factory=ExperimentalParams)

    def __post_init__(self) -> None:
        if not 0 < self.gamma < 1 or not 0 < self.epsilon < 1:
            raise ControlError(f"need 0 < γ, ε < 1, got γ={self.gamma}, ε={self.epsilon}")
        escape_input(*self.escape_input)  # validates: finite, not both zero
        if self.min_dwell_f1_s < 0 or self.emergency_stop_s < 0 or self.flip_confirm < 1:
            raise ControlError("min_dwell_f1_s, emergency_stop_s must be ≥ 0 and flip_confirm ≥ 1")
        if not self.emergency_turn_radps > 0:
            raise ControlError(f"emergency_turn_radps must be > 0, got {self.emergency_turn_radps}")
        check_numbers(self, nonnegative=("edge_slow_rad", "edge_guard_rad", "actuation_lag_s", "settle_dwell_s",
                                         "search_margin_rad", "track_view_margin_rad", "refusal_hold_s"),
                      error=ControlError)  # fmt: skip
        if not 0 < self.pose_filter_gain <= 1:
            raise ControlError(f"pose_filter_gain must lie in (0, 1], got {self.pose_filter_gain}")
        if not self.pose_filter_max_gap_s > 0:
            raise ControlError(f"pose_filter_max_gap_s must be > 0, got {self.pose_filter_max_gap_s}")
        if not self.settle_exit_scale >= 1 or self.settle_min_samples < 1:
            raise ControlError(
                f"settle_exit_scale must be ≥ 1 and settle_min_samples ≥ 1, got {self.settle_exit_scale}, "
                f"{self.settle_min_samples}"
            )
        check_numbers(self, positive=("sweep_turn_radps", "search_max_turn_rad", "recover_speed_mps",
                                      "recover_turn_radps", "recover_max_distance_m", "recover_timeout_s",
                                      "out_of_order_timeout_s"), error=ControlError)  # fmt: skip
        if not self.edge_turn_radps > 0:
            raise ControlError(f"edge_turn_radps must be > 0, got {self.edge_turn_radps}")
        if self.fine.enabled and self.settle_dwell_s <= 0:
            raise ControlError("the fine approach (fine.radius_m > 0) needs settle_dwell_s > 0: it plans from SETTLE")
        if not 0 < self.edge_guard_factor < 1:
            raise ControlError(f"edge_guard_factor must lie in (0, 1), got {self.edge_guard_factor}")
        if not (self.track_query_timeout_s > 0 and self.track_build_timeout_s > 0):
            raise ControlError(f"track_query_timeout_s and track_build_timeout_s must be > 0, got "
                               f"{self.track_query_timeout_s}, {self.track_build_timeout_s}")  # fmt: skip
        if not (np.isfinite(self.track_horizon_s) and self.track_horizon_s > 0 and self.track_replan_s >= 0):
            raise ControlError(f"track_horizon_s must be > 0 and track_replan_s ≥ 0, got {self.track_horizon_s}, "
                               f"{self.track_replan_s}")  # fmt: skip
        if self.track_max_plans < 0 or self.track_max_segments < 1:
            raise ControlError(f"track_max_plans must be ≥ 0 and track_max_segments ≥ 1, got {self.track_max_plans}, "
                               f"{self.track_max_segments}")  # fmt: skip


@dataclass(frozen=True)
class Observation:
    """What the supervisor knows at one instant: a pose estimate, whether it is fresh, whether the landmark is seen.

    ``q`` is the measured pose whenever the camera gives one, also outside Q (``visible`` then says the
    beacons are seen). ``seen``: the per-beacon bearings ζ₁, ζ₂, ζ₃ (rad, None for a beacon not found) of the
    newest fresh frame, also when fewer than three are seen — the search turns by them; without it the search
    uses the bearings ``q`` implies. ``mean_bearing_rad`` (mean of the last seen ζ) says which way to sweep
    when nothing is seen. ``frame_t_s``: when the camera frame behind ``q`` was captured (same clock as
    ``t_s``); with it, and ``actuation_lag_s`` > 0, control acts on the pose predicted from the commands sent
    since (:meth:`Supervisor.sent`).
    """

    t_s: float
    q: tuple[float, float, float] | None
    fresh: bool
    visible: bool
    mean_bearing_rad: float | None = None
    frame_t_s: float | None = None
    seen: tuple[float | None, float | None, float | None] | None = None


@dataclass(frozen=True)
class SearchReport:
    """What the search saw and did since the goal: for the outcome of a run, and its message when it fails.

    ``never_seen``: beacons (1, 2, 3) not seen in any frame since the goal; ``search_s``: time spent in the
    emergency and recovery states; ``tried``: the situations acted on, in order (repeats merged); ``failure``:
    why the search gave up (None while it has not).
    """

    never_seen: tuple[int, ...]
    search_s: float
    tried: tuple[str, ...]
    failure: str | None
    turned_rad: float
    walked_m: float


@dataclass(frozen=True)
class Decision:
    state: State
    stop: bool
    forward_mps: float
    turn_radps: float
    reason: str
    phi: float | None = None
    xi: float | None = None
    sigma: float | None = None
    situation: Situation | None = None


class _Telemetry(TypedDict, total=False):
    """The control values a :class:`Decision` reports besides the command (its ``phi``, ``xi``, ``sigma``)."""

    phi: float | None
    xi: float | None
    sigma: float | None


@dataclass
class _Sidestep:
    """A turn-walk-turn in progress: dead-reckoned pose ``q``, the heading to walk, how far, the heading back."""

    q0: tuple[float, float, float]
    q: tuple[float, float, float]
    heading: float
    distance_m: float
    back_heading: float
    phase: str = "turn"  # turn → walk → back


@dataclass
class _Search:
    """Bookkeeping of the search since the goal (totals) and in the current episode (bounds)."""

    seen_ever: list[bool] = field(default_factory=lambda: [False, False, False])
    search_s: float = 0.0
    tried: list[str] = field(default_factory=list)
    failure: str | None = None
    turned_total_rad: float = 0.0
    walked_total_m: float = 0.0
    # the current episode (from entering EMERGENCY_STOP until F2)
    turned_rad: float = 0.0
    walked_m: float = 0.0
    walk_started_s: float | None = None
    out_of_order_since_s: float | None = None
    last_t_s: float | None = None
    last_cmd: tuple[float, float] = (0.0, 0.0)
    last_state: State = State.IDLE
    sidestep: _Sidestep | None = None
    sidestep_uses: int = 0

    def new_episode(self) -> None:
        self.turned_rad, self.walked_m = 0.0, 0.0
        self.walk_started_s = self.out_of_order_since_s = None
        self.sidestep = None  # a turn-walk-turn belongs to the episode it was planned in

    def note(self, situation: Situation) -> None:
        if not self.tried or self.tried[-1] != situation.value:
            self.tried.append(situation.value)


@dataclass(frozen=True)
class _Memory:
    state: State = State.IDLE
    entered_s: float = 0.0
    sigma_sign: float = 1.0
    flips: int = 0
    resume: State = State.F2
    turn_sign: float = 1.0
    phi_target: float | None = None
    settle_q: tuple[tuple[float, float, float], ...] = ()  # poses measured in SETTLE so far
    fine_plan: fa.Plan | None = None
    fine_attempts: int = 0
    track_plan: pt.Plan | None = None
    track_plans: int = 0  # paths planned for this goal
    track_last_plan_s: float = -np.inf
    track_note: str = ""  # why the tracking fell back, said in the next decision's reason


def mean_pose(poses: tuple[tuple[float, float, float], ...]) -> tuple[float, float, float]:
    """Mean position and circular mean heading of a non-empty set of poses."""
    a = np.asarray(poses, dtype=float)
    return (float(a[:, 0].mean()), float(a[:, 1].mean()), float(np.angle(np.exp(1j * a[:, 2]).mean())))


def predict_pose(
    q: tuple[float, float, float], commands: list[tuple[float, float, float]], t0: float, t1: float
) -> tuple[float, float, float]:
    """Dead reckoning (eq. 11) of ``q`` over [t0, t1] under piecewise-constant commands (t_s, forward, turn).

    ``commands`` is sorted by time; each holds from its time to the next one's. Exact arcs per piece.
    """
    x, y, th = (float(v) for v in q)
    for i, (tc, v, w) in enumerate(commands):
        t_end = commands[i + 1][0] if i + 1 < len(commands) else t1
        a, b = max(tc, t0), min(t_end, t1)
        if b <= a:
            continue
        dt = b - a
        if abs(w * dt) < 1e-9:
            x, y = x - np.sin(th + 0.5 * w * dt) * v * dt, y + np.cos(th + 0.5 * w * dt) * v * dt
        else:
            r = v / w
            x, y = x + r * (np.cos(th + w * dt) - np.cos(th)), y + r * (np.sin(th + w * dt) - np.sin(th))
        th += w * dt
    return (float(x), float(y), float(th))


def fov_margin_rad(nav: NavigationFunction, q: np.ndarray) -> float | None:
    """How far (rad) the outermost beacon is inside the field-of-view limits of φ; None if φ has no such limits."""
    zmax, zmin, landmark = (getattr(nav, a, None) for a in ("zeta_max", "zeta_min", "landmark"))
    if zmax is None or zmin is None or landmark is None:
        return None
    z = camera_map(q[0], landmark)
    return float(min(zmax - z[0], z[2] - zmin))


class Supervisor:
    """Wraps a navigation function, a σ and the §IV-B controller; ``step`` maps observations to decisions."""

    def __init__(self, nav: NavigationFunction | None, sigma: Sigma | None, params: SupervisorParams) -> None:
        self.params = params
        self.nav = nav
        self.sigma = sigma
        self.planner: Planner | None = None
        self.query: PathQuery | None = None  # the question to the planner not answered yet (see PathQuery)
        self._answer: tuple[int, np.ndarray | None] | None = None
        self._queries = 0
        self._paths_wait_until: float | None = None  # standing on F2 for the goal's paths until then
        self._m = _Memory()
        self._sent: list[tuple[float, float, float]] = []  # (t_s, forward m/s, turn rad/s) actually commanded
        self._qf: tuple[float, float, float] | None = None  # filtered pose at frame time _qf_t
        self._qf_t = 0.0
        self._seen_t: float | None = None  # when the last frame with the landmark was used (refusal_hold_s)
        self._search = _Search()

    @property
    def state(self) -> State:
        return self._m.state

    def set_goal(
        self, nav: NavigationFunction, sigma: Sigma, t_s: float, planner: Planner | None = None,
        paths_coming: bool = False,
    ) -> None:
        """A new goal: the navigation function and σ built for it; start on f̄₂ (§IV-A.4). ``planner``: the
        short controller's paths (q → poses (N, 3) to the goal, or None), tracked from where Q is entered.
        ``paths_coming`` (without a planner): they are being built — stand on F2 rather than walk the paper's
        controller away from the shortest path, until :meth:`set_planner` or ``track_build_timeout_s``."""
        self.nav, self.sigma, self.planner = nav, sigma, planner
        self._m = _Memory(state=State.F2, entered_s=t_s, sigma_sign=0.0)
        self.query, self._answer = None, None
        coming = paths_coming and planner is None
        self._paths_wait_until = t_s + self.params.track_build_timeout_s if coming else None
        self._qf = None
        self._seen_t = None
        self._search = _Search()

    def set_planner(self, planner: Planner | None) -> None:
        """Paths to the current goal became available (or there are none): tracked from the next F2 step on."""
        self.planner = planner
        self.query, self._answer = None, None
        self._paths_wait_until = None

    def answer(self, ident: int, path: np.ndarray | None) -> bool:
        """The planner's answer to the question ``ident`` (:attr:`query`): used at the next step. An answer to a
        question given up or replaced (left F2, timed out, a new goal) is dropped: returns False."""
        if self.query is None or self.query.ident != ident:
            return False
        self._answer = (ident, path)
        return True

    def clear_goal(self) -> None:
        self._m = _Memory()
        self.query, self._answer = None, None
        self._search = _Search()

    def search_report(self) -> SearchReport:
        """What the search has seen and done since the goal (see :class:`SearchReport`)."""
        s = self._search
        return SearchReport(
            never_seen=tuple(i + 1 for i, seen in enumerate(s.seen_ever) if not seen),
            search_s=s.search_s,
            tried=tuple(s.tried),
            failure=s.failure,
            turned_rad=s.turned_total_rad,
            walked_m=s.walked_total_m,
        )

    def view_geometry(self) -> ViewGeometry | None:
        """Q's image-space limits for the search, from the navigation function (None if it has none)."""
        nav = self.nav
        zmax, zmin, zd, landmark = (getattr(nav, a, None) for a in ("zeta_max", "zeta_min", "zeta_d", "landmark"))
        if zmax is None or zmin is None or zd is None or landmark is None:
            return None
        return ViewGeometry(float(zmax), float(zmin), float(zd), landmark, self.params.search_margin_rad)

    def sent(self, t_s: float, forward_mps: float, turn_radps: float) -> None:
        """Record the command actually sent at ``t_s`` (after gait quantisation), for latency compensation.

        Keeps the last two seconds (far more than any usable latency).
        """
        self._sent.append((float(t_s), float(forward_mps), float(turn_radps)))
        while len(self._sent) > 1 and self._sent[1][0] < t_s - 2.0:
            self._sent.pop(0)

    def filtered(self, obs: Observation) -> tuple[float, float, float] | None:
        """The pose filter's estimate at the observation's frame time (obs.q itself when the filter is off).

        Restarts from the measurement at the first frame, after a gap of ``pose_filter_max_gap_s`` and after a
        new goal; a frame seen twice is not counted twice.
        """
        p = self.params
        if obs.q is None or obs.frame_t_s is None or p.pose_filter_gain >= 1:
            return obs.q
        meas = tuple(float(v) for v in obs.q)
        t = obs.frame_t_s
        if self._qf is None or t - self._qf_t > p.pose_filter_max_gap_s or t < self._qf_t:
            self._qf, self._qf_t = meas, t  # type: ignore[assignment]
            return self._qf
        if t == self._qf_t:
            return self._qf
        lag = p.actuation_lag_s
        prior = predict_pose(self._qf, self._sent, self._qf_t - lag, t - lag) if self._sent else self._qf
        k = p.pose_filter_gain
        dth = float(np.angle(np.exp(1j * (meas[2] - prior[2]))))
        self._qf = (prior[0] + k * (meas[0] - prior[0]), prior[1] + k * (meas[1] - prior[1]), prior[2] + k * dth)
        self._qf_t = t
        return self._qf

    def predicted(self, obs: Observation) -> tuple[float, float, float] | None:
        """The pose control should act on: the filtered pose advanced by the commands not yet visible in it."""
        base = self.filtered(obs)
        lag = self.params.actuation_lag_s
        if base is None or obs.frame_t_s is None or lag <= 0 or not self._sent:
            return base
        return predict_pose(base, self._sent, obs.frame_t_s - lag, obs.t_s)

    def _near_goal(self, q: np.ndarray, scale: float = 1.0) -> bool:
        p = self.params
        return self._within(q, scale * p.goal_position_tol_m, scale * p.goal_heading_tol_rad)

    def _within(self, q: np.ndarray, radius_m: float, heading_rad: float) -> bool:
        goal = self.nav.goal  # type: ignore[union-attr]
        return bool(
            np.hypot(q[0] - goal[0], q[1] - goal[1]) <= radius_m
            and abs(np.angle(np.exp(1j * (q[2] - goal[2])))) <= heading_rad
        )

    def _fine_verdict(self, mean: np.ndarray, t: float) -> Decision | None:
        """After standing: DONE inside the fine tolerances; else a new fine plan (bounded); else the goal
        tolerances decide; None → resume the approach on f₁."""
        p, m = self.params, self._m
        fine = p.fine
        if self._within(mean, fine.position_tol_m, fine.heading_tol_rad):
            self._go(State.DONE, t, fine_attempts=0)
            return self._stop(State.DONE, "settled inside the fine approach's tolerances")
        if m.fine_attempts < fine.attempts and self._within(mean, 2.5 * fine.radius_m, 2 * fine.max_heading_rad):
            goal = tuple(float(v) for v in self.nav.goal)  # type: ignore[union-attr]
            view = self.view_geometry()
            window: tuple[float, float] = (-np.inf, np.inf)
            if view is not None:  # tilts from θ* that keep the beacons in Q both where it stands and at the goal
                view = replace(view, margin_rad=max(view.margin_rad, 0.05))
                los, his = [], []
                for x, y in ((float(mean[0]), float(mean[1])), (goal[0], goal[1])):
                    z = camera_map(np.asarray((x, y, goal[2])), view.landmark)
                    lo, hi = heading_window((float(z[0]), float(z[1]), float(z[2])), view)
                    los.append(lo)
                    his.append(hi)
                window = (max(los), min(his))
            plan = fa.plan((float(mean[0]), float(mean[1]), float(mean[2])), goal, fine, window)  # type: ignore[arg-type]
            self._go(State.FINE, t, fine_plan=plan, fine_attempts=m.fine_attempts + 1)
            return self._stop(State.FINE, f"fine approach {m.fine_attempts + 1}: planned from the mean pose")
        if self._near_goal(mean):
            self._go(State.DONE, t, fine_attempts=0)
            return self._stop(State.DONE, "settled inside the goal neighbourhood (fine approach exhausted)")
        self._m = replace(self._m, fine_attempts=0)
        return None

    def _go(self, state: State, t_s: float, **kw: object) -> None:
        self._m = replace(self._m, state=state, entered_s=t_s, **kw)  # type: ignore[arg-type]
        self.query, self._answer = None, None  # a path asked for from F2 is moot elsewhere

    @staticmethod
    def _stop(state: State, reason: str, **kw: Unpack[_Telemetry]) -> Decision:
        return Decision(state, True, 0.0, 0.0, reason, **kw)

    def _fail(self, why: str, situation: Situation) -> Decision:
        self._search.failure = why
        self._go(State.FAILED, self._search.last_t_s or 0.0)
        return Decision(State.FAILED, True, 0.0, 0.0, f"search failed: {why}", situation=situation)

    def _search_move(self, diag: Diagnosis, obs: Observation, view: ViewGeometry) -> Decision:
        """The move for a diagnosis: rotate, sweep, walk towards or away, or stop; FAILED past a bound."""
        p, m, s, t = self.params, self._m, self._search, obs.t_s
        if s.sidestep is not None:
            return self._sidestep_move(t)
        sit = diag.situation
        if sit == Situation.IN_VIEW and diag.turn_sign == 0.0:
            # centred and still no usable pose: rotation cannot help; a wide image means near (back away), a
            # narrow one far or oblique (walk in) — the recovery walks below, with their bounds
            seen = self._seen(obs)
            span = float(seen[0] - seen[2]) if seen[0] is not None and seen[2] is not None else 0.0
            close = span > 0.5 * view.width and p.allow_reverse
            sit = Situation.TOO_CLOSE if close else Situation.TOO_FAR
            diag = Diagnosis(sit, 0.0, f"{diag.detail}; no usable pose with the image centred")
        s.note(sit)
        if sit != Situation.OUT_OF_ORDER:
            s.out_of_order_since_s = None
        if sit not in WALKS:
            s.walk_started_s = None
        if sit == Situation.OUT_OF_ORDER:
            if s.out_of_order_since_s is None:
                s.out_of_order_since_s = t
            if t - s.out_of_order_since_s >= p.out_of_order_timeout_s:
                return self._fail(
                    f"{diag.detail} for {p.out_of_order_timeout_s:g} s: the landmark is seen from behind", sit
                )
            if m.state != State.EMERGENCY_STOP:
                self._go(State.EMERGENCY_STOP, t)
            return Decision(State.EMERGENCY_STOP, True, 0.0, 0.0, f"{sit.value}: {diag.detail}", situation=sit)
        if sit in ROTATIONS or sit == Situation.IN_VIEW:
            if s.turned_rad >= p.search_max_turn_rad:
                never = [i + 1 for i, seen in enumerate(s.seen_ever) if not seen]
                what = "no beacon seen" if len(never) == 3 else f"beacon(s) {never} never seen"
                return self._fail(
                    f"{what} in {s.turned_rad:.2f} rad of rotation (last: {sit.value}, {diag.detail})", sit
                )
            sign = diag.turn_sign
            rate = p.sweep_turn_radps if sit == Situation.NOTHING_SEEN else p.emergency_turn_radps
            if m.state != State.EMERGENCY_ROTATE:
                self._go(State.EMERGENCY_ROTATE, t, turn_sign=sign)
            else:
                self._m = replace(m, turn_sign=sign)
            return Decision(
                State.EMERGENCY_ROTATE, False, 0.0, float(sign * rate), f"{sit.value}: {diag.detail}", situation=sit
            )
        # a walk: TOO_FAR (forwards, towards the goal) or TOO_CLOSE (backwards, away from the landmark)
        backwards = sit == Situation.TOO_CLOSE
        if backwards and not p.allow_reverse:
            return self._fail(f"{diag.detail}: backing away needs reverse gaits ([gait] allow_reverse)", sit)
        if s.walk_started_s is None:
            s.walk_started_s = t
        if s.walked_m >= p.recover_max_distance_m or t - s.walk_started_s >= p.recover_timeout_s:
            return self._fail(
                f"{sit.value}: walked {s.walked_m:.2f} m in {t - s.walk_started_s:.1f} s without entering Q "
                f"(bounds {p.recover_max_distance_m:g} m, {p.recover_timeout_s:g} s; {diag.detail})",
                sit,
            )
        goal = self.nav.goal if self.nav is not None else None
        target = None if goal is None else (float(goal[0]), float(goal[1]))
        pose = obs.q if obs.visible else self._rough_pose(obs, view)
        if not backwards and pose is not None and target is not None and s.sidestep_uses < p.sidestep_max_uses:
            x, y, th = (float(v) for v in pose)
            need = float(np.angle(np.exp(1j * (np.arctan2(target[1] - y, target[0] - x) - th - np.pi / 2))))
            lo, hi = heading_window(self._seen(obs), view)
            if need < lo - p.sidestep_trigger_rad or need > hi + p.sidestep_trigger_rad:
                dist = float(np.hypot(target[0] - x, target[1] - y))
                walk = min(p.sidestep_max_m, max(0.3, 0.6 * dist))
                heading = th + need
                ex, ey = x - np.sin(heading) * walk, y + np.cos(heading) * walk
                centre = view.landmark.beacons.mean(axis=0)
                back = float(np.arctan2(centre[1] - ey, centre[0] - ex) - np.pi / 2)
                s.sidestep = _Sidestep((x, y, th), (x, y, th), heading, walk, back)
                s.sidestep_uses += 1
                s.note(Situation.TOO_FAR)
                if m.state != State.RECOVER:
                    self._go(State.RECOVER, t)
                return self._sidestep_move(t)
        turn = walk_turn(self._seen(obs), view, pose, target, backwards)
        turn = float(np.clip(turn, -p.recover_turn_radps, p.recover_turn_radps))
        forward = -p.recover_speed_mps if backwards else p.recover_speed_mps
        if m.state != State.RECOVER:
            self._go(State.RECOVER, t)
        return Decision(State.RECOVER, False, forward, turn, f"{sit.value}: {diag.detail}", situation=sit)

    def _track(self, q: np.ndarray, obs: Observation, tele: _Telemetry) -> Decision | None:
        """The short controller: plan a path on F2 (when a planner is set), follow it on TRACK; None → the
        paper's controller decides this step (no planner, no path from here, or the tracking fell back).

        The checks use the *measured bearings* (precise: ~0.05°) rather than the pose (at a few metres its
        estimate scatters by centimetres and degrees): the steering is clamped to the rotations that keep every
        beacon inside Q's limits, and a command is sent only if the bearings predicted ``track_horizon_s``
        ahead (measured + the change the motion makes at the estimated pose) stay inside Q."""
        t = obs.t_s
        p, m = self.params, self._m
        qc = (float(q[0, 0]), float(q[0, 1]), float(q[0, 2]))
        # standing for the planner is for a robot well inside Q: at its edge (the estimate flickering across
        # it, a start at the range barrier) f̂₂ walks inwards first — standing there, every frame judged outside
        # Q was an emergency stop that also dropped the question (a pixel-level run stood 10 s, 129 stops)
        room = self._edge_room(q) if m.state == State.F2 else None
        at_edge = room is not None and room < p.edge_guard_rad
        if self.planner is None and self._paths_wait_until is not None and m.state == State.F2:
            if t <= self._paths_wait_until:
                if at_edge:
                    return None
                return Decision(State.F2, True, 0.0, 0.0, "waiting for the paths to the goal: standing", **tele)
            self._paths_wait_until = None  # a build that never ends: the paper's controller takes the goal
            self._m = m = replace(m, track_note=f"no paths to the goal in {p.track_build_timeout_s:g} s")
        if at_edge and self.query is not None:
            self.query, self._answer = None, None  # asked again once inside
        if (
            self.planner is not None
            and not at_edge
            and m.state == State.F2
            and m.track_plans < p.track_max_plans
            and t - m.track_last_plan_s >= p.track_replan_s
        ):
            asked, answer = self.query, self._answer
            if asked is None:  # ask, and stand: the path starts where the robot stands when it comes
                self._queries += 1
                self.query = PathQuery(self._queries, qc, t)
                return Decision(State.F2, True, 0.0, 0.0, "asked for the path from here: standing", **tele)
            if answer is None and t - asked.t_s <= p.track_query_timeout_s:
                return Decision(State.F2, True, 0.0, 0.0, "waiting for the path from here", **tele)
            path = answer[1] if answer is not None else None  # given up after track_query_timeout_s: f̂₂
            self.query, self._answer = None, None
            # a query that found no path (from outside the planner's shrunk Q, at its edge, where a fallback
            # leaves the robot) does not use up the goal's plans: f̂₂ walks inwards and the next query, after
            # track_replan_s, usually finds one
            plans = m.track_plans + (path is not None)
            self._m = m = replace(m, track_plans=plans, track_last_plan_s=t)
            if answer is None:
                self._m = m = replace(m, track_note=f"no answer to the path query in {p.track_query_timeout_s:g} s")
            plan = pt.plan(path, p.track) if path is not None and len(path) >= 2 else None
            if plan is not None and 0 < len(plan.segments) <= p.track_max_segments:
                self._go(State.TRACK, t, track_plan=plan)
                m = self._m
        if m.state != State.TRACK or m.track_plan is None:
            return None
        view = self.view_geometry()
        seen = self._seen(obs)
        measured = None if view is None or any(z is None for z in seen) else np.asarray(seen, dtype=float)
        limits = None
        if measured is not None and view is not None:
            limits = heading_window((measured[0], measured[1], measured[2]), replace(view, margin_rad=0.0))
        plan, v, w, status, why = pt.command(m.track_plan, qc, t, p.track, limits)
        if status is pt.Status.DONE:
            self._go(State.F1, t, track_plan=None)  # the path's end: f₁ and the fine approach finish
            return None
        if status is pt.Status.TRACKING:
            here = None  # the camera map at the estimated pose: once for the steering and the check
            if measured is not None and view is not None:
                here = camera_map(np.asarray(qc), view.landmark)
                w = self._keep_in_view(qc, here, measured, view, v, w)
            ahead = predict_pose(qc, [(0.0, v, w)], 0.0, p.track_horizon_s)
            if here is not None and measured is not None and view is not None:
                change = camera_map(np.asarray(ahead), view.landmark) - here
                inside = bool(self.nav.inside_image(measured + change)[0])  # type: ignore[union-attr]
            else:
                inside = bool(self.nav.inside(np.asarray(ahead)[None, :])[0])  # type: ignore[union-attr]
            if inside:
                self._m = replace(m, track_plan=plan)
                return Decision(State.TRACK, False, v, w, why, **tele)
            why = f"the bearings {p.track_horizon_s:g} s ahead would leave Q"
        self._go(State.F2, t, track_plan=None, sigma_sign=0.0, flips=0)  # the certificate: f̂₂ takes over
        self._m = replace(self._m, track_last_plan_s=t, track_note=why)
        return None

    def _edge_room(self, q: np.ndarray) -> float | None:
        """How far (rad) the pose ``q`` (1, 3) is inside Q's image-space limits: the outermost beacons from the
        field-of-view limits, and half of ζ₁ − ζ₃ above the range barrier (the planner's convention for its
        margin, ``control.goal.path_field``); None for a navigation function without such limits."""
        view = self.view_geometry()
        if view is None:
            return None
        z = camera_map(q[0], view.landmark)
        return float(min(view.zeta_max - z[0], z[2] - view.zeta_min, 2.0 * (z[0] - z[2] - view.zeta_d)))

    def _keep_in_view(self, qc: tuple[float, float, float], here: np.ndarray, measured: np.ndarray,
                      view: ViewGeometry, v: float, w: float) -> float:
        """The walk's turn rate, changed as little as needed so that the bearings predicted ``track_horizon_s``
        ahead stay ``track_view_margin_rad`` inside Q's field-of-view limits: the walk's own motion sweeps the
        bearings (a beacon beside the path drifts towards the image's edge), and turning while walking keeps
        it in (a rotation by Δ moves every bearing to ζ − Δ) where stopping would hand the robot to f̂₂. Only
        within the tracker's turn rate; what cannot be kept in is left to the check that follows. ``here``: the
        camera map at ``qc`` (the caller's, shared with that check)."""
        p = self.params
        if v == 0.0:
            return w
        h = p.track_horizon_s
        change = camera_map(np.asarray(predict_pose(qc, [(0.0, v, 0.0)], 0.0, h)), view.landmark) - here
        zeta = np.asarray(measured, dtype=float) + np.asarray(change, dtype=float).reshape(3)
        lo, hi = heading_window((float(zeta[0]), float(zeta[1]), float(zeta[2])),
                                replace(view, margin_rad=p.track_view_margin_rad))  # fmt: skip
        cap = p.track.turn_radps
        w_lo, w_hi = max(lo / h, -cap), min(hi / h, cap)
        return w if w_lo > w_hi else float(np.clip(w, w_lo, w_hi))

    def _rough_pose(self, obs: Observation, view: ViewGeometry) -> tuple[float, float, float] | None:
        """A pose from the per-beacon bearings when vision gave no pose (e.g. MERGED: seen so obliquely that the
        blobs touch): the inverse camera map (eqs. 3–7) of the three seen bearings, for planning a recovery
        only, never for control. None unless all three are seen in order and the map inverts."""
        z = self._seen(obs)
        if any(v is None for v in z) or not z[0] > z[1] > z[2]:  # type: ignore[operator]
            return None
        try:
            q = inverse_camera_map(np.asarray(z, dtype=float), view.landmark)
        except ControlError:
            return None
        return (float(q[0]), float(q[1]), float(q[2])) if np.isfinite(q).all() else None

    def _sidestep_move(self, t: float) -> Decision:
        """The turn-walk-turn (see ``sidestep_*``): on dead reckoning alone, bounded by ``sidestep_max_m``."""
        p, s = self.params, self._search
        b = s.sidestep
        assert b is not None
        if self._m.state != State.RECOVER:
            self._go(State.RECOVER, t)

        def turn_to(heading: float) -> tuple[float, float]:
            err = float(np.angle(np.exp(1j * (heading - b.q[2]))))
            return err, float(np.clip(2.0 * err, -p.recover_turn_radps, p.recover_turn_radps))

        if b.phase == "turn":
            err, w = turn_to(b.heading)
            if abs(err) > 0.03:
                return Decision(State.RECOVER, False, 0.0, w, "SIDESTEP: turning to face the goal",
                                situation=Situation.TOO_FAR)  # fmt: skip
            b.phase = "walk"
        if b.phase == "walk":
            if float(np.hypot(b.q[0] - b.q0[0], b.q[1] - b.q0[1])) < b.distance_m:
                _, w = turn_to(b.heading)
                return Decision(State.RECOVER, False, p.recover_speed_mps, w,
                                f"SIDESTEP: walking {b.distance_m:.2f} m towards the goal by dead reckoning",
                                situation=Situation.TOO_FAR)  # fmt: skip
            b.phase = "back"
        err, w = turn_to(b.back_heading)
        if abs(err) > 0.05:
            return Decision(State.RECOVER, False, 0.0, w, "SIDESTEP: turning back towards the landmark",
                            situation=Situation.TOO_FAR)  # fmt: skip
        s.sidestep = None  # done: the search goes on from what the camera sees now
        return Decision(State.RECOVER, True, 0.0, 0.0, "SIDESTEP: done", situation=Situation.TOO_FAR)

    def step(self, obs: Observation) -> Decision:
        """One decision for one observation (see the module docstring)."""
        s = self._search
        t = obs.t_s
        if s.last_t_s is not None and s.last_state in SEARCHING:
            dt = min(max(t - s.last_t_s, 0.0), 0.5)  # a long gap is not time spent moving
            s.search_s += dt
            s.turned_rad += abs(s.last_cmd[1]) * dt
            s.turned_total_rad += abs(s.last_cmd[1]) * dt
            s.walked_m += abs(s.last_cmd[0]) * dt
            s.walked_total_m += abs(s.last_cmd[0]) * dt
            if s.sidestep is not None:  # dead reckoning (eq. 11) over the last command
                s.sidestep.q = predict_pose(s.sidestep.q, [(0.0, *s.last_cmd)], 0.0, dt)
        if obs.fresh:
            for i, z in enumerate(self._seen(obs)):
                if z is not None:
                    s.seen_ever[i] = True
        d = self._step(obs)
        s.last_t_s, s.last_cmd, s.last_state = t, (d.forward_mps, d.turn_radps), d.state
        return d

    def _refusal_held(self, m: _Memory, t: float) -> bool:
        """A refused frame to hold through (see ``refusal_hold_s``): the last accepted one at most that long ago,
        while servoing (not searching: the search has its own reading of what is seen)."""
        hold = self.params.refusal_hold_s
        state = m.resume if m.state == State.HOLD else m.state
        return (hold > 0 and self._seen_t is not None and t - self._seen_t <= hold
                and state in (*MOVING, State.TRACK, State.FINE, State.SETTLE))  # fmt: skip

    def _seen(self, obs: Observation) -> tuple[float | None, float | None, float | None]:
        """Per-beacon bearings of the observation: ``seen``, else those the measured pose implies."""
        if obs.seen is not None:
            return seen_bearings(obs.seen)
        if obs.q is not None and obs.visible:
            landmark = getattr(self.nav, "landmark", None)
            if landmark is not None:
                z = camera_map(np.asarray(obs.q, dtype=float), landmark)
                return (float(z[0]), float(z[1]), float(z[2]))
        return (None, None, None)

    def _step(self, obs: Observation) -> Decision:
        p = self.params
        m = self._m
        t = obs.t_s
        if m.state == State.IDLE or self.nav is None or self.sigma is None:
            return self._stop(State.IDLE, "no goal")
        if m.state == State.DONE:
            return self._stop(State.DONE, "inside the goal neighbourhood")
        if m.state == State.FAILED:
            return self._stop(State.FAILED, f"search failed: {self._search.failure}")

        # -- inputs missing or stale: hold still, remember where we were
        if not obs.fresh:
            if m.state != State.HOLD:
                self._go(State.HOLD, t, resume=m.state)
            return self._stop(State.HOLD, "no fresh pose estimate")
        if obs.visible and obs.q is not None:
            self._seen_t = t
        elif self._refusal_held(m, t):
            if m.state != State.HOLD:
                self._go(State.HOLD, t, resume=m.state)
            return self._stop(State.HOLD, "the vision refused this frame: holding")
        if m.state == State.HOLD:
            self._go(m.resume, t)
            m = self._m

        # -- landmark lost, or seen from outside Q (e.g. a beacon past the field-of-view limit of φ, or beyond the
        #    range barrier): stop, then search or recover by what the bearings show (control.search)
        usable = obs.visible and obs.q is not None
        if usable:
            q = np.asarray(obs.q, dtype=float)[None, :]
            phi_a, grad, inside = self.nav.evaluate(q)
            usable = bool(inside[0])
        view = self.view_geometry()
        diag: Diagnosis | None = None
        if usable and m.state == State.RECOVER and view is not None:
            diag = diagnose(self._seen(obs), view, m.turn_sign)
            usable = diag.situation not in WALKS  # a walk goes on until Q is entered with the margin to spare
        if not usable:
            why = "landmark not visible" if not obs.visible or obs.q is None else "pose outside the visibility set Q"
            if m.state not in SEARCHING:
                turn = m.turn_sign
                if obs.mean_bearing_rad is not None and np.isfinite(obs.mean_bearing_rad):
                    turn = 1.0 if obs.mean_bearing_rad >= np.pi / 2 else -1.0  # beacons last seen left → turn left
                self._go(State.EMERGENCY_STOP, t, turn_sign=turn)
                self._search.new_episode()
                return self._stop(State.EMERGENCY_STOP, why)
            if m.state == State.EMERGENCY_STOP and t - m.entered_s < p.emergency_stop_s:
                return self._stop(State.EMERGENCY_STOP, why)
            if diag is None:
                if view is None:  # a navigation function without image-space limits: the paper's rotation
                    if m.state != State.EMERGENCY_ROTATE:
                        self._go(State.EMERGENCY_ROTATE, t)
                    return Decision(
                        State.EMERGENCY_ROTATE, False, 0.0, float(m.turn_sign * p.emergency_turn_radps),
                        f"searching: {why}",
                    )
                diag = diagnose(self._seen(obs), view, m.turn_sign)
            return self._search_move(diag, obs, view)  # type: ignore[arg-type]
        if m.state in SEARCHING:
            self._go(State.F2, t, sigma_sign=0.0, flips=0)
            self._search.sidestep = None  # Q entered: whatever was left of a turn-walk-turn is moot
            m = self._m

        # -- settling before DONE: stand still and watch the *measured* pose (no prediction: nothing is moving)
        if m.state == State.SETTLE:
            self.filtered(obs)  # keep the filter current while standing
            samples = (*m.settle_q, (float(q[0, 0]), float(q[0, 1]), float(q[0, 2])))
            mean = np.asarray(mean_pose(samples))
            phi_now = float(phi_a[0])
            fine = p.fine
            if t - m.entered_s >= p.settle_dwell_s:
                if fine.enabled:
                    verdict = self._fine_verdict(mean, t)
                    if verdict is not None:
                        return verdict
                elif self._near_goal(mean):
                    self._go(State.DONE, t)
                    return self._stop(State.DONE, "settled inside the goal neighbourhood", phi=phi_now)
                if self._m.state == State.SETTLE:
                    self._go(State.F1, t)  # stood still outside the tolerances: resume the approach
                m = self._m
            elif fine.enabled and len(samples) >= p.settle_min_samples and not self._within(
                mean, 2.5 * fine.radius_m, 2 * fine.max_heading_rad
            ):
                self._go(State.F1, t)  # clearly coasted out of the fine approach's reach: resume
                m = self._m
            elif not fine.enabled and len(samples) >= p.settle_min_samples and not self._near_goal(
                mean, p.settle_exit_scale
            ):
                self._go(State.F1, t)  # clearly coasted out: resume the approach at once
                m = self._m
            else:
                self._m = replace(m, settle_q=samples)
                return self._stop(State.SETTLE, "settling: standing still, averaging the estimates", phi=phi_now)

        # -- control acts on the pose predicted past the latency (if it is inside Q; else on the measured one)
        qp = self.predicted(obs)
        if qp is not None and qp != obs.q:
            q_pred = np.asarray(qp, dtype=float)[None, :]
            phi_p, grad_p, inside_p = self.nav.evaluate(q_pred)
            if inside_p[0]:
                q, phi_a, grad = q_pred, phi_p, grad_p

        fine_plan = m.fine_plan
        if m.state == State.FINE and fine_plan is not None:
            qf = (float(q[0, 0]), float(q[0, 1]), float(q[0, 2]))
            if not self._within(np.asarray(qf), 3 * p.fine.radius_m, 2 * p.fine.max_heading_rad):
                self._go(State.F1, t, fine_plan=None)  # carried away (slip, a bad estimate): the approach again
                m = self._m
            else:
                plan, forward, turn = fa.command(fine_plan, qf, p.fine, p.experimental.speeds_mps[0])
                if plan.phase == fa.Phase.DONE:
                    self._go(State.SETTLE, t, settle_q=(), fine_plan=None)
                    return self._stop(State.SETTLE, "fine approach done: standing to judge", phi=float(phi_a[0]))
                self._m = replace(m, fine_plan=plan)
                return Decision(State.FINE, False, forward, turn, f"fine approach: {plan.phase.value}",
                                phi=float(phi_a[0]))  # fmt: skip

        phi = float(phi_a[0])
        g = grad
        th = q[:, 2]
        xi = float(xi_parts(g[:, 0], g[:, 1], g[:, 2], th)[0])
        sig = float(self.sigma(q, g)[0])
        tele: _Telemetry = {"phi": phi, "xi": xi, "sigma": sig}

        if p.fine.enabled and m.state in (*MOVING, State.TRACK) and self._within(
            q[0], p.fine.radius_m, p.fine.max_heading_rad
        ):
            self._go(State.SETTLE, t, settle_q=())
            return self._stop(State.SETTLE, "within reach of the fine approach: standing to average", **tele)
        if phi < p.epsilon or self._near_goal(q[0]):
            if p.settle_dwell_s > 0:
                self._go(State.SETTLE, t, settle_q=())
                return self._stop(State.SETTLE, "reached the goal neighbourhood: stopping to settle", **tele)
            self._go(State.DONE, t)
            return self._stop(State.DONE, "reached the goal neighbourhood", **tele)

        tracked = self._track(q, obs, tele)
        if tracked is not None:
            return tracked
        m = self._m

        if m.state == State.F2:
            if m.sigma_sign == 0.0:  # phase entry: fix the direction and the level to hold (at most φ*)
                target = min(phi, p.experimental.phi_target)
                self._go(State.F2, t, sigma_sign=1.0 if sig >= 0 else -1.0, flips=0, phi_target=target)
                m = self._m
            flips = m.flips + 1 if np.sign(sig) == -m.sigma_sign else 0
            if flips >= p.flip_confirm:
                self._go(State.F1, t, flips=0)
                m = self._m
            else:
                self._m = replace(m, flips=flips)
                m = self._m
        elif m.state == State.F1 and xi <= p.gamma and t - m.entered_s >= p.min_dwell_f1_s:
            self._go(State.F2, t, sigma_sign=0.0, flips=0)
            return self._step(obs)

        margin = fov_margin_rad(self.nav, q)
        near_edge = margin is not None and margin < p.edge_slow_rad
        slow = phi < p.slow_below_phi or near_edge
        speed = p.experimental.speeds_mps[0] if slow else p.experimental.speeds_mps[-1]
        max_turn = min(p.experimental.max_turn_radps, p.edge_turn_radps) if near_edge else p.experimental.max_turn_radps
        if m.state == State.F2:
            ex = p.experimental
            target = ex.phi_target if m.phi_target is None else m.phi_target
            if margin is not None and margin < p.edge_guard_rad:
                target = min(target, p.edge_guard_factor * phi)
            u = regulated_f2_inputs(g, th, phi_a, np.array([m.sigma_sign]), replace(ex, phi_target=target))
            reason = "f̂₂: across the level set (eq. 63)"
        else:
            b1g = -np.sin(th) * g[:, 0] + np.cos(th) * g[:, 1]
            u = np.stack([-b1g, -g[:, 2]], axis=-1)  # u₁ = −B†∇φ (eq. 40)
            reason = "f₁: down the gradient (eq. 40)"
        if m.state == State.F2 and float(np.abs(u).max()) < 1e-12:
            # on W^c itself f̄₂ = 0: leave it with the constant input u₃ (eq. 39, strategy step 1)
            a1, a2 = p.escape_input
            return Decision(State.F2, False, float(a1), float(a2), "u₃: escaping the center manifold", **tele)
        cmd = discrete_speed_scaling(u, speed, max_turn)[0]
        if not np.isfinite(cmd).all():
            return self._stop(m.state, "controller produced a non-finite command", **tele)
        if m.track_note:
            reason = f"{reason}; the path tracking fell back: {m.track_note}"
            self._m = replace(self._m, track_note="")
        return Decision(m.state, False, float(cmd[0]), float(cmd[1]), reason, **tele)
