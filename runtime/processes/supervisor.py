"""The supervisor process: pose estimates → the §IV-A.4 state machine with the §IV-B controller → gait commands.

Inputs: ``pose/estimate`` (the control input), ``vision/bearings`` (the bearings ζ* of a goal snapshot and
the side on which the beacons were last seen), ``drive/status`` (logged). Outputs: ``control/state``
(ControllerState: mode, φ, ξ, σ, u, goal, switches) and ``drive/command`` (GaitCommand: discrete gait level,
turn rate, stop flag, with the capture stamp of the frame behind the pose, for latency tracing). Goals come
through the queryable ``control/goal`` as a world pose or as a snapshot of the bearings seen now.

The decisions live in :class:`control.supervisor_core.SupervisorCore` (goal planning in ``control.goal``,
the gaits in ``control.gait_levels``); this module maps the configuration onto the core's settings
(:func:`core_settings`) and :func:`main` is the thin zenoh loop around it.

Rate: the core is stepped on every new pose and, when none arrives, after 1.5 ``[supervisor] rate_hz``
periods with what it has — so a stale or invalid pose produces stop commands (HOLD) well inside the driver's
deadman, and the deadman covers a dead supervisor. Safety chain: vision stale → pose invalid → supervisor holds
(stop) → driver deadman (STOP on the bus).
"""

from __future__ import annotations

import math
import time
from collections import deque
from typing import Any

import numpy as np

from control import goal as goal_planning
from control.camera_map import Landmark
from control.fine_approach import FineParams
from control.gait_levels import GaitLevels
from control.goal import GoalPlan, GoalRefusedError, GoalSettings, WholeBeacons
from control.hybrid import ExperimentalParams
from control.navigation import ThreeBeaconNavigation
from control.path_tracking import TrackParams
from control.supervisor import SupervisorParams
from control.supervisor_core import CoreSettings, PathsMode, SupervisorCore
from runtime import keys
from runtime.config import GaitSection, RobotConfig, same_named
from runtime.messages import DriverStatus, Goal, GoalReply, PoseEstimate
from runtime.node import Node
from runtime.processes import wiring

PROCESS = "supervisor"


# ---------------------------------------------------------------------------------------------------------
# configuration → the core's settings (pure)


def landmark_from_config(cfg: RobotConfig) -> Landmark:
    """The landmark of ``[landmark]`` (ρ₁, ρ₂ in m, α in rad, eq. 1), as every process builds it."""
    return wiring.landmark(cfg)


def forward_speeds(gait: GaitSection) -> tuple[float, ...]:
    """The positive gait speeds (m/s) of ``[gait] speeds_mps`` (level 0 = stand is not a speed)."""
    return tuple(s for s in gait.speeds_mps if s > 0)


def gait_levels(gait: GaitSection) -> GaitLevels:
    """``[gait]`` as the quantiser takes it."""
    return GaitLevels.from_speeds(gait.speeds_mps, gait.max_turn_radps, gait.allow_reverse)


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
        **same_named(s, "gamma", "epsilon", "emergency_turn_radps", "edge_slow_rad", "edge_turn_radps",
                     "edge_guard_rad", "actuation_lag_s", "settle_dwell_s", "pose_filter_gain", "sweep_turn_radps",
                     "search_max_turn_rad", "search_margin_rad", "recover_speed_mps", "recover_max_distance_m",
                     "recover_timeout_s", "sidestep_trigger_rad", "track_max_segments", "track_view_margin_rad",
                     "sidestep_max_m", "sidestep_max_uses", "refusal_hold_s", "track_query_timeout_s",
                     "track_build_timeout_s"),
        min_dwell_f1_s=s.f1_timeout_s,
        emergency_stop_s=s.emergency_after_s,
        recover_turn_radps=min(s.recover_turn_radps, cfg.gait.max_turn_radps),
        allow_reverse=cfg.gait.allow_reverse,
        fine=FineParams(
            radius_m=s.fine_radius_m if cfg.gait.allow_reverse else 0.0,  # its manoeuvre walks backwards
            position_tol_m=s.fine_position_tol_m,
            heading_tol_rad=s.fine_heading_tol_rad,
            max_tilt_rad=s.fine_max_tilt_rad,
            tilted_return=s.fine_tilted_return,
            max_turn_radps=min(s.edge_turn_radps, cfg.gait.max_turn_radps),
            attempts=s.fine_attempts,
        ),
        track=TrackParams(
            speed_mps=max(forward_speeds(cfg.gait)),
            slow_mps=min(forward_speeds(cfg.gait)),
            turn_radps=min(s.edge_turn_radps, cfg.gait.max_turn_radps),
            rotate_radps=min(s.track_rotate_radps, cfg.gait.max_turn_radps),
            rotate_exit_rad=s.track_rotate_exit_rad,
            slow_every_walk=s.track_slow_every_walk,
        ),
        experimental=experimental,
    )


def navigation_fov_half_rad(cfg: RobotConfig) -> float:
    """Half field of view (rad) the navigation function keeps the beacons inside: the lens's minus the margin."""
    return cfg.camera.half_fov_rad - cfg.supervisor.fov_margin_rad


def whole_beacons(cfg: RobotConfig) -> WholeBeacons | None:
    """Where every beacon's whole height is in the image, from ``[camera]`` and ``[landmark]`` (None when
    ``[supervisor] plan_whole_beacons`` is off). A beacon reaches from the ground to twice
    ``beacon_height_m`` (its centre), as the simulator renders it; the image's first and last rows are kept
    clear (the vision's ``edge_margin_px``); lens distortion is neglected."""
    if not cfg.supervisor.plan_whole_beacons:
        return None
    c, lm = cfg.camera, cfg.landmark
    return WholeBeacons(
        top_m=2.0 * lm.beacon_height_m - c.mount_height_m,
        bottom_m=c.mount_height_m,
        up_rad=math.atan((c.cy_px - 1.0) / c.fy_px) + c.mount_pitch_rad,
        down_rad=math.atan((c.height_px - 2.0 - c.cy_px) / c.fy_px) - c.mount_pitch_rad,
        radius_m=lm.beacon_radius_m,
        margin_rad=cfg.supervisor.plan_vertical_margin_rad,
    )


def goal_settings(cfg: RobotConfig) -> GoalSettings:
    """Goal planning's settings from ``[landmark]``, ``[camera]`` and ``[supervisor]``."""
    s = cfg.supervisor
    return GoalSettings(
        landmark_from_config(cfg),
        fov_half_rad=navigation_fov_half_rad(cfg),
        **same_named(s, "d_max_m", "nav_k", "nav_kappa", "sigma", "sigma_order", "controller", "plan_margin_rad",
                     "plan_resolution_m", "plan_zigzag_leg_m"),
        whole_beacons=whole_beacons(cfg),
    )


def navigation_for(cfg: RobotConfig, zeta_goal: Any) -> ThreeBeaconNavigation:
    """The three-beacon navigation function (§II-B) of this configuration for ζ* (rad). Raises ControlError."""
    return goal_planning.navigation_for(goal_settings(cfg), zeta_goal)


def plan_for(cfg: RobotConfig, *, pose: Any = None, zeta_goal: Any = None) -> GoalPlan:
    """:func:`control.goal.plan_goal` with this configuration's settings (GoalRefusedError saying why)."""
    return goal_planning.plan_goal(goal_settings(cfg), pose=pose, zeta_goal=zeta_goal)


def core_settings(cfg: RobotConfig) -> CoreSettings:
    """Everything :class:`~control.supervisor_core.SupervisorCore` needs, from the configuration."""
    levels = gait_levels(cfg.gait)
    return CoreSettings(supervisor_params(cfg), goal_settings(cfg), levels, cfg.supervisor.max_pose_age_s,
                        path_query_latency_s=cfg.supervisor.track_query_latency_s,
                        path_build_latency_s=cfg.supervisor.plan_build_latency_s)


def core_for(cfg: RobotConfig, paths: PathsMode = "now") -> SupervisorCore:
    """The supervisor core for a configuration (what the process, the twin and replay all run); ``paths``: when
    the short controller's paths are built (:data:`~control.supervisor_core.PathsMode`)."""
    return SupervisorCore(core_settings(cfg), paths)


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
    core = core_for(cfg, paths="background")  # the short controller's paths never stall the loop or a reply
    if not idle:
        try:
            core.set_plan(core.plan_goal(pose=cfg.supervisor.goal))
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
    built, answers = False, 0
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
        if core.paths_built and not built and core.build_s is not None:  # the twin models these times
            node.log.info("paths ready", build_s=core.build_s, modelled_s=cfg.supervisor.plan_build_latency_s,
                          paths=core.planner_ready)  # fmt: skip
        if core.path_answers > answers:
            node.log.info("path query answered", query_s=core.query_s,
                          modelled_s=cfg.supervisor.track_query_latency_s)  # fmt: skip
        built, answers = core.paths_built, core.path_answers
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
