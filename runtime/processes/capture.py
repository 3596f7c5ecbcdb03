"""The capture process: one camera source (drivers.camera_sources) → CameraFrame on ``camera/frame``.

The source is chosen by name (``[capture] source``, or ``--source``); frames go out through the node's
shared-memory publisher with the source's capture stamp. For the simulated camera (``sim``) this process
subscribes to ``sim/truth`` and renders the view from the first true pose published after each frame tick
— this is how the simulation closes the loop; a stalled sim-robot stalls the camera too.

Health: healthy while frames come; a source timeout makes the heartbeat unhealthy (so systemd's watchdog
restarts a hung camera) and is counted (``camera_timeouts``); unreadable frames are counted
(``read_errors``) and skipped; frames the source lost show as ``frames_lost`` (gaps in its counter). A replay
without looping ends the process with exit code 0 after its last frame.
"""

from __future__ import annotations

import logging

from drivers.camera_sources import (
    Camera,
    CameraConfigError,
    CameraEndOfStreamError,
    CameraReadError,
    CameraTimeoutError,
    CameraUnavailableError,
    SourceContext,
    open_camera,
)
from runtime import keys
from runtime.config import ConfigError
from runtime.messages import SimTruth
from runtime.node import EXIT_ERROR, EXIT_OK, Node
from runtime.processes import wiring
from sim_backend.sim_camera import PoseFeed, SimCamera, TruePose

NAME = "capture"


def truth_feed(node: Node) -> PoseFeed:
    """The simulated camera's input: the first ``sim/truth`` sample published after each call.

    Waiting for the next sample instead of taking the newest one waiting makes the simulated exposure the
    moment the pose held: the frame's stamp is that sample's stamp and the camera adds only its render
    time to the latency (with a 30 Hz camera and 30 Hz truth, taking the newest one would add up to a
    truth period). The camera thus runs at min(``[capture] rate_hz``, ``[sim_robot] truth_rate_hz``).
    """
    sub = node.subscribe(keys.SIM_TRUTH, delivery="ring", capacity=1, max_age_s=0.1)

    def next_pose(timeout_s: float) -> TruePose | None:
        sub.drain()  # published before this exposure
        m: SimTruth | None = sub.recv(timeout_s)
        if m is None:
            return None
        return TruePose(m.x_m, m.y_m, m.theta_rad, m.pitch_rad, m.roll_rad, m.stamp_ns)

    return next_pose


def open_source(node: Node, source: str | None) -> Camera:
    """Open the configured camera; ConfigError for a bad name or field (exit code 2)."""
    settings = wiring.capture_settings(node.config, source)
    try:
        if settings.source == "sim":  # the simulator's camera, with what it needs from this process
            return SimCamera.open(settings, wiring.renderer_factory(node.config)(), truth_feed(node))
        return open_camera(settings, SourceContext())
    except CameraConfigError as e:
        raise ConfigError(f"--source {source}: {e}" if source is not None else f"configuration: {e}") from None


def main(node: Node, source: str | None = None) -> int:
    """Read frames until stopped and publish each one."""
    try:
        camera = open_source(node, source)
    except CameraUnavailableError as e:
        node.fail(str(e), EXIT_ERROR)
        return EXIT_ERROR
    out = node.publisher(keys.CAMERA_FRAME)
    timeout_s = max(0.5, 3.0 / node.config.capture.rate_hz)
    last_seq: int | None = None
    node.log.info("camera open", camera=camera.describe())
    node.ready(camera.describe())
    with camera:
        while node.running:
            try:
                frame = camera.read(timeout_s)
            except CameraTimeoutError as e:
                node.counters["camera_timeouts"] += 1
                node.heartbeat(healthy=False, status=str(e)[:200])
                node.log.every(5.0, "timeout", logging.WARNING, "no frame", error=str(e))
                continue
            except CameraEndOfStreamError as e:
                node.log.info("end of replay", detail=str(e))
                break
            except CameraReadError as e:
                node.counters["read_errors"] += 1
                node.heartbeat(healthy=True, status=f"read error: {e}"[:200])
                node.log.every(1.0, "read", logging.WARNING, "frame skipped", error=str(e))
                continue
            if last_seq is not None and frame.seq > last_seq + 1:
                node.counters["frames_lost"] += frame.seq - last_seq - 1
            last_seq = frame.seq
            out.publish(
                width=frame.width,
                height=frame.height,
                capture_stamp_ns=frame.stamp_ns,
                data=frame.image.tobytes(),
                replayed=frame.replayed,
            )
            node.heartbeat(healthy=True, status=f"frame {frame.seq}")
    return EXIT_OK
