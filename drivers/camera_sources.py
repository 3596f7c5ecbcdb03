"""Camera sources behind one small interface: ``Camera.read(timeout_s) -> Frame``, chosen by name.

A :class:`Frame` is a BGR image (H, W, 3, uint8) with its capture time on this host's monotonic clock (ns)
and the source's own frame counter. Sources are registered by name in :data:`SOURCES` and imported lazily
by :func:`open_camera`, so a machine without OpenCV's V4L2 backend or without libdc1394 can still use the
others:

=========  =========================================================================================
``v4l2``   UVC/V4L2 camera through ``cv2.VideoCapture(device, cv2.CAP_V4L2)``; size from ``[camera]``,
           frame rate from ``[capture] rate_hz``; the stamp is the driver's buffer timestamp when it is
           on the monotonic clock, else the time ``grab()`` returned
``replay`` a video file or a folder of images (sorted by name), paced at ``rate_hz``, optionally looping;
           the stamp is the time the frame was handed out (a replay has no exposure time of its own)
``sim``    (not in this registry: the simulator's ``SimCamera``, opened by the capture process) renders the
           view from a true pose (incl. pitch and roll) handed in at each tick; the stamp is the true
           pose's stamp. It models what the renderer models, and nothing of a real sensor's timing
``iidc``   FireWire IIDC through libdc1394 (ctypes, :mod:`drivers.iidc`), optional
=========  =========================================================================================

Errors form one tree, so the process can tell a bad configuration from a broken camera::

    CameraError
     +-- CameraConfigError (also ValueError)    unknown source, bad field (names the field)
     +-- CameraUnavailableError                 the device or library cannot be opened here
     +-- CameraReadError                        one frame could not be read or decoded (the next may work)
     |    +-- CameraTimeoutError (also TimeoutError)   no frame within the timeout
     +-- CameraEndOfStreamError                      a replay without looping has shown its last frame

Nothing here knows zenoh: the capture process (runtime/processes/capture.py) publishes the frames.
"""

from __future__ import annotations

import abc
import importlib
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

IMAGE_SUFFIXES = frozenset({".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm", ".webp"})


class CameraError(Exception):
    """Root of the camera errors."""


class CameraConfigError(CameraError, ValueError):
    """The configuration cannot describe a camera: unknown source name, bad field. Names the field."""


class CameraUnavailableError(CameraError):
    """The device, file or library exists in the configuration but cannot be opened here."""


class CameraReadError(CameraError):
    """One frame could not be read or decoded; the camera may still deliver the next."""


class CameraTimeoutError(CameraReadError, TimeoutError):
    """No frame arrived within the timeout."""


class CameraEndOfStreamError(CameraError):
    """A replay without looping has delivered its last frame."""


@dataclass(frozen=True, eq=False)
class Frame:
    """One image: ``image`` (H, W, 3) uint8 BGR, ``stamp_ns`` capture time (time.monotonic_ns clock),
    ``seq`` the source's frame counter (+1 per frame it produced; a jump means frames were lost),
    ``replayed`` true for a frame that was not captured now (a recording played back): everything computed
    from it is marked replayed, and the gait driver refuses replayed commands on a real bus."""

    image: np.ndarray
    stamp_ns: int
    seq: int
    replayed: bool = False

    @property
    def width(self) -> int:
        return int(self.image.shape[1])

    @property
    def height(self) -> int:
        return int(self.image.shape[0])


class Camera(abc.ABC):
    """A source of frames. ``read`` blocks at most ``timeout_s``; ``close`` releases the device."""

    name: str = "camera"

    @abc.abstractmethod
    def read(self, timeout_s: float = 1.0) -> Frame:
        """The next frame; raises CameraTimeoutError, CameraReadError or CameraEndOfStreamError."""

    def close(self) -> None:  # noqa: B027  (optional hook: sources without a device have nothing to release)
        """Release the device (idempotent)."""

    def describe(self) -> str:
        """One line for logs: source and device."""
        return self.name

    def __enter__(self) -> Camera:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True)
class CaptureSettings:
    """What a source needs from the configuration (``[capture]`` and the image size of ``[camera]``)."""

    source: str  # registry name (:data:`SOURCES`)
    device: str = "/dev/video0"  # V4L2 device path or index, or IIDC GUID (hex)
    replay_path: str = ""  # video file or image folder
    rate_hz: float = 30.0  # frame rate (V4L2 request, replay/sim pacing)
    loop_replay: bool = False  # start the replay again after its last frame
    width_px: int = 640  # the calibrated image size: a source delivering another is an error naming these
    height_px: int = 480
    pixel_noise_std: float = 2.0  # the simulated camera's sensor noise (grey levels) ...
    blur_sigma_px: float = 0.6  # ... and optical blur
    section: str = "capture"  # prefixes field names in errors (``capture.device``)

    def __post_init__(self) -> None:
        if not (isinstance(self.rate_hz, int | float) and math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise CameraConfigError(f"{self.section}.rate_hz: expected a frame rate > 0 Hz, got {self.rate_hz!r}")
        for name in ("width_px", "height_px"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise CameraConfigError(f"camera.{name}: expected an image size ≥ 1 px, got {v!r}")

    def field(self, name: str) -> str:
        return f"{self.section}.{name}"


@dataclass(frozen=True)
class SourceContext:
    """What sources take from the process that opens them: ``clock_ns``/``sleep``, time (tests inject a fake
    clock to check pacing without waiting)."""

    clock_ns: Callable[[], int] = time.monotonic_ns
    sleep: Callable[[float], None] = time.sleep


# ------------------------------------------------------------------------------------------------ registry

SOURCES: dict[str, str] = {
    "v4l2": "drivers.camera_sources:V4L2Camera",
    "replay": "drivers.camera_sources:ReplayCamera",
    "iidc": "drivers.iidc:IIDCCamera",
}
"""Source name → ``module:Class``; each class has ``open(settings, context) -> Camera``. Imported lazily.

The simulated camera (``capture.source = "sim"``) is not a driver: it lives with the simulator
(``sim_backend.sim_camera.SimCamera``) and the capture process opens it with the renderer and the true-pose
feed it needs."""

SIMULATED = frozenset({"sim"})
"""Source names the capture process opens from the simulator, not from this registry."""


def source_class(name: str, field_name: str = "capture.source") -> Any:
    """The class registered as ``name``; CameraConfigError naming ``field_name`` if there is none."""
    target = SOURCES.get(name) if isinstance(name, str) else None
    if target is None and name in SIMULATED:
        raise CameraConfigError(
            f"{field_name} = {name!r}: the simulated camera needs a renderer and a true-pose feed from its "
            "process (rhex-servo capture provides both from sim/truth)"
        )
    if target is None:
        raise CameraConfigError(
            f"{field_name}: unknown camera source {name!r} (known: {', '.join(sorted(SOURCES))})"
        )
    module_name, _, class_name = target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as e:
        raise CameraUnavailableError(f"{field_name} = {name!r}: cannot import {module_name}: {e}") from e
    return getattr(module, class_name)


def open_camera(settings: CaptureSettings, context: SourceContext | None = None) -> Camera:
    """Open the source named by ``settings.source``."""
    cls = source_class(settings.source, settings.field("source"))
    camera: Camera = cls.open(settings, context or SourceContext())
    return camera


def check_size(image: np.ndarray, settings: CaptureSettings, what: str) -> None:
    """Raise CameraReadError unless ``image`` is 8-bit 3-channel of the configured size."""
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise CameraReadError(f"{what}: expected 8-bit BGR, got dtype {image.dtype} shape {image.shape}")
    h, w = image.shape[:2]
    if (w, h) != (settings.width_px, settings.height_px):
        raise CameraReadError(
            f"{what}: image size {w}×{h} differs from camera.width_px×height_px "
            f"{settings.width_px}×{settings.height_px}"
        )


class Pacer:
    """Hands out ticks at ``rate_hz`` on a monotonic clock without drift; a late caller is not made to
    catch up (missed ticks are skipped and counted in ``skipped``)."""

    def __init__(self, rate_hz: float, clock_ns: Callable[[], int], sleep: Callable[[float], None]) -> None:
        self.period_ns = round(1e9 / rate_hz)
        self._clock = clock_ns
        self._sleep = sleep
        self._next: int | None = None
        self.skipped = 0

    def wait(self) -> int:
        """Sleep until the next tick; return the tick's time (ns)."""
        now = self._clock()
        if self._next is None:
            self._next = now
        if now - self._next >= self.period_ns:  # more than a period late: skip the missed ticks
            missed = (now - self._next) // self.period_ns
            self.skipped += int(missed)
            self._next += missed * self.period_ns
        if self._next > now:
            self._sleep((self._next - now) / 1e9)
        tick = self._next
        self._next += self.period_ns
        return tick


# ------------------------------------------------------------------------------------------------ v4l2


def choose_stamp_ns(driver_ns: int | None, now_ns: int, max_lag_ns: int) -> int:
    """The capture stamp: the driver's buffer time if it lies in [now − max_lag, now] on our clock, else now.

    V4L2 drivers (uvcvideo) stamp buffers with CLOCK_MONOTONIC at the start of the exposure readout; some
    report nothing or another clock, which this check rejects.
    """
    if driver_ns is not None and now_ns - max_lag_ns <= driver_ns <= now_ns:
        return driver_ns
    return now_ns


class V4L2Camera(Camera):
    """A UVC/V4L2 camera through OpenCV. Delivers the configured size or fails at open."""

    name = "v4l2"

    def __init__(self, capture: Any, settings: CaptureSettings, context: SourceContext) -> None:
        self._cap = capture
        self._settings = settings
        self._clock = context.clock_ns
        self._seq = 0
        self._closed = False
        self._timeout_ms: float | None = None

    @classmethod
    def open(cls, settings: CaptureSettings, context: SourceContext) -> V4L2Camera:
        import cv2

        dev = settings.device.strip()
        if not dev:
            raise CameraConfigError(f"{settings.field('device')}: expected a V4L2 device such as /dev/video0")
        target: int | str = int(dev) if dev.isdigit() else dev
        if isinstance(target, str) and not os.path.exists(target):
            raise CameraUnavailableError(f"{settings.field('device')} = {dev!r}: no such V4L2 device")
        cap = cv2.VideoCapture(target, cv2.CAP_V4L2)
        if not cap.isOpened():
            cap.release()
            raise CameraUnavailableError(
                f"{settings.field('device')} = {dev!r}: OpenCV's V4L2 backend cannot open it "
                "(permissions? in use? not a capture device?)"
            )
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, settings.width_px)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, settings.height_px)
        cap.set(cv2.CAP_PROP_FPS, settings.rate_hz)
        cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)  # latest frame, not a queue of old ones
        w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        if (w, h) != (settings.width_px, settings.height_px):
            cap.release()
            raise CameraUnavailableError(
                f"{settings.field('device')} = {dev!r} delivers {w}×{h}, not camera.width_px×height_px "
                f"{settings.width_px}×{settings.height_px} (the calibrated size)"
            )
        return cls(cap, settings, context)

    def describe(self) -> str:
        s = self._settings
        return f"v4l2 {s.device} {s.width_px}×{s.height_px} @ {s.rate_hz:g} Hz"

    def read(self, timeout_s: float = 1.0) -> Frame:
        import cv2

        timeout_ms = max(1.0, timeout_s * 1000.0)
        if timeout_ms != self._timeout_ms:
            self._cap.set(cv2.CAP_PROP_READ_TIMEOUT_MSEC, timeout_ms)
            self._timeout_ms = timeout_ms
        if not self._cap.grab():
            raise CameraTimeoutError(f"{self._settings.field('device')} = {self._settings.device!r}: no frame "
                                     f"within {timeout_s:g} s")
        now = self._clock()
        pos_ms = float(self._cap.get(cv2.CAP_PROP_POS_MSEC))
        driver_ns = round(pos_ms * 1e6) if pos_ms > 0 else None
        ok, image = self._cap.retrieve()
        if not ok or image is None:
            raise CameraReadError(f"{self._settings.device}: frame could not be decoded")
        check_size(image, self._settings, self._settings.device)
        frame = Frame(image, choose_stamp_ns(driver_ns, now, 500_000_000), self._seq)
        self._seq += 1
        return frame

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._cap.release()


# ------------------------------------------------------------------------------------------------ replay


@dataclass
class _ImageFolder:
    files: list[Path]
    index: int = 0


class ReplayCamera(Camera):
    """A recording: a video file (OpenCV's decoders) or a folder of images sorted by name, paced at rate_hz."""

    name = "replay"

    def __init__(self, settings: CaptureSettings, context: SourceContext, *, folder: _ImageFolder | None,
                 video: Any = None) -> None:
        self._settings = settings
        self._folder = folder
        self._video = video
        self._clock = context.clock_ns
        self._pacer = Pacer(settings.rate_hz, context.clock_ns, context.sleep)
        self._seq = 0
        self._closed = False
        self.loops = 0

    @classmethod
    def open(cls, settings: CaptureSettings, context: SourceContext) -> ReplayCamera:
        raw = settings.replay_path
        if not raw:
            raise CameraConfigError(f"{settings.field('replay_path')}: source 'replay' needs a video file or an "
                                    "image folder")
        path = Path(raw).expanduser()
        if path.is_dir():
            files = sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
            if not files:
                raise CameraConfigError(
                    f"{settings.field('replay_path')} = {raw!r}: no image files "
                    f"({', '.join(sorted(IMAGE_SUFFIXES))}) in this folder"
                )
            return cls(settings, context, folder=_ImageFolder(files))
        if not path.is_file():
            raise CameraConfigError(f"{settings.field('replay_path')} = {raw!r}: no such file or folder")
        import cv2

        video = cv2.VideoCapture(str(path))
        if not video.isOpened():
            video.release()
            raise CameraUnavailableError(
                f"{settings.field('replay_path')} = {raw!r}: OpenCV cannot open this video file"
            )
        return cls(settings, context, folder=None, video=video)

    def describe(self) -> str:
        s = self._settings
        what = f"{len(self._folder.files)} images" if self._folder else "video"
        return f"replay {s.replay_path} ({what}) @ {s.rate_hz:g} Hz{' looping' if s.loop_replay else ''}"

    def _next_image(self) -> tuple[np.ndarray, str]:
        if self._folder is not None:
            f = self._folder
            if f.index >= len(f.files):
                if not self._settings.loop_replay:
                    raise CameraEndOfStreamError(f"{self._settings.replay_path}: last of {len(f.files)} images shown")
                f.index = 0
                self.loops += 1
            path = f.files[f.index]
            f.index += 1
            import cv2

            image = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if image is None:
                raise CameraReadError(f"{path}: cannot read the image")
            return image, str(path)
        import cv2

        ok, image = self._video.read()
        if not ok:
            if not self._settings.loop_replay:
                raise CameraEndOfStreamError(f"{self._settings.replay_path}: end of the video")
            self._video.set(cv2.CAP_PROP_POS_FRAMES, 0)
            self.loops += 1
            ok, image = self._video.read()
            if not ok:
                raise CameraReadError(f"{self._settings.replay_path}: cannot read a frame after rewinding")
        return image, f"{self._settings.replay_path} frame {self._seq}"

    def read(self, timeout_s: float = 1.0) -> Frame:
        self._pacer.wait()
        image, what = self._next_image()
        check_size(image, self._settings, what)
        frame = Frame(np.ascontiguousarray(image), self._clock(), self._seq, replayed=True)
        self._seq += 1
        return frame

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            if self._video is not None:
                self._video.release()
