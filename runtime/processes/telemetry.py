"""The telemetry process: every stream of one robot → Rerun (a live viewer over gRPC and/or an .rrd file).

What is logged (entity paths; ``time`` is the timeline, seconds on the host's monotonic clock since telemetry
started, taken from each message's own stamp — the capture stamp for frames and everything derived from them):

- ``camera/image`` (camera/frame): the image, downsampled 2× and JPEG-compressed, ≤ ``image_rate_hz``;
- ``camera/blobs`` (vision/bearings): blob centroids labelled b1, b2, b3 with ζ in degrees;
- ``world/landmark``, ``world/goal``: the beacons (static) and the goal pose arrow (on change);
- ``world/truth/{pose,path,fov}`` (sim/truth): true pose, trajectory, field-of-view wedge (simulation only);
- ``world/estimate/{pose,path}`` (pose/estimate): estimated pose and trajectory;
- ``plots/{phi,log10_phi,mode,xi,sigma}`` (control/state): φ, ξ, σ and the mode code over time;
- ``plots/command/*``, ``plots/driver/*`` (drive/command, drive/status): commanded and sent speeds, command age;
- ``plots/latency/*`` (bearings, pose, command, can): latency from the frame's capture to each hop, ms, for
  every frame (never rate-limited), the CAN leg from the driver's first put of each command on the bus
  (DriverStatus ``sends``), beside ``budget_ms`` (``[telemetry] latency_budget_ms``);
- ``log/events``: mode changes, driver state changes, processes appearing, disappearing or unhealthy;
- ``config/robot``, ``config/calibration``: logged once (static), so a recording says how it was made.

Bounded: every entity but the latency series is rate-limited to ``[telemetry] entity_rate_hz`` (images to
``image_rate_hz``; the trajectories are re-logged at 1 Hz and hold at most :data:`TRAIL_POINTS` points),
frames are taken from a ring(1) subscription (only the newest is ever held), other streams from bounded
queues, and the live viewer's gRPC server keeps at most ``[telemetry] memory_limit_mb``. Every call is
guarded by ``is_enabled()``.
Rerun's analytics are switched off before the SDK is used (the equivalent of ``rerun analytics disable``).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from collections import deque
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from runtime import keys
from runtime.config import RobotConfig, config_to_dict
from runtime.messages import (
    STATUS_OK,
    Bearings,
    CameraFrame,
    ControllerState,
    DriverStatus,
    GaitCommand,
    Health,
    Message,
    PoseEstimate,
    SimTruth,
)
from runtime.node import Node

PROCESS = "telemetry"
APPLICATION_ID = "rhex_servo"
TRAIL_POINTS = 2000
TRAIL_SPACING_M = 0.005
TRAIL_RATE_HZ = 1.0
ARROW_M = 0.15
MODE_CODES = {
    "idle": 0,
    "hold": 1,
    "emergency_stop": 2,
    "emergency_rotate": 3,
    "f2": 4,
    "f1": 5,
    "done": 6,
    "settle": 7,  # the supervisor's standstill before DONE
    "fine": 8,
    "recover": 9,
    "failed": 10,
    "track": 11,  # following the shortest visible path
}
"""``plots/mode``: the controller mode as a number (unknown modes are −1)."""


class TelemetryError(RuntimeError):
    """Telemetry cannot run as configured (nothing to log to, Rerun cannot open the file or the port)."""


# ---------------------------------------------------------------------------------------------------------
# small pure helpers


class RateLimiter:
    """At most ``rate_hz`` accepted events per key; the first event of a key is always accepted."""

    def __init__(self, rate_hz: float) -> None:
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        self.period_s = 1.0 / rate_hz
        self._last: dict[str, float] = {}
        self.dropped = 0

    def allow(self, key: str, now_s: float) -> bool:
        last = self._last.get(key)
        if last is not None and now_s - last < self.period_s:
            self.dropped += 1
            return False
        self._last[key] = now_s
        return True


class Trail:
    """A bounded polyline: points closer than ``spacing_m`` to the previous one are skipped."""

    def __init__(self, maxlen: int = TRAIL_POINTS, spacing_m: float = TRAIL_SPACING_M) -> None:
        self.points: deque[tuple[float, float]] = deque(maxlen=maxlen)
        self.spacing_m = spacing_m

    def add(self, x: float, y: float) -> bool:
        if self.points and math.hypot(x - self.points[-1][0], y - self.points[-1][1]) < self.spacing_m:
            return False
        self.points.append((x, y))
        return True


def heading_vector(theta_rad: float, length_m: float = ARROW_M) -> tuple[float, float, float]:
    """The robot's heading (body +y) in the world, (−sin θ, cos θ, 0) × length (docs/paper-corrections.md)."""
    return (-math.sin(theta_rad) * length_m, math.cos(theta_rad) * length_m, 0.0)


def fov_wedge(x: float, y: float, theta_rad: float, half_fov_rad: float, reach_m: float = 1.0) -> list[list[float]]:
    """Polyline left edge → camera → right edge of the horizontal field of view, on the ground (z = 0)."""
    out = []
    for a in (half_fov_rad, 0.0, -half_fov_rad):
        if a == 0.0:
            out.append([x, y, 0.0])
            continue
        hx, hy, _ = heading_vector(theta_rad + a, reach_m)
        out.append([x + hx, y + hy, 0.0])
    return out


def bgr_to_rgb(color: Iterable[int]) -> tuple[int, int, int]:
    b, g, r = color
    return (int(r), int(g), int(b))


def latency_ms(stamp_ns: int, frame_stamp_ns: int | None) -> float | None:
    """Milliseconds from the capture stamp to a message's stamp (None without a capture stamp)."""
    if frame_stamp_ns is None:
        return None
    return (stamp_ns - frame_stamp_ns) / 1e6


def analytics_disabled_config() -> Path:
    """Where the rerun CLI keeps its analytics switch (``rerun analytics config`` prints it)."""
    base = Path(os.environ.get("XDG_CONFIG_HOME") or Path.home() / ".config")
    return base / "rerun" / "analytics.json"


def disable_rerun_analytics(log: Any) -> None:
    """``rerun analytics disable`` unless the switch is already off (a no-op after the first run)."""
    path = analytics_disabled_config()
    try:
        if path.exists() and json.loads(path.read_text()).get("analytics_enabled") is False:
            return
    except (OSError, ValueError):
        pass
    cli = Path(sys.executable).with_name("rerun")
    argv = [str(cli)] if cli.exists() else [sys.executable, "-m", "rerun"]
    try:
        proc = subprocess.run([*argv, "analytics", "disable"], capture_output=True, timeout=30, check=False)
        log.info("rerun analytics disabled", exit_code=proc.returncode, config=str(path))
    except (OSError, subprocess.TimeoutExpired) as e:
        log.warning("could not disable rerun analytics", error=str(e))


# ---------------------------------------------------------------------------------------------------------
# the Rerun side


def open_recording(
    cfg: RobotConfig, record_path: str | None, serve: bool, grpc_port: int, recording_id: str | None = None
) -> tuple[Any, str | None]:
    """A RecordingStream with a file sink and/or a hosted gRPC server on 127.0.0.1; returns (stream, viewer URL)."""
    import rerun as rr

    if not record_path and not serve:
        raise TelemetryError(
            "nothing to log to: give --record FILE.rrd and/or --serve ([telemetry] recording_path/serve)"
        )
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id, send_properties=False)
    sinks: list[Any] = []
    url = None
    if serve:
        sinks.append(
            rr.GrpcServerSink(
                "127.0.0.1", grpc_port, server_memory_limit=f"{cfg.telemetry.memory_limit_mb}MiB", newest_first=False
            )
        )
        url = f"rerun+http://127.0.0.1:{grpc_port}/proxy"
    if record_path:
        path = Path(record_path)
        if not path.parent.exists():
            raise TelemetryError(f"--record {record_path}: directory {path.parent} does not exist")
        sinks.append(rr.FileSink(str(path)))
    try:
        rec.set_sinks(*sinks, default_blueprint=blueprint())
    except Exception as e:  # rerun raises plain exceptions for a taken port or an unwritable file
        raise TelemetryError(f"rerun: cannot open the sinks ({record_path or ''} {url or ''}): {e}") from e
    return rec, url


def blueprint() -> Any:
    """The default layout: camera and plots on the left, the top view on the right, the event log below."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                rrb.Vertical(
                    rrb.Spatial2DView(origin="camera", name="camera"),
                    rrb.TimeSeriesView(origin="plots/phi", name="φ"),
                    rrb.TimeSeriesView(origin="plots/mode", name="mode"),
                ),
                rrb.Vertical(
                    rrb.Spatial3DView(origin="world", name="top view"),
                    rrb.TimeSeriesView(origin="plots/command", name="commands"),
                    rrb.TimeSeriesView(origin="plots/latency", name="latency per frame (ms) vs budget"),
                ),
            ),
            rrb.TextLogView(origin="log", name="events"),
            row_shares=[4, 1],
        ),
        collapse_panels=True,
    )


class TelemetryLogger:
    """Turns messages into Rerun calls on ``rec``, rate-limited per entity. No zenoh here."""

    def __init__(self, rec: Any, cfg: RobotConfig, t0_ns: int) -> None:
        import rerun as rr

        self.rr = rr
        self.rec = rec
        self.cfg = cfg
        self.t0_ns = t0_ns
        self.limit = RateLimiter(cfg.telemetry.entity_rate_hz)
        self.image_limit = RateLimiter(cfg.telemetry.image_rate_hz)
        self.trail_limit = RateLimiter(TRAIL_RATE_HZ)
        self.sends_logged: deque[tuple[int, int]] = deque(maxlen=64)  # CAN leg, logged
        self.budget_ms = cfg.telemetry.latency_budget_ms
        self.truth_trail = Trail()
        self.estimate_trail = Trail()
        self.colors = [bgr_to_rgb(c) for c in cfg.landmark.beacon_colors_bgr]
        self.half_fov_rad = cfg.camera.half_fov_rad
        self.mode = ""
        self.driver_state = ""
        self.goal: tuple[float, float, float] | None = None
        self.health: dict[str, tuple[str, bool]] = {}
        self.logged = 0

    # -- helpers

    def _enabled(self) -> bool:
        return bool(self.rec.is_enabled())

    def _time(self, stamp_ns: int) -> None:
        self.rr.set_time("time", duration=(stamp_ns - self.t0_ns) / 1e9, recording=self.rec)

    def _log(self, entity: str, archetype: Any, *, static: bool = False) -> None:
        self.rec.log(entity, archetype, static=static)
        self.logged += 1

    def _latency(self, entity: str, value: float | None) -> None:
        """A latency sample: every one is logged (never rate-limited)."""
        if value is None or not math.isfinite(value):
            return
        self._log(entity, self.rr.Scalars(value))

    def _scalar(self, entity: str, value: float | None, now_s: float) -> None:
        if value is None or not math.isfinite(value) or not self.limit.allow(entity, now_s):
            return
        self._log(entity, self.rr.Scalars(value))

    def _event(self, text: str, level: str = "INFO") -> None:
        self._log("log/events", self.rr.TextLog(text, level=level))

    # -- static content

    def log_static(self, config_sources: list[str]) -> None:
        """The configuration, the calibration, the landmark and the series styles, once."""
        if not self._enabled():
            return
        rr, cfg = self.rr, self.cfg
        doc = {"sources": config_sources or ["defaults"], "config": config_to_dict(cfg)}
        self._log(
            "config/robot",
            rr.TextDocument("```json\n" + json.dumps(doc, indent=2) + "\n```", media_type=rr.MediaType.MARKDOWN),
            static=True,
        )
        self._log(
            "config/calibration", rr.TextDocument(calibration_text(cfg), media_type=rr.MediaType.MARKDOWN), static=True
        )
        self._log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        from control.camera_map import Landmark

        lm = cfg.landmark
        beacons = Landmark(lm.rho1_m, lm.rho2_m, lm.alpha_rad).beacons
        self._log(
            "world/landmark",
            rr.Points3D(
                [[float(b[0]), float(b[1]), lm.beacon_height_m] for b in beacons],
                radii=lm.beacon_radius_m,
                colors=self.colors,
                labels=["b1", "b2", "b3"],
            ),
            static=True,
        )
        styles = {
            "plots/phi": "φ",
            "plots/log10_phi": "log₁₀ φ",
            "plots/mode": "mode (0 idle 1 hold 2 e-stop 3 e-rotate 4 f2 5 f1 6 done)",
            "plots/xi": "ξ",
            "plots/sigma": "σ",
            "plots/command/forward_mps": "commanded forward (m/s)",
            "plots/command/turn_radps": "commanded turn (rad/s)",
            "plots/driver/sent_forward_mps": "sent on CAN forward (m/s)",
            "plots/driver/sent_turn_radps": "sent on CAN turn (rad/s)",
            "plots/driver/command_age_s": "command age at the driver (s)",
            "plots/latency/bearings_ms": "capture → bearings",
            "plots/latency/pose_ms": "capture → pose",
            "plots/latency/command_ms": "capture → gait command",
            "plots/latency/can_ms": "capture → CAN frame (the driver's first put of the command)",
            "plots/latency/budget_ms": "budget ([telemetry] latency_budget_ms)",
        }
        for entity, name in styles.items():
            self._log(entity, rr.SeriesLines(names=name), static=True)

    # -- per message

    def on_message(self, message: Message, now_s: float) -> None:
        """Dispatch one message (by type) to its logger."""
        if not self._enabled():
            return
        handler = {
            CameraFrame: self.on_frame,
            Bearings: self.on_bearings,
            PoseEstimate: self.on_pose,
            ControllerState: self.on_state,
            GaitCommand: self.on_command,
            DriverStatus: self.on_driver,
            SimTruth: self.on_truth,
            Health: self.on_health,
        }.get(type(message))
        if handler is not None:
            handler(message, now_s)  # type: ignore[operator]

    def on_frame(self, frame: CameraFrame, now_s: float) -> None:
        if not self.image_limit.allow("camera/image", now_s):
            return
        import cv2

        img = np.frombuffer(frame.data, dtype=np.uint8).reshape(frame.height, frame.width, 3)
        small = cv2.resize(img, (frame.width // 2, frame.height // 2), interpolation=cv2.INTER_AREA)
        self._time(frame.capture_stamp_ns)
        self._log("camera/image", self.rr.Image(small, color_model="BGR").compress(jpeg_quality=75))

    def on_bearings(self, b: Bearings, now_s: float) -> None:
        self._time(b.frame_stamp_ns)
        if self.limit.allow("camera/blobs", now_s):
            pts = [[u / 2.0, v / 2.0] for u, v in b.centroids_px]  # the logged image is downsampled 2×
            if b.status == STATUS_OK and b.zeta is not None and len(pts) >= 3:
                labels = [f"b{i + 1} ζ={math.degrees(z):.1f}°" for i, z in enumerate(b.zeta)] + [""] * (len(pts) - 3)
                colors = [*self.colors, *[(200, 200, 200)] * (len(pts) - 3)]
            else:
                labels = [b.status] * len(pts)
                colors = [(255, 255, 0)] * len(pts)
            self._log("camera/blobs", self.rr.Points2D(pts, radii=4.0, labels=labels, colors=colors))
        self._latency("plots/latency/bearings_ms", latency_ms(b.stamp_ns, b.frame_stamp_ns))
        self._latency("plots/latency/budget_ms", self.budget_ms)  # once a frame, beside the hops

    def on_pose(self, p: PoseEstimate, now_s: float) -> None:
        self._time(p.frame_stamp_ns)
        self._latency("plots/latency/pose_ms", latency_ms(p.stamp_ns, p.frame_stamp_ns))
        if not p.valid or p.x_m is None or p.y_m is None or p.theta_rad is None:
            return
        self.estimate_trail.add(p.x_m, p.y_m)
        if self.limit.allow("world/estimate/pose", now_s):
            self._log(
                "world/estimate/pose",
                self.rr.Arrows3D(
                    vectors=[heading_vector(p.theta_rad)], origins=[[p.x_m, p.y_m, 0.0]], colors=[(255, 160, 0)]
                ),
            )
        if self.trail_limit.allow("world/estimate/path", now_s) and len(self.estimate_trail.points) > 1:
            strip = [[x, y, 0.0] for x, y in self.estimate_trail.points]
            self._log("world/estimate/path", self.rr.LineStrips3D([strip], radii=0.004, colors=[(255, 160, 0)]))

    def on_state(self, s: ControllerState, now_s: float) -> None:
        self._time(s.frame_stamp_ns if s.frame_stamp_ns is not None else s.stamp_ns)
        if s.mode != self.mode:
            self._event(f"mode {self.mode or '—'} → {s.mode} (φ = {s.phi}, switches {s.switches})")
            self.mode = s.mode
            self._log("plots/mode", self.rr.Scalars(MODE_CODES.get(s.mode, -1)))
        else:
            self._scalar("plots/mode", float(MODE_CODES.get(s.mode, -1)), now_s)
        self._scalar("plots/phi", s.phi, now_s)
        if s.phi is not None and s.phi > 0:
            self._scalar("plots/log10_phi", math.log10(s.phi), now_s)
        self._scalar("plots/xi", s.xi, now_s)
        self._scalar("plots/sigma", s.sigma, now_s)
        if s.goal is not None and s.goal != self.goal:
            self.goal = s.goal
            gx, gy, gt = s.goal
            self._log(
                "world/goal",
                self.rr.Arrows3D(
                    vectors=[heading_vector(gt)], origins=[[gx, gy, 0.0]], colors=[(0, 255, 0)], labels=["goal"]
                ),
            )
            self._event(f"goal ({gx:.3f}, {gy:.3f}, {gt:.3f}), ζ* = {s.zeta_goal}")

    def on_command(self, c: GaitCommand, now_s: float) -> None:
        self._time(c.stamp_ns)
        self._scalar("plots/command/forward_mps", c.forward_mps, now_s)
        self._scalar("plots/command/turn_radps", c.turn_radps, now_s)
        self._latency("plots/latency/command_ms", latency_ms(c.stamp_ns, c.frame_stamp_ns))

    def on_driver(self, d: DriverStatus, now_s: float) -> None:
        self._time(d.stamp_ns)
        if d.state != self.driver_state:
            level = "WARN" if d.state in ("fault", "deadman") else "INFO"
            self._event(f"driver {self.driver_state or '—'} → {d.state} faults {list(d.faults)}", level)
            self.driver_state = d.state
        self._scalar("plots/driver/sent_forward_mps", d.last_sent_forward_mps, now_s)
        self._scalar("plots/driver/sent_turn_radps", d.last_sent_turn_radps, now_s)
        self._scalar("plots/driver/command_age_s", d.command_age_s, now_s)
        for seq, frame_stamp_ns, sent_ns in d.sends:  # the CAN leg, one sample per command put on the bus
            if (seq, frame_stamp_ns) in self.sends_logged:
                continue
            self.sends_logged.append((seq, frame_stamp_ns))
            self._time(frame_stamp_ns)
            self._latency("plots/latency/can_ms", latency_ms(sent_ns, frame_stamp_ns))

    def on_truth(self, t: SimTruth, now_s: float) -> None:
        self._time(t.stamp_ns)
        self.truth_trail.add(t.x_m, t.y_m)
        if self.limit.allow("world/truth/pose", now_s):
            color = (80, 160, 255) if all(t.visible) else (255, 0, 0)
            self._log(
                "world/truth/pose",
                self.rr.Arrows3D(vectors=[heading_vector(t.theta_rad)], origins=[[t.x_m, t.y_m, 0.0]], colors=[color]),
            )
            self._log(
                "world/truth/fov",
                self.rr.LineStrips3D(
                    [fov_wedge(t.x_m, t.y_m, t.theta_rad, self.half_fov_rad)], radii=0.002, colors=[(120, 120, 120)]
                ),
            )
        if self.trail_limit.allow("world/truth/path", now_s) and len(self.truth_trail.points) > 1:
            strip = [[x, y, 0.0] for x, y in self.truth_trail.points]
            self._log("world/truth/path", self.rr.LineStrips3D([strip], radii=0.004, colors=[(80, 160, 255)]))
        if not all(t.visible):
            if self.limit.allow("log/visibility", now_s):
                self._event(f"beacon outside the field of view (visible {list(t.visible)})", "WARN")

    def on_health(self, h: Health, now_s: float) -> None:
        previous = self.health.get(h.process)
        current = (h.state, h.healthy)
        if previous != current:
            self._time(h.stamp_ns)
            level = "INFO" if h.healthy else "WARN"
            self._event(
                f"{h.process}: {h.state}{'' if h.healthy else ' UNHEALTHY'} {h.status} {h.last_error or ''}", level
            )
            self.health[h.process] = current

    def on_alive(self, process: str, alive: bool) -> None:
        if self._enabled():
            self._time(time.monotonic_ns())
            self._event(f"{process} {'appeared' if alive else 'disappeared'}", "INFO" if alive else "WARN")


def calibration_text(cfg: RobotConfig) -> str:
    """The camera calibration the vision process uses: the file's content if one is named, else [camera]."""
    path = cfg.vision.camera_calibration_path
    if path:
        try:
            return f"camera calibration from `{path}`:\n\n```yaml\n{Path(path).read_text()[:20000]}\n```"
        except OSError as e:
            return f"camera calibration `{path}` could not be read: {e}"
    cam = cfg.camera
    return (
        "camera calibration from the [camera] section (no calibration file):\n\n"
        f"- {cam.width_px}×{cam.height_px} px, fx = {cam.fx_px}, fy = {cam.fy_px} px\n"
        f"- principal point cx = {cam.cx_px}, cy = {cam.cy_px} px\n"
        f"- distortion k1 k2 p1 p2 k3 = {list(cam.distortion)}\n"
        f"- mount height {cam.mount_height_m} m, pitch {cam.mount_pitch_rad} rad, roll {cam.mount_roll_rad} rad\n"
        f"- colour table: `{cfg.vision.color_table_path or 'built from [landmark] beacon_colors_bgr'}`"
    )


# ---------------------------------------------------------------------------------------------------------
# the process

STREAMS = (
    keys.BEARINGS,
    keys.POSE,
    keys.CONTROL_STATE,
    keys.GAIT_COMMAND,
    keys.DRIVER_STATUS,
    keys.SIM_TRUTH,
    keys.HEALTH,
)
"""Everything but the frames, each in a bounded FIFO (telemetry wants every message it can afford)."""


MCAP_FRAMES_POLICY = "every:30"
"""Camera frames kept in an MCAP flight recording: the first, then every 30th seen (1 Hz at 30 Hz). Frames come
from a ring(1) subscription (never a queue of images), so under load some are skipped before the policy."""


def open_flight_recorder(cfg: RobotConfig, path: str, config_sources: list[str]) -> Any:
    """An MCAP flight recorder (runtime.recording) with the run's provenance: the files loaded, the config.

    ``[telemetry] foxglove_channels``: also the Foxglove-schema channels (images, transforms, the landmark, goal
    and trajectories of this configuration; runtime/foxglove.py), so that the file opens in Foxglove as images
    and a 3D scene."""
    from runtime.foxglove import scene_for
    from runtime.recording import Recorder, RecordingError, provenance

    target = Path(path)
    if not target.parent.exists():
        raise TelemetryError(f"--record {path}: directory {target.parent} does not exist")
    files = {
        name: p
        for name, p in (
            ("vision.camera_calibration", cfg.vision.camera_calibration_path),
            ("vision.color_table", cfg.vision.color_table_path),
        )
        if p
    }
    sources = [s for s in config_sources if not s.startswith("--set ")]
    files.update({f"config.{i}": p for i, p in enumerate(sources)})
    try:
        prov = provenance(files, {"graph": config_to_dict(cfg)})
        prov["config_sources"] = list(config_sources)
        foxglove = cfg.telemetry.foxglove_channels
        scene = scene_for(cfg) if foxglove else None
        return Recorder(
            target, provenance=prov, frames_policy=MCAP_FRAMES_POLICY, foxglove=foxglove, foxglove_scene=scene
        )
    except (OSError, ValueError, RecordingError) as e:
        raise TelemetryError(f"--record {path}: {e}") from e


def recorded_key(robot_id: str, stream: keys.Stream[Any], message: Message) -> str:
    """The key a message was published on (health: the publishing process's own key)."""
    if "{process}" in stream.suffix:
        return stream.key(robot_id, message.source)
    return stream.key(robot_id)


def main(node: Node, *, record: str | None, serve: bool, grpc_port: int, config_sources: list[str]) -> int:
    """Log to Rerun (``.rrd`` file and/or live viewer) and/or write an MCAP flight recording (``.mcap``)."""
    cfg = node.config
    disable_rerun_analytics(node.log)
    mcap_path = record if record and record.endswith(".mcap") else None
    rrd_path = None if mcap_path else record
    rec: Any = None
    url = None
    flight: Any = None
    try:
        if rrd_path or serve:
            rec, url = open_recording(cfg, rrd_path, serve, grpc_port)
        if mcap_path:
            flight = open_flight_recorder(cfg, mcap_path, config_sources)
        if rec is None and flight is None:
            raise TelemetryError("nothing to log to: give --record FILE.rrd|FILE.mcap and/or --serve")
    except TelemetryError as e:
        node.fail(str(e), 2)
        return 2
    if url is not None:
        node.log.info("live viewer", url=url, connect=f"rerun {url}")
    if record:
        node.log.info("recording", path=str(Path(record).resolve()), format="mcap" if mcap_path else "rrd")
    t0_ns = time.monotonic_ns()
    logger = TelemetryLogger(rec, cfg, t0_ns) if rec is not None else None
    if logger is not None:
        logger.log_static(config_sources)
    frames = node.subscribe(keys.CAMERA_FRAME, max_age_s=None)  # ring(1): only the newest frame is held
    # a flight recording wants every message: deeper queues than live telemetry needs
    capacity = 1024 if flight is not None else 128
    subs = [(s, node.subscribe(s, max_age_s=None, delivery="fifo", capacity=capacity)) for s in STREAMS]
    alive_events: deque[tuple[str, bool]] = deque(maxlen=256)
    node.watch_alive(lambda p, a: alive_events.append((p, a)))
    node.ready(f"recording to {record}" if record else f"serving {url}")
    period_s = 1.0 / max(cfg.telemetry.entity_rate_hz * 2, 50.0)
    frame_key = keys.CAMERA_FRAME.key(node.robot_id)
    try:
        while node.running:
            loop_start = time.monotonic()
            now_ns = time.monotonic_ns()
            frame = frames.try_recv()
            if frame is not None:
                if logger is not None:
                    logger.on_message(frame, loop_start)
                if flight is not None:
                    flight.record(frame_key, frame, log_time_ns=now_ns)
            for stream, sub in subs:
                for message in sub.drain():
                    if logger is not None:
                        logger.on_message(message, loop_start)
                    if flight is not None:
                        flight.record(recorded_key(node.robot_id, stream, message), message, log_time_ns=now_ns)
            while alive_events and logger is not None:
                logger.on_alive(*alive_events.popleft())
            alive_events.clear()
            if logger is not None:
                node.counters["rerun_logged"] = logger.logged
                node.counters["rate_limited"] = logger.limit.dropped + logger.image_limit.dropped
            if flight is not None:
                node.counters["mcap_recorded"] = sum(flight.counts.values())
            node.heartbeat(healthy=True, status=f"{logger.logged if logger else 0} logs")
            node.wait(max(0.0, period_s - (time.monotonic() - loop_start)))
    finally:
        if rec is not None:
            rec.flush(timeout_sec=10.0)
            rec.disconnect()  # closes the file sink (writes the footer) and the gRPC server
        if flight is not None:
            flight.close()  # writes the summary and the footer
    node.log.info(
        "telemetry stopped",
        logged=logger.logged if logger else 0,
        rate_limited=logger.limit.dropped if logger else 0,
        mcap_recorded=sum(flight.counts.values()) if flight is not None else None,
    )
    return 0
