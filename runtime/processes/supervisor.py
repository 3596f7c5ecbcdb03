"""The supervisor process: pose estimates → the §IV-A.4 state machine with the §IV-B controller → gait commands.

Inputs: ``pose/estimate`` (the control input), ``vision/bearings`` (the bearings ζ* of a goal snapshot and
the side on which the beacons were last seen), ``drive/status`` (logged). Outputs: ``control/state``
(ControllerState: mode, φ, ξ, σ, u, goal, switches) and ``drive/command`` (GaitCommand: discrete gait level,
turn rate, stop flag, with the capture stamp of the frame behind the pose, for latency tracing). Goals come
through the queryable ``control/goal`` as a world pose or as a snapshot of the bearings seen now.

The pure parts (configuration → :class:`~control.supervisor.SupervisorParams`, goal planning, message →
:class:`~control.supervisor.Observation`, :class:`~control.supervisor.Decision` → GaitCommand) are
functions here and :class:`SupervisorCore` holds the state; :func:`main` is the thin zenoh loop around them.

Rate: the core is stepped on every new pose and, when none arrives, after 1.5 ``[supervisor] rate_hz``
periods with what it has — so a stale or invalid pose produces stop commands (HOLD) well inside the driver's
deadman, and the deadman covers a dead supervisor. Safety chain: vision stale → pose invalid → supervisor holds
(stop) → driver deadman (STOP on the bus).
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from control.camera_map import Landmark
from control.errors import ControlError
from control.fine_approach import FineParams
from control.hybrid import ExperimentalParams
from control.navigation import ThreeBeaconNavigation
from control.sigma import DivergenceSigma, ManifoldSigma, Sigma, XiAscentSigma, destabilising_sign
from control.stable_manifold import stable_manifold_for_navigation
from control.supervisor import Decision, Observation, SearchReport, State, Supervisor, SupervisorParams
from runtime import keys
from runtime.config import GaitSection, RobotConfig
from runtime.messages import STATUS_OK, Bearings, DriverStatus, Goal, GoalReply, PoseEstimate
from runtime.node import Node
from runtime.processes import wiring

PROCESS = "supervisor"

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
        "NOT_INVERTIBLE",
    }
)
"""Statuses of an invalid pose that mean "the frame is fresh but the landmark is not usable in it" (the vision
pipeline's statuses, and the inverse map's NOT_INVERTIBLE): the state machine's emergency (stop, then rotate
in place, §IV-A.3). Any other invalid status (stale or missing input, an unknown reason) makes it HOLD."""

SNAPSHOT_WINDOW_S = 0.25
"""A bearings snapshot is the per-beacon median of the OK bearings received in this window before the query."""


class GoalRefusedError(ValueError):
    """A goal the supervisor cannot adopt; the message is the reason sent back in the GoalReply."""


# ---------------------------------------------------------------------------------------------------------
# configuration → control-core objects (pure)


def landmark_from_config(cfg: RobotConfig) -> Landmark:
    """The landmark of ``[landmark]`` (ρ₁, ρ₂ in m, α in rad, eq. 1), as every process builds it."""
    return wiring.landmark(cfg)


def forward_speeds(gait: GaitSection) -> tuple[float, ...]:
    """The positive gait speeds (m/s) of ``[gait] speeds_mps`` (level 0 = stand is not a speed)."""
    return tuple(s for s in gait.speeds_mps if s > 0)


def supervisor_params(cfg: RobotConfig) -> SupervisorParams:
    """SupervisorParams from ``[supervisor]`` and ``[gait]``; the goal tolerances etc. keep the core's defaults.

    ``f1_timeout_s`` is the minimum time on f₁ before a return to f̄₂ (§IV-A.4, "a fixed amount of time"),
    ``emergency_after_s`` the standstill before rotating in place (§IV-A.3); ``edge_*``, ``actuation_lag_s``,
    ``pose_filter_gain`` and ``settle_dwell_s`` as in SupervisorParams (slowing at the edge of Q, latency
    compensation, the pose filter, settling).
    """
    s = cfg.supervisor
    experimental = ExperimentalParams(
        beta=s.beta,
        phi_target=s.phi_target,
        speeds_mps=forward_speeds(cfg.gait),
        max_turn_radps=cfg.gait.max_turn_radps,
    )
    return SupervisorParams(
        gamma=s.gamma,
        epsilon=s.epsilon,
        min_dwell_f1_s=s.f1_timeout_s,
        emergency_stop_s=s.emergency_after_s,
        emergency_turn_radps=s.emergency_turn_radps,
        edge_slow_rad=s.edge_slow_rad,
        edge_turn_radps=s.edge_turn_radps,
        edge_guard_rad=s.edge_guard_rad,
        actuation_lag_s=s.actuation_lag_s,
        settle_dwell_s=s.settle_dwell_s,
        pose_filter_gain=s.pose_filter_gain,
        sweep_turn_radps=s.sweep_turn_radps,
        search_max_turn_rad=s.search_max_turn_rad,
        search_margin_rad=s.search_margin_rad,
        recover_speed_mps=s.recover_speed_mps,
        recover_turn_radps=min(s.recover_turn_radps, cfg.gait.max_turn_radps),
        recover_max_distance_m=s.recover_max_distance_m,
        recover_timeout_s=s.recover_timeout_s,
        allow_reverse=cfg.gait.allow_reverse,
        sidestep_trigger_rad=s.sidestep_trigger_rad,
        sidestep_max_m=s.sidestep_max_m,
        sidestep_max_uses=s.sidestep_max_uses,
        fine=FineParams(
            radius_m=s.fine_radius_m if cfg.gait.allow_reverse else 0.0,  # its manoeuvre walks backwards
            position_tol_m=s.fine_position_tol_m,
            heading_tol_rad=s.fine_heading_tol_rad,
            max_tilt_rad=s.fine_max_tilt_rad,
            max_turn_radps=min(s.edge_turn_radps, cfg.gait.max_turn_radps),
            attempts=s.fine_attempts,
        ),
        experimental=experimental,
    )


def navigation_fov_half_rad(cfg: RobotConfig) -> float:
    """Half field of view (rad) the navigation function keeps the beacons inside: the lens's minus the margin."""
    return cfg.camera.half_fov_rad - cfg.supervisor.fov_margin_rad


def navigation_for(cfg: RobotConfig, zeta_goal: Any) -> ThreeBeaconNavigation:
    """The three-beacon navigation function (§II-B) for the image-space goal ζ* (rad). Raises ControlError."""
    s = cfg.supervisor
    return ThreeBeaconNavigation(
        landmark_from_config(cfg),
        np.asarray(zeta_goal, dtype=float),
        fov_half_rad=navigation_fov_half_rad(cfg),
        d_max_m=s.d_max_m,
        k=s.nav_k,
        kappa=s.nav_kappa,
    )


def sigma_for(cfg: RobotConfig, nav: ThreeBeaconNavigation) -> Sigma:
    """The σ heuristic of ``[supervisor] sigma`` (§III-F): σ₁, σ₂, or σ₃ of order ``sigma_order``."""
    name = cfg.supervisor.sigma
    if name == "sigma1":
        return DivergenceSigma()
    if name == "sigma2":
        return XiAscentSigma(nav)
    manifold = stable_manifold_for_navigation(nav, cfg.supervisor.sigma_order)
    return ManifoldSigma(manifold, destabilising_sign(nav, manifold))


@dataclass(frozen=True)
class GoalPlan:
    """A goal ready to hand to the state machine: the pose q* (m, m, rad), ζ* (rad), φ and σ built for it."""

    kind: str
    pose: tuple[float, float, float]
    zeta_goal: tuple[float, float, float]
    nav: ThreeBeaconNavigation
    sigma: Sigma


def plan_goal(cfg: RobotConfig, *, pose: Any = None, zeta_goal: Any = None) -> GoalPlan:
    """Build φ and σ for a goal given as a world pose or as bearings ζ*; raise GoalRefusedError saying why."""
    if (pose is None) == (zeta_goal is None):
        raise GoalRefusedError("give exactly one of a pose or bearings")
    values = np.asarray(pose if pose is not None else zeta_goal, dtype=float)
    if values.shape != (3,) or not np.isfinite(values).all():
        raise GoalRefusedError(f"expected three finite numbers, got {values.tolist()}")
    try:
        if pose is not None:
            nav = ThreeBeaconNavigation.from_goal_pose(
                landmark_from_config(cfg),
                values,
                fov_half_rad=navigation_fov_half_rad(cfg),
                d_max_m=cfg.supervisor.d_max_m,
                k=cfg.supervisor.nav_k,
                kappa=cfg.supervisor.nav_kappa,
            )
        else:
            nav = navigation_for(cfg, values)
        sigma = sigma_for(cfg, nav)
    except (ControlError, ValueError) as e:
        what = (
            f"pose {np.round(values, 4).tolist()}" if pose is not None else f"bearings {np.round(values, 4).tolist()}"
        )
        raise GoalRefusedError(f"{what}: {e}") from None
    q = tuple(float(v) for v in (values if pose is not None else nav.goal))
    z = tuple(float(v) for v in nav.zeta_goal)
    return GoalPlan("pose" if pose is not None else "snapshot", q, z, nav, sigma)  # type: ignore[arg-type]


def snapshot_bearings(history: Any, now_ns: int, window_s: float = SNAPSHOT_WINDOW_S) -> tuple[float, float, float]:
    """ζ* for a snapshot goal: the per-beacon median of the OK bearings stamped within ``window_s`` of ``now_ns``.

    ``history``: Bearings messages (any order). Raises GoalRefusedError if none is recent and OK.
    """
    recent = [
        b.zeta
        for b in history
        if b.zeta is not None and b.status == STATUS_OK and now_ns - b.frame_stamp_ns <= window_s * 1e9
    ]
    if not recent:
        raise GoalRefusedError(f"snapshot: no OK bearings in the last {window_s:g} s (is the landmark in view?)")
    z = np.median(np.asarray(recent, dtype=float), axis=0)
    return (float(z[0]), float(z[1]), float(z[2]))


# ---------------------------------------------------------------------------------------------------------
# messages → Observation, Decision → GaitCommand (pure)


def observation(
    pose: PoseEstimate | None,
    now_ns: int,
    max_age_s: float,
    mean_bearing_rad: float | None = None,
    bearings: Bearings | None = None,
) -> Observation:
    """What the state machine sees at ``now_ns`` (monotonic ns) given the newest pose estimate.

    The age is that of the *frame* behind the pose (``frame_stamp_ns``): older than ``max_age_s``, missing, or
    invalid for a reason other than the landmark (stale or missing upstream input) → not fresh (HOLD). Invalid
    because the landmark is not usable in a fresh frame (:data:`LANDMARK_NOT_SEEN`) → fresh but not visible
    (emergency). Valid and fresh → the pose, also outside Q (the state machine decides what that means).
    ``bearings``: the newest Bearings; its per-beacon ``seen_zeta`` becomes the observation's ``seen`` when its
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
    if pose.status in LANDMARK_NOT_SEEN:
        return Observation(t_s, None, True, False, mean_bearing_rad, seen=seen)
    return Observation(t_s, None, False, False, mean_bearing_rad)


def speed_level(forward_mps: float, gait: GaitSection) -> int:
    """Index of the gait speed nearest to |forward_mps| in ``[gait] speeds_mps``, signed like forward_mps.

    A non-zero request never rounds to stand (level 0): the controller shrinks u₁ when the turn rate saturates
    (``control.hybrid.discrete_speed_scaling``), and rounding that to a standstill leaves the robot turning on
    the spot with a chattering turn rate instead of closing the last centimetres. Backwards (negative) levels
    only when ``allow_reverse``; otherwise a backwards request stands.
    """
    if not math.isfinite(forward_mps) or forward_mps == 0.0:
        return 0
    speeds = np.asarray(gait.speeds_mps)
    level = max(1, int(np.argmin(np.abs(speeds - abs(forward_mps)))))
    if forward_mps < 0:
        return -level if gait.allow_reverse else 0
    return level


def gait_command_fields(decision: Decision, gait: GaitSection, frame_stamp_ns: int | None) -> dict[str, Any]:
    """The GaitCommand fields for a decision: an explicit stop, or a discrete gait level and a clamped turn rate."""
    if decision.stop:
        return {"speed_level": 0, "forward_mps": 0.0, "turn_radps": 0.0, "stop": True, "frame_stamp_ns": frame_stamp_ns}
    level = speed_level(decision.forward_mps, gait)
    forward = math.copysign(gait.speeds_mps[abs(level)], level) if level else 0.0
    turn = float(np.clip(decision.turn_radps, -gait.max_turn_radps, gait.max_turn_radps))
    if not math.isfinite(turn):
        turn = 0.0
    return {
        "speed_level": level,
        "forward_mps": forward,
        "turn_radps": turn,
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
# the core: goal + state machine + bookkeeping, no I/O


@dataclass(frozen=True)
class Step:
    """One control step's outputs: the ControllerState and GaitCommand fields, and the decision behind them."""

    decision: Decision
    state: dict[str, Any]
    command: dict[str, Any]


class SupervisorCore:
    """The supervisor without zenoh: adopts goals, keeps the recent bearings, steps the state machine.

    Thread-safe: :meth:`request_goal` may run on a zenoh callback thread while :meth:`step` runs in the loop.
    Times are monotonic nanoseconds given by the caller.
    """

    def __init__(self, cfg: RobotConfig) -> None:
        self.cfg = cfg
        self.params = supervisor_params(cfg)
        self.supervisor = Supervisor(None, None, self.params)
        self.plan: GoalPlan | None = None
        self.switches = 0
        self.outside_q = 0
        self._last_moving: State | None = None
        self._pending: GoalPlan | None = None
        self._bearings: deque[Bearings] = deque(maxlen=64)
        self._mean_bearing: float | None = None
        self._latest_bearings: Bearings | None = None
        self._bearings_seq: int | None = None
        self._lock = threading.Lock()

    # -- inputs

    def add_bearings(self, bearings: Bearings) -> None:
        """Remember a bearings message (for snapshots and for which side the beacons were last seen)."""
        with self._lock:
            self._bearings.append(bearings)
            if self._latest_bearings is None or bearings.frame_stamp_ns >= self._latest_bearings.frame_stamp_ns:
                self._latest_bearings = bearings
            self._bearings_seq = bearings.seq
            seen = [z for z in (bearings.zeta or bearings.seen_zeta) if z is not None]
            if seen:  # partial detections count: they say on which side the landmark is
                self._mean_bearing = float(np.mean(seen))

    def request_goal(self, goal: Goal, now_ns: int) -> dict[str, Any]:
        """Handle a Goal request; returns the GoalReply fields. The goal takes effect at the next step."""
        try:
            if goal.kind == "pose":
                plan = plan_goal(self.cfg, pose=goal.pose)
            else:
                with self._lock:
                    history = list(self._bearings)
                plan = plan_goal(self.cfg, zeta_goal=snapshot_bearings(history, now_ns))
        except GoalRefusedError as e:
            return {"accepted": False, "reason": str(e)[:256], "pose": None, "zeta_goal": None}
        with self._lock:
            self._pending = plan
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

    # -- the control step

    def step(self, pose: PoseEstimate | None, now_ns: int) -> Step:
        """Advance the state machine with the newest pose (or None) at ``now_ns``; return what to publish."""
        with self._lock:
            pending, self._pending = self._pending, None
            mean_bearing = self._mean_bearing
            latest_bearings = self._latest_bearings
            bearings_seq = self._bearings_seq
        if pending is not None:
            self.plan = pending
            self.supervisor.set_goal(pending.nav, pending.sigma, now_ns / 1e9)
            self._last_moving = None
        obs = observation(pose, now_ns, self.cfg.supervisor.max_pose_age_s, mean_bearing, latest_bearings)
        if obs.q is not None and self.plan is not None and not bool(self.plan.nav.inside([obs.q])[0]):
            self.outside_q += 1  # the camera sees the beacons, from outside Q: the state machine searches
        decision = self.supervisor.step(obs)
        frame_stamp = pose.frame_stamp_ns if pose is not None else None
        command = gait_command_fields(decision, self.cfg.gait, frame_stamp)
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
        }
        return Step(decision, state, command)


# ---------------------------------------------------------------------------------------------------------
# the process


class StepTiming:
    """Median and p99 of the wake-up delay (pose published → this loop has it) and of the step (→ command
    published) over the last ``window`` poses; summarised in a log line every ``period_s``."""

    def __init__(self, window: int = 600, period_s: float = 10.0) -> None:
        self.wake_us: deque[float] = deque(maxlen=window)
        self.step_us: deque[float] = deque(maxlen=window)
        self.period_ns = int(period_s * 1e9)
        self._next_ns: int | None = None

    def add(self, wake_ns: int, step_ns: int) -> None:
        self.wake_us.append(wake_ns / 1e3)
        self.step_us.append(step_ns / 1e3)

    def due(self, now_ns: int) -> bool:
        if self._next_ns is None:
            self._next_ns = now_ns + self.period_ns
        if now_ns < self._next_ns or not self.step_us:
            return False
        self._next_ns = now_ns + self.period_ns
        return True

    def summary(self) -> dict[str, float]:
        out: dict[str, float] = {"poses": len(self.step_us)}
        for name, values in (("wake_us", self.wake_us), ("step_us", self.step_us)):
            a = np.asarray(values)
            out[f"{name}_median"] = round(float(np.median(a)), 1)
            out[f"{name}_p99"] = round(float(np.percentile(a, 99)), 1)
        return out


def main(node: Node, *, idle: bool = False) -> int:
    """The supervisor loop. Adopts ``[supervisor] goal`` at start unless ``idle`` (then it stands until a goal)."""
    cfg = node.config
    core = SupervisorCore(cfg)
    if not idle:
        try:
            core.set_plan(plan_goal(cfg, pose=cfg.supervisor.goal))
        except GoalRefusedError as e:
            node.fail(f"[supervisor] goal: {e}", 2)
            return 2
    poses = node.subscribe(keys.POSE, max_age_s=cfg.supervisor.max_pose_age_s)
    bearings = node.subscribe(keys.BEARINGS, delivery="fifo", capacity=32)
    status = node.subscribe(keys.DRIVER_STATUS)
    state_pub = node.publisher(keys.CONTROL_STATE)
    command_pub = node.publisher(keys.GAIT_COMMAND)

    def on_goal(request: Goal) -> GoalReply:
        fields = core.request_goal(request, time.monotonic_ns())
        reply = node.make(GoalReply, **fields)
        node.log.info(
            "goal request", kind=request.kind, requested=request.pose, accepted=reply.accepted, reason=reply.reason
        )
        return reply

    def on_alive(process: str, alive: bool) -> None:
        if process in ("pose", "driver", "vision") and not alive:
            node.log.warning("upstream process gone", process=process)

    node.serve(keys.GOAL, on_goal)
    node.watch_alive(on_alive)
    node.ready("idle" if idle else f"goal {list(cfg.supervisor.goal)}")
    period_s = 1.0 / cfg.supervisor.rate_hz
    # Without a new pose the core is stepped after 1.5 periods (not 1, so that a pose arriving with a little
    # jitter is not preceded by a step with its predecessor); this still feeds the driver well inside its
    # deadman (> 2 periods, checked by the configuration).
    idle_step_s = 1.5 * period_s
    timing = StepTiming()
    last_mode = ""
    driver_state = ""
    next_step = time.monotonic()
    latest: PoseEstimate | None = None
    while node.running:
        pose = poses.recv(timeout_s=max(0.0, next_step - time.monotonic()))
        now_ns = time.monotonic_ns()
        for b in bearings.drain():
            core.add_bearings(b)
        if pose is not None:
            latest = pose
        step = core.step(latest, now_ns)
        command = command_pub.publish(**step.command)
        state_pub.publish(**step.state)
        next_step = now_ns / 1e9 + idle_step_s
        if pose is not None:
            timing.add(now_ns - pose.stamp_ns, command.stamp_ns - now_ns)
        if timing.due(now_ns):
            node.log.info("timing", **timing.summary())
        mode = step.state["mode"]
        node.counters["pose_outside_q"] = core.outside_q
        node.heartbeat(healthy=True, status=mode)
        if mode != last_mode:
            node.log.info(
                "mode",
                mode=mode,
                reason=step.decision.reason,
                phi=step.decision.phi,
                switches=core.switches,
                pose=None if latest is None or not latest.valid else [latest.x_m, latest.y_m, latest.theta_rad],
            )
            last_mode = mode
        ds: DriverStatus | None = status.latest()
        if ds is not None and ds.state != driver_state:
            node.log.info("driver state", state=ds.state, faults=list(ds.faults))
            driver_state = ds.state
    command_pub.publish(speed_level=0, forward_mps=0.0, turn_radps=0.0, stop=True, frame_stamp_ns=None)
    return 0
