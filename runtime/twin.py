"""The lockstep twin: the cores of every process of ``up --sim`` chained in one process on a simulated clock.

What each process of the graph does, the twin does by calling the *same* functions and objects — there is
no second implementation of any decision:

=================  =====================================================================================
stage              core (shared with the process)
=================  =====================================================================================
robot, motor stack ``sim_backend.robot_model.RobotModel`` at ``[sim_robot] physics_rate_hz``;
                   ``sim_backend.motor_stack.MotorStackCore`` (GAIT_CMD/STOP in, its watchdog, MOTOR_STATUS
                   out at 50 Hz), exactly as ``MotorStackTwin`` steps them
truth              ``sim_backend.truth.truth_fields`` → SimTruth at ``truth_rate_hz``
camera             pixels: ``sim_backend.render.Renderer`` with the pose's pitch and roll and the sensor
                   noise, as ``sim_backend.sim_camera.SimCamera``; bearings: :class:`BearingsCamera` (the
                   camera model's projection, the pipeline's failure statuses, measured bearing noise)
vision             pixels: ``vision.pipeline.BeaconPipeline``; both: ``vision.report.bearings_fields``
pose               ``control.pose_estimate.estimate``
supervisor         ``control.supervisor_core.SupervisorCore`` (stepped on each pose, or after 1.5
                   periods without one, as the process loop does)
driver             ``drivers.gait_driver.GaitDriverCore`` (deadman, rate limit, refresh, heartbeat),
                   polled at its own deadlines as ``GaitDriverLoop`` does
outcome            ``runtime.launch.outcome.OutcomeTracker`` (the same verdict ``up`` prints)
=================  =====================================================================================

Between stages every message is encoded and decoded (``runtime.messages``) and passes the same per-stream
:class:`~runtime.messages.Receiver` checks (max age) as in the graph; CAN frames are the DBC's bytes. Time is
a discrete-event schedule in integer nanoseconds: each hop adds its latency (:class:`Latencies`, the medians
measured on the deployed graph, docs/results/latency) plus optional jitter. The run is a deterministic
function of the configuration, the start, the disturbances and the seed.
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields
from typing import Any

import numpy as np

from control.checks import check_numbers
from control.pose_estimate import estimate
from drivers.can_bus import ReceivedFrame
from drivers.gait_driver import GaitDriverCore
from runtime import keys
from runtime.config import RobotConfig
from runtime.launch.outcome import SETTLE_S, Outcome, OutcomeTracker
from runtime.messages import (
    Bearings,
    ControllerState,
    GaitCommand,
    Message,
    PoseEstimate,
    Receiver,
    SimTruth,
    encode,
)
from runtime.processes import wiring
from runtime.processes.driver_node import command_input
from runtime.processes.supervisor import core_for
from sim_backend.centroid_error import CentroidErrorField, CentroidErrorModel, silhouette_centre_points
from sim_backend.motor_stack import MotorStackCore, TruthSample
from sim_backend.robot_model import RobotModel
from sim_backend.truth import truth_fields
from vision.bearings import bearings_from_normalised, coarse_bearings, undistort_to_normalised
from vision.pipeline import BearingResult, Status
from vision.report import bearings_fields
from vision.tracking import BeaconTracker

T0_NS = 10**12
"""The simulated monotonic clock's start (any positive value: ages are differences)."""

LEVELS = ("bearings", "pixels")


@dataclass(frozen=True)
class Latencies:
    """Per-hop delays (s): the medians of the deployed graph at 30 Hz (docs/results/latency, per hop)."""

    render_s: float = 0.004  # exposure → frame in hand (the simulated camera's render)
    vision_s: float = 0.003  # frame → bearings
    pose_s: float = 0.0009  # bearings → pose
    supervisor_s: float = 0.0014  # pose → command
    driver_s: float = 0.0008  # command → CAN frame on the bus
    can_s: float = 0.0002  # a frame's transit (either way)
    jitter_s: float = 0.0003  # mean of an exponential delay added to every hop (0: off)

    def __post_init__(self) -> None:
        check_numbers(self, nonnegative=[f.name for f in fields(self)])


@dataclass(frozen=True)
class Disturbances:
    """Named disturbance models, each with a default and an off switch (0 or False).

    ``centroid_error_scale`` (bearings level; 0: off): the vision pipeline's centroid error in image column,
    measured on rendered frames (``sim_backend.centroid_error``, docs/results/bearing-noise), times this: the
    silhouette's offset outwards of the beacon's axis (geometry), a mean offset and an error that depends on
    where each beacon falls on the pixel grid (per beacon colour: std 0.21–0.27 px upright, 0.08–0.17 px
    leaning; about 0.03° of bearing) and a little white noise per frame; the bearings are then
    computed from the centroids by the pipeline's own functions (undistortion, roll correction), so the gait's
    pitch and roll act on them as on real frames. ``bearing_noise_rad``: an optional extra zero-mean Gaussian
    error on every bearing (off by default; the first version's model, 0.055° on every frame, averaged away at
    the goal and so overstated the final error). ``frame_drop_prob``: each camera frame lost with this
    probability. ``jitter``: the latency jitter of :class:`Latencies` on or off. ``slip``, ``stride``: the robot
    model's slip / heading noise and its gait pitch and roll (``[sim_robot]``); off makes the body noiseless /
    level. Discrete gait speeds are always on: they are the robot.
    """

    centroid_error_scale: float = 1.0
    bearing_noise_rad: float = 0.0
    frame_drop_prob: float = 0.01
    jitter: bool = True
    slip: bool = True
    stride: bool = True

    @classmethod
    def none(cls) -> Disturbances:
        return cls(centroid_error_scale=0.0, bearing_noise_rad=0.0, frame_drop_prob=0.0, jitter=False, slip=False,
                   stride=False)  # fmt: skip

    @property
    def centroid_model(self) -> CentroidErrorModel:
        return CentroidErrorModel(scale=self.centroid_error_scale)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.bearing_noise_rad) and self.bearing_noise_rad >= 0):
            raise ValueError(f"bearing_noise_rad must be ≥ 0, got {self.bearing_noise_rad}")
        _ = self.centroid_model  # validates the centroid figures
        if not 0 <= self.frame_drop_prob < 1:
            raise ValueError(f"frame_drop_prob must lie in [0, 1), got {self.frame_drop_prob}")


@dataclass(frozen=True)
class TwinRun:
    """One twin run's result: the outcome ``up`` would print, plus what only the twin knows."""

    outcome: Outcome
    sim_s: float
    frames: int
    frames_dropped: int
    commands: int
    can_frames: int
    rejected: dict[str, int] = field(default_factory=dict)
    path: list[tuple[float, float, float]] = field(default_factory=list)


class BearingsCamera:
    """A camera at the bearings level: what the vision pipeline would report, without pixels.

    Per beacon the projection of its centre (the camera model, with the pose's pitch and roll) and its
    radius in pixels. A beacon whose centre leaves the image is not found (MISSING_BEACON, with the others'
    bearings in ``seen_zeta``); one whose blob touches the border — its sides, or (near the beacon) the top or
    bottom row reached by its near rim — AT_IMAGE_EDGE; blobs closer than
    ``min_gap_px``: MERGED; beacons out of order: OUT_OF_ORDER; else OK. The centroids carry the run's
    centroid error (``field``, :mod:`sim_backend.centroid_error`) and are turned into bearings by the
    pipeline's own functions with the pipeline's calibration (``vision.bearings``: undistortion, the roll
    correction of eq. 57, eq. 58), so pitch and roll act on them as on rendered frames. Shares the pipeline's
    thresholds (``[vision]``).
    """

    def __init__(self, cfg: RobotConfig, field: CentroidErrorField | None = None) -> None:
        self.camera = wiring.camera_model(cfg)
        self.beacons_w = wiring.beacon_points(cfg)
        self.radius_m = cfg.landmark.beacon_radius_m
        up = np.array([0.0, 0.0, cfg.landmark.beacon_height_m])  # the rendered cylinder is twice this tall
        self._points_w = np.vstack([self.beacons_w, self.beacons_w + up, self.beacons_w - up])
        self._top_z = 2.0 * cfg.landmark.beacon_height_m
        pc = wiring.pipeline_config(cfg)
        self.edge_margin_px = pc.edge_margin_px
        self.min_gap_px = pc.min_gap_px
        self.roll_formula = pc.roll_formula
        self.pitch_compensation = pc.pitch_compensation
        cal = wiring.camera_calibration(cfg)[0]
        self._k, self._d = cal.camera_matrix, cal.dist_coeffs
        self.field = field

    def observe(
        self, pose: tuple[float, float, float], pitch_rad: float, roll_rad: float, noise_rad: float,
        rng: np.random.Generator,
    ) -> BearingResult:
        """What the pipeline would report at ``pose``; ``noise_rad``: an extra Gaussian error on each bearing."""
        # the beacons' centres, axis tops and bottoms; the near rim's top and bottom (the blob's highest and lowest
        # rows); with a field, the points the blob's silhouette is bounded by — all in one projection
        cam_xy = self.camera.camera_position_world(np.asarray(pose, dtype=np.float64))[:2]
        to_cam = cam_xy[None, :] - self.beacons_w[:, :2]
        near = self.beacons_w[:, :2] + self.radius_m * to_cam / np.maximum(np.hypot(*to_cam.T), 1e-9)[:, None]
        rim = np.vstack([np.column_stack([near, np.full(3, self._top_z)]), np.column_stack([near, np.zeros(3)])])
        world = np.vstack([self._points_w, rim])
        if self.field is not None:
            world = np.vstack([world, silhouette_centre_points(cam_xy, self.beacons_w, self.radius_m)])
        pts, depth9 = self.camera.project_world(world, pose, roll_rad, pitch_rad)
        px, depth = pts[:3], depth9[:3]
        rim_v = pts[9:15, 1]
        tilt = np.abs(pts[3:6, 0] - pts[6:9, 0])  # the beacon's axis, top against bottom of its blob (px)
        w, h = self.camera.size
        with np.errstate(divide="ignore", invalid="ignore"):
            r_px = np.where(depth > 0, self.camera.fx_px * self.radius_m / np.maximum(depth, 1e-9), np.nan)
        inside = np.isfinite(px).all(axis=1) & (depth > 0) & (px[:, 0] >= 0) & (px[:, 0] <= w - 1)
        inside &= (px[:, 1] >= 0) & (px[:, 1] <= h - 1)
        cents = np.where(inside[:, None], px, np.nan)
        if self.field is not None and inside.any():
            # the blob's centre is its silhouette's, outwards of the axis (sim_backend.centroid_error, item 1)
            edges = pts[15:, 0]
            mid = 0.5 * (edges[0::2] + edges[1::2])
            cents[:, 0] = np.where(np.isfinite(mid), mid, cents[:, 0])
            ok = inside & np.isfinite(tilt)
            du = self.field.column_error(np.where(ok, px[:, 0], 0.0), np.where(ok, r_px, 0.0),
                                         np.where(ok, tilt, 0.0), rng)  # fmt: skip
            cents[:, 0] += np.where(inside, du, 0.0)
        extra = rng.normal(0.0, noise_rad, 3) if noise_rad > 0 else np.zeros(3)
        areas = np.zeros(3)

        def refused(status: Status) -> BearingResult:  # seen_zeta as the pipeline reports it: coarse bearings
            seen = coarse_bearings(cents, self._k, self._d) + extra
            return BearingResult(status, None, cents, areas, seen_zeta=seen)

        if not inside.all():
            return refused(Status.MISSING_BEACON)
        u = px[:, 0]
        m = self.edge_margin_px
        if ((u - r_px) <= m).any() or ((u + r_px) >= w - m).any():
            return refused(Status.AT_IMAGE_EDGE)
        if not np.isfinite(rim_v).all() or (rim_v <= m).any() or (rim_v >= h - 1 - m).any():
            return refused(Status.AT_IMAGE_EDGE)  # the blob reaches the top or bottom row (near a beacon)
        for i, j in ((0, 1), (1, 2), (0, 2)):
            if abs(u[i] - u[j]) - (r_px[i] + r_px[j]) < self.min_gap_px:
                return refused(Status.MERGED)
        xn = undistort_to_normalised(cents, self._k, self._d)
        zeta, slope, _ = bearings_from_normalised(xn, formula=self.roll_formula,
                                                  pitch_compensation=self.pitch_compensation)  # fmt: skip
        zeta = zeta + extra
        if not zeta[0] > zeta[1] > zeta[2]:
            return BearingResult(Status.OUT_OF_ORDER, None, cents, areas, slope,
                                 seen_zeta=coarse_bearings(cents, self._k, self._d) + extra)  # fmt: skip
        return BearingResult(Status.OK, zeta, cents, areas, slope, seen_zeta=zeta.copy())


class _Wire:
    """A message stream between two stages: stamps the header, encodes, decodes through a Receiver; with a
    recorder, writes every message sent to it under the stream's key (as the graph's telemetry would)."""

    def __init__(self, message_type: type[Any], source: str, max_age_s: float | None, clock: Callable[[], int],
                 key: str = "", recorder: Any = None) -> None:  # fmt: skip
        self.type = message_type
        self.source = source
        self.seq = 0
        self.receiver: Receiver[Any] = Receiver(message_type, max_age_s=max_age_s, clock_ns=clock)
        self.clock = clock
        self.key = key
        self.recorder = recorder

    def send(self, **fields: Any) -> tuple[Message, bytes]:
        msg = self.type(source=self.source, epoch_ns=T0_NS, seq=self.seq, stamp_ns=self.clock(), **fields)
        self.seq += 1
        if self.recorder is not None:
            self.recorder.record(self.key, msg, log_time_ns=msg.stamp_ns)
        return msg, encode(msg)

    def receive(self, payload: bytes) -> Any | None:
        return self.receiver.offer(payload, now_ns=self.clock())


class Twin:
    """One simulated run of the whole graph. Build, then :meth:`run`."""

    def __init__(
        self,
        cfg: RobotConfig,
        start: tuple[float, float, float],
        goal: tuple[float, float, float] | None = None,
        *,
        level: str = "bearings",
        seed: int = 0,
        latencies: Latencies | None = None,
        disturbances: Disturbances | None = None,
        tolerance_m: float = 0.10,
        tolerance_rad: float = 0.15,
        record_path: bool = False,
        recorder: Any = None,
    ) -> None:
        if level not in LEVELS:
            raise ValueError(f"level must be one of {LEVELS}, got {level!r}")
        self.cfg = cfg
        self.level = level
        self.lat = latencies or Latencies()
        self.dist = disturbances or Disturbances()
        self.rng = np.random.default_rng(seed)
        self.now = T0_NS
        self._queue: list[tuple[int, int, Callable[[], None]]] = []
        self._order = itertools.count()
        clock = self.clock
        if goal is None:
            goal_x, goal_y, goal_theta = cfg.supervisor.goal
            goal = (goal_x, goal_y, goal_theta)
        self.goal = goal
        # the robot and its motor stack (sim-robot)
        model_cfg = wiring.robot_model_config(cfg)
        if not self.dist.slip:
            model_cfg = type(model_cfg)(**{**asdict(model_cfg), **asdict(type(model_cfg).noiseless())})
        if not self.dist.stride:
            model_cfg = type(model_cfg)(**{**asdict(model_cfg), "pitch_amplitude_rad": 0.0, "roll_amplitude_rad": 0.0})
        self.model = RobotModel(model_cfg, start, seed=int(self.rng.integers(2**31)))
        self.motor_cfg = wiring.motor_stack_config(cfg)
        self.motor = MotorStackCore(self.motor_cfg, self.t_s)
        self.truth_camera = wiring.camera_model(cfg)
        self.beacons_w = wiring.beacon_points(cfg)
        # camera and vision
        field = None
        if level == "bearings" and not self.dist.centroid_model.off:  # drawn only here: pixel runs keep their streams
            field = self.dist.centroid_model.draw(np.random.default_rng(int(self.rng.integers(2**31))))
        self.bearings_camera = BearingsCamera(cfg, field)
        self.renderer = wiring.renderer_factory(cfg)() if level == "pixels" else None
        self.pipeline = wiring.beacon_pipeline(cfg)[0] if level == "pixels" else None
        self.vision: Callable[..., BearingResult] | None = self.pipeline  # tracked as the vision process does
        if self.pipeline is not None and cfg.vision.track_rois:
            self.vision = BeaconTracker(self.pipeline, cfg.vision.full_search_every)
        # pose, supervisor, driver
        self.landmark = wiring.landmark(cfg)
        self.supervisor = core_for(cfg)
        self.supervisor.set_plan(self.supervisor.plan_goal(pose=goal))
        self.driver = GaitDriverCore(wiring.gait_driver_config(cfg), self.t_s)
        # the wires, with the subscriptions' max ages (runtime/keys.py); recorded under their keys if asked
        rid, rec = cfg.robot.id, recorder
        self.w_bearings_pose = _Wire(Bearings, "vision", None, clock, keys.BEARINGS.key(rid), rec)
        self.w_bearings_sup = Receiver(Bearings, max_age_s=None, clock_ns=clock)
        self.w_pose = _Wire(PoseEstimate, "pose", cfg.supervisor.max_pose_age_s, clock, keys.POSE.key(rid), rec)
        self.w_cmd = _Wire(GaitCommand, "supervisor", cfg.driver.deadman_timeout_s, clock,
                           keys.GAIT_COMMAND.key(rid), rec)  # fmt: skip
        self.w_state = _Wire(ControllerState, "supervisor", None, clock, keys.CONTROL_STATE.key(rid), rec)
        self.w_truth = _Wire(SimTruth, "sim_robot", None, clock, keys.SIM_TRUTH.key(rid), rec)
        self.tracker = OutcomeTracker(goal, tolerance_m, tolerance_rad)
        self.tracker.set_goal(goal, T0_NS)
        self.frames = self.frames_dropped = self.commands = self.can_frames = 0
        self.latest_pose: PoseEstimate | None = None
        self.pending_bearings: list[Bearings] = []
        self._sup_timer = 0
        self._driver_timer_at: int | None = None
        self._record_path = record_path
        self.path: list[tuple[float, float, float]] = []
        self.finished: str | None = None
        self._settle_until: int | None = None

    # -- the clock and the schedule

    def clock(self) -> int:
        return self.now

    @property
    def t_s(self) -> float:
        return self.now / 1e9

    def at(self, t_ns: int, action: Callable[[], None]) -> None:
        heapq.heappush(self._queue, (t_ns, next(self._order), action))

    def after(self, delay_s: float, action: Callable[[], None]) -> None:
        d = delay_s
        if self.dist.jitter and self.lat.jitter_s > 0:
            d += float(self.rng.exponential(self.lat.jitter_s))
        self.at(self.now + max(1, round(d * 1e9)), action)

    # -- stages

    def physics(self) -> None:
        dt = 1.0 / self.motor_cfg.physics_rate_hz
        self.motor.tick(self.t_s)
        self.model.step(dt, self.motor.command)
        self.at(self.now + round(dt * 1e9), self.physics)

    def motor_status(self) -> None:
        encoded = self.motor.status_frame(self.t_s, self.model.state)
        frame = ReceivedFrame(encoded.arbitration_id, encoded.data)
        self.after(self.lat.can_s, lambda: self.driver_frame(frame))
        self.at(self.now + round(1e9 / self.motor_cfg.status_rate_hz), self.motor_status)

    def driver_frame(self, frame: ReceivedFrame) -> None:
        self.driver.on_frame(frame, self.t_s)
        self.driver_poll()

    def truth(self) -> None:
        state = self.model.state
        sample = TruthSample(self.t_s, state, self.motor.state.name, self.motor.command)
        msg, _ = self.w_truth.send(**truth_fields(sample, self.truth_camera, self.beacons_w))
        self.tracker.add_truth(msg)  # type: ignore[arg-type]
        if self._record_path:
            self.path.append((state.x_m, state.y_m, state.theta_rad))
        self.camera(state)  # the simulated camera exposes at each truth sample (runtime/processes/capture.py)
        self.at(self.now + round(1e9 / self.cfg.sim_robot.truth_rate_hz), self.truth)

    def camera(self, state: Any) -> None:
        seq = self.frames
        self.frames += 1
        if self.dist.frame_drop_prob > 0 and self.rng.random() < self.dist.frame_drop_prob:
            self.frames_dropped += 1
            return
        capture_ns = self.now
        pose = (state.x_m, state.y_m, state.theta_rad)
        if self.level == "pixels":
            from sim_backend.render import Disturbance

            assert self.renderer is not None and self.vision is not None
            dist = Disturbance(roll_rad=state.roll_rad, pitch_rad=state.pitch_rad,
                               noise_sigma=self.cfg.sim_robot.pixel_noise_std)  # fmt: skip
            image = self.renderer.render(pose, dist, seed=seq).image
            result = self.vision(image, name=f"twin frame {seq}")
        else:
            result = self.bearings_camera.observe(
                pose, state.pitch_rad, state.roll_rad, self.dist.bearing_noise_rad, self.rng
            )
        fields = bearings_fields(result, seq, capture_ns)
        self.after(self.lat.render_s + self.lat.vision_s, lambda: self.bearings_out(fields))

    def bearings_out(self, fields: dict[str, Any]) -> None:
        _, payload = self.w_bearings_pose.send(**fields)
        self.after(self.lat.pose_s, lambda: self.pose_in(payload))
        b = self.w_bearings_sup.offer(payload, now_ns=self.now)
        if b is not None:
            self.pending_bearings.append(b)

    def pose_in(self, payload: bytes) -> None:
        b = self.w_bearings_pose.receive(payload)
        if b is None:
            return
        fields = estimate(b, self.landmark, self.now, self.cfg.pose.max_bearings_age_s)
        _, out = self.w_pose.send(**fields)
        self.after(0.0, lambda: self.supervisor_in(out))

    def supervisor_in(self, payload: bytes) -> None:
        pose = self.w_pose.receive(payload)
        if pose is not None:
            self.latest_pose = pose
        self.supervisor_step()

    def supervisor_idle(self, generation: int) -> None:
        if generation == self._sup_timer:
            self.supervisor_step()

    def supervisor_step(self) -> None:
        for b in self.pending_bearings:
            self.supervisor.add_bearings(b)
        self.pending_bearings.clear()
        step = self.supervisor.step(self.latest_pose, self.now)
        _, cmd = self.w_cmd.send(**step.command)
        state, _ = self.w_state.send(**step.state)
        self.tracker.add_state(state)  # type: ignore[arg-type]
        self.commands += 1
        self.after(self.lat.supervisor_s, lambda: self.driver_command(cmd))
        self._sup_timer += 1
        gen = self._sup_timer
        self.at(self.now + round(1.5e9 / self.cfg.supervisor.rate_hz), lambda: self.supervisor_idle(gen))
        if self.tracker.failed_ns is not None and self.finished is None:
            self.finished = "failed"
        if self.tracker.done_ns is not None and self._settle_until is None:
            self._settle_until = self.now + int(SETTLE_S * 1e9)

    def driver_command(self, payload: bytes) -> None:
        msg = self.w_cmd.receive(payload)
        if msg is not None:
            self.driver.on_command(command_input(msg), self.t_s)
        self.driver_poll()

    def driver_poll(self) -> None:
        now = self.t_s
        for _ in range(8):  # as GaitDriverLoop.run
            out = self.driver.poll(now)
            if out is None:
                break
            self.driver.on_sent(out, now)
            self.can_frames += 1
            frame = ReceivedFrame(out.encoded.arbitration_id, out.encoded.data)

            def deliver(f: ReceivedFrame = frame) -> None:
                self.motor.on_frame(f, self.t_s)

            self.after(self.lat.driver_s + self.lat.can_s, deliver)
        wake = round(self.driver.next_deadline(now) * 1e9)
        if wake > self.now and (self._driver_timer_at is None or wake < self._driver_timer_at
                                or self._driver_timer_at <= self.now):  # fmt: skip
            self._driver_timer_at = wake
            self.at(wake, self.driver_poll)

    # -- the run

    def run(self, duration_s: float = 120.0) -> TwinRun:
        """Run until the supervisor's DONE (plus the launcher's settling time), FAILED, or ``duration_s``."""
        self.at(self.now, self.physics)
        self.at(self.now, self.motor_status)
        self.at(self.now, self.truth)
        self.at(self.now, self.driver_poll)
        self.at(self.now + round(1.5e9 / self.cfg.supervisor.rate_hz), lambda: self.supervisor_idle(0))
        end = T0_NS + int(duration_s * 1e9)
        stopped_by = "duration"
        while self._queue:
            t, _, action = heapq.heappop(self._queue)
            if t > end:
                break
            self.now = t
            action()
            if self.finished == "failed":
                stopped_by = "failed"
                break
            if self._settle_until is not None and self.now >= self._settle_until:
                stopped_by = "done"
                break
        outcome = self.tracker.outcome(self.now)
        outcome.stopped_by = stopped_by
        rejected = {f"{k}.{r}": n for k, rec in (("pose", self.w_pose.receiver), ("command", self.w_cmd.receiver))
                    for r, n in rec.counts.items() if r != "accepted"}  # fmt: skip
        return TwinRun(outcome, (self.now - T0_NS) / 1e9, self.frames, self.frames_dropped, self.commands,
                       self.can_frames, rejected, self.path)  # fmt: skip


def record_twin(
    cfg: RobotConfig,
    start: tuple[float, float, float],
    path: str,
    *,
    level: str = "bearings",
    seed: int = 0,
    duration_s: float = 120.0,
    disturbances: Disturbances | None = None,
    force: bool = False,
) -> TwinRun:
    """One twin run written to an MCAP flight recording (the format of ``up --record RUN.mcap``, on the
    simulated clock: ``provenance.clock`` says so and ``sim_t0_ns`` is its origin)."""
    from runtime.config import config_to_dict
    from runtime.foxglove import scene_for
    from runtime.recording import Recorder, provenance

    prov = provenance(configs={"graph": config_to_dict(cfg)})
    prov.update(clock="simulated", sim_t0_ns=T0_NS,
                twin={"start": list(start), "level": level, "seed": seed, "duration_s": duration_s,
                      "disturbances": asdict(disturbances or Disturbances())})  # fmt: skip
    foxglove = cfg.telemetry.foxglove_channels
    with Recorder(path, provenance=prov, frames_policy="none", force=force, foxglove=foxglove,
                  foxglove_scene=scene_for(cfg) if foxglove else None) as rec:  # fmt: skip
        twin = Twin(cfg, start, level=level, seed=seed, disturbances=disturbances, recorder=rec)
        return twin.run(duration_s)


def run_twin(
    cfg: RobotConfig,
    start: tuple[float, float, float],
    *,
    level: str = "bearings",
    seed: int = 0,
    duration_s: float = 120.0,
    disturbances: Disturbances | None = None,
    latencies: Latencies | None = None,
    record_path: bool = False,
) -> TwinRun:
    """One run of the twin (see :class:`Twin`)."""
    twin = Twin(cfg, start, level=level, seed=seed, disturbances=disturbances, latencies=latencies,
                record_path=record_path)  # fmt: skip
    return twin.run(duration_s)
