"""The simulated camera: a camera source (``drivers.camera_sources.Camera``) that renders the landmark
(:mod:`sim_backend.render`) from the simulated robot's true pose.

At each tick of ``[capture] rate_hz`` it takes a true pose (incl. pitch and roll) from a feed the capture
process provides (the first ``sim/truth`` sample after the tick) and renders it with the configured sensor
noise and blur; the frame's stamp is the true pose's stamp. It models what the renderer models, and nothing
of a real sensor's timing (no exposure time, no rolling shutter, no frame drops).

It lives with the simulator, not with the drivers: the drivers know nothing of the simulation.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from drivers.camera_sources import (
    Camera,
    CameraConfigError,
    CameraTimeoutError,
    CaptureSettings,
    Frame,
    Pacer,
    SourceContext,
)
from sim_backend.render import Disturbance, Renderer


@dataclass(frozen=True)
class TruePose:
    """The simulated robot's true state as the camera needs it: pose (m, m, rad), camera pitch and roll
    disturbances (rad, body frame as in sim_backend.camera_model), and the monotonic stamp (ns) it held at."""

    x_m: float
    y_m: float
    theta_rad: float
    pitch_rad: float
    roll_rad: float
    stamp_ns: int


PoseFeed = Callable[[float], TruePose | None]
"""``feed(timeout_s)`` → the true pose of the simulated exposure (the capture process gives the first one
published after the call), waiting up to ``timeout_s``; None if none came."""


class SimCamera(Camera):
    """The simulated camera: at each tick of ``rate_hz``, renders the landmark from the pose feed's true pose.

    The render uses the pose's pitch and roll as camera disturbances and the configured sensor noise and
    blur; the noise pattern changes with every frame (``seed`` = frame counter). The frame's stamp is the
    true pose's stamp, so downstream latency and staleness are measured from the moment the pose held.
    """

    name = "sim"

    def __init__(self, renderer: Renderer, feed: PoseFeed, settings: CaptureSettings, context: SourceContext) -> None:
        self.renderer = renderer
        self._feed = feed
        self._settings = settings
        self._pacer = Pacer(settings.rate_hz, context.clock_ns, context.sleep)
        self._seq = 0

    @classmethod
    def open(
        cls, settings: CaptureSettings, renderer: Renderer, feed: PoseFeed, context: SourceContext | None = None
    ) -> SimCamera:
        """The camera for ``settings``; CameraConfigError if the renderer's image size is not the configured one."""
        w, h = renderer.camera.size
        if (w, h) != (settings.width_px, settings.height_px):
            raise CameraConfigError(
                f"camera.width_px×height_px {settings.width_px}×{settings.height_px}: the renderer's camera is {w}×{h}"
            )
        return cls(renderer, feed, settings, context or SourceContext())

    def describe(self) -> str:
        c = self.renderer.camera
        return f"sim {c.width_px}×{c.height_px} fx {c.fx_px:g} px @ {self._settings.rate_hz:g} Hz"

    def read(self, timeout_s: float = 1.0) -> Frame:
        self._pacer.wait()
        pose = self._feed(timeout_s)
        if pose is None:
            raise CameraTimeoutError(f"sim: no fresh true pose within {timeout_s:g} s (is sim-robot running?)")
        dist = Disturbance(
            roll_rad=pose.roll_rad,
            pitch_rad=pose.pitch_rad,
            noise_sigma=self._settings.pixel_noise_std,
            blur_sigma_px=self._settings.blur_sigma_px,
        )
        rendered = self.renderer.render((pose.x_m, pose.y_m, pose.theta_rad), dist, seed=self._seq)
        frame = Frame(rendered.image, pose.stamp_ns, self._seq)
        self._seq += 1
        return frame
