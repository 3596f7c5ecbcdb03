"""The camera drivers end to end: IIDC against a fake libdc1394 compiled here, V4L2 against OpenCV's seam.

IIDC: ``tests/fixtures/fake_dc1394.c`` is built with the system C compiler (skipped, with the reason, where
there is none) and loaded by drivers/iidc.py through ``RHEX_LIBDC1394``; the cameras are opened through the
product's registry (``open_camera`` with source ``iidc``) and read with the driver's own select/dequeue
path, so the ctypes structs and prototypes, the mode and rate choice, the DMA ring handling, the stamps,
the decoding of every supported coding, drops, disconnection and reopening run as on a FireWire bus.

V4L2: against a v4l2loopback device where this machine has one; always against a stand-in for
``cv2.VideoCapture`` (the constructor V4L2Camera calls), which serves scripted frames, stamps, timeouts and
an unplug, so that V4L2Camera's stamping, frame checks, counter and failure paths run.
"""

from __future__ import annotations

import ctypes.util
import fcntl
import itertools
import os
import struct
import threading
import time
from collections import deque
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from drivers import iidc
from drivers.camera_sources import (
    CameraReadError,
    CameraTimeoutError,
    CameraUnavailableError,
    CaptureSettings,
    Frame,
    SourceContext,
    V4L2Camera,
    open_camera,
)
from drivers.iidc import ColorCoding, ColorFilter, IIDCCamera, IIDCCaptureLostError, IIDCDecodeError
from tests.fixtures.fake_dc1394 import BARS_RGB, GUID_0, GUID_1, LOST_IN_RING, QUEUED, FakeDc1394, build_fake_dc1394

W, H = 640, 480


@pytest.fixture(scope="session")
def fake_dc1394_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_fake_dc1394(tmp_path_factory.mktemp("fake_dc1394"))


@pytest.fixture
def fake(fake_dc1394_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[FakeDc1394]:
    """The fake bus, reset, and the driver pointed at it through RHEX_LIBDC1394."""
    monkeypatch.setenv(iidc.LIBRARY_ENV, str(fake_dc1394_path))
    f = FakeDc1394(fake_dc1394_path)
    f.reset()
    yield f
    f.reset()


def iidc_settings(guid: int | None = GUID_0, width: int = W, height: int = H, rate_hz: float = 30.0) -> CaptureSettings:
    return CaptureSettings(source="iidc", device="" if guid is None else f"{guid:#018x}", width_px=width,
                           height_px=height, rate_hz=rate_hz)


def open_iidc(settings: CaptureSettings) -> IIDCCamera:
    cam = open_camera(settings)
    assert isinstance(cam, IIDCCamera)
    return cam


# ------------------------------------------------------------------------------------------------ expectations


def bar_bounds(width: int) -> list[tuple[int, int]]:
    """Column ranges of the fake's 8 bars (bar = x · 8 // width)."""
    xs = np.arange(width) * 8 // width
    return [(int(np.flatnonzero(xs == b)[0]), int(np.flatnonzero(xs == b)[-1]) + 1) for b in range(8)]


def luma(rgb: tuple[int, int, int]) -> int:
    r, g, b = rgb
    return round(0.299 * r + 0.587 * g + 0.114 * b)


def assert_bars(image: np.ndarray, *, grey: bool, tol: int, margin: int) -> None:
    """Every pixel of each bar's interior (``margin`` px from its sides and from the top and bottom) has the
    bar's colour (or its luma for a monochrome coding) within ``tol`` grey levels."""
    h, w = image.shape[:2]
    assert image.shape == (h, w, 3) and image.dtype == np.uint8
    for (x0, x1), rgb in zip(bar_bounds(w), BARS_RGB, strict=True):
        want = np.array([luma(rgb)] * 3 if grey else rgb[::-1], dtype=int)
        inner = image[margin:h - margin, x0 + margin:x1 - margin].astype(int)
        err = np.abs(inner - want).max(axis=(0, 1))
        assert (err <= tol).all(), f"bar {rgb} at x {x0}–{x1}: max error per channel (B, G, R) {err}, want ≤ {tol}"


def solid_rgb8(rgb: tuple[int, int, int], width: int = W, height: int = H) -> bytes:
    return np.tile(np.array(rgb, np.uint8), (height, width, 1)).tobytes()


def bgr_to_uyvy(bgr: np.ndarray) -> bytes:
    """IIDC YUV422 (U Y V Y) of a BGR image: full-range BT.601, each pair's chroma averaged."""
    b, g, r = (bgr[..., i].astype(float) for i in range(3))
    y = 0.299 * r + 0.587 * g + 0.114 * b
    cb = 128 + (b - y) / 1.772
    cr = 128 + (r - y) / 1.402
    u = (cb[:, 0::2] + cb[:, 1::2]) / 2
    v = (cr[:, 0::2] + cr[:, 1::2]) / 2
    out = np.stack([u, y[:, 0::2], v, y[:, 1::2]], axis=-1)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8).tobytes()


def bgr_to_bayer_rggb(bgr: np.ndarray) -> bytes:
    raw = np.empty(bgr.shape[:2], np.uint8)
    raw[0::2, 0::2] = bgr[0::2, 0::2, 2]
    raw[0::2, 1::2] = bgr[0::2, 1::2, 1]
    raw[1::2, 0::2] = bgr[1::2, 0::2, 1]
    raw[1::2, 1::2] = bgr[1::2, 1::2, 0]
    return raw.tobytes()


# ------------------------------------------------------------------------------------------------ IIDC: opening


def test_iidc_opens_through_the_registry_and_configures_the_camera(fake: FakeDc1394) -> None:
    with open_iidc(iidc_settings(rate_hz=30.0)) as cam:
        assert cam.guid == GUID_0
        assert cam.describe() == "iidc 0x00b09d0100a1b2c3 640×480 RGB8"
        assert fake.query(GUID_0, "mode") == 68  # 640×480 RGB8: preferred over YUV422, YUV411, MONO8, MONO16
        assert fake.query(GUID_0, "framerate") == 36  # 30 fps
        assert fake.query(GUID_0, "iso_speed") == 2  # ISO 400
        assert fake.query(GUID_0, "transmitting") == 1
        assert fake.query(GUID_0, "capturing") == 1
        assert fake.query(GUID_0, "dma_buffers") == 4
        assert fake.query(GUID_0, "capture_flags") == 4  # DC1394_CAPTURE_FLAGS_DEFAULT
    assert fake.query(GUID_0, "transmitting") == 0 and fake.query(GUID_0, "capturing") == 0
    assert fake.live_objects() == 0  # context, camera, list and capture all released

    fake.set_supported_modes(GUID_0, [66, 67, 69])  # no RGB8: YUV422 before YUV411 and MONO8
    with open_iidc(iidc_settings(guid=None, rate_hz=20.0)) as cam:  # empty device: the first camera
        assert cam.guid == GUID_0
        assert fake.query(GUID_0, "mode") == 67
        assert fake.query(GUID_0, "framerate") == 35  # 15 fps: the fastest not above 20
    assert fake.live_objects() == 0


def test_iidc_unknown_camera_and_size_are_unavailable_and_release_everything(fake: FakeDc1394) -> None:
    with pytest.raises(CameraUnavailableError, match=r"capture\.device = '0x0000000000001234': no such camera; "
                                                     r"found 0x00b09d0100a1b2c3, 0x00b09d0100a1b2c4"):
        open_camera(iidc_settings(guid=0x1234))
    assert fake.live_objects() == 0
    with pytest.raises(CameraUnavailableError, match=r"800×600: no standard IIDC mode of this size \(camera "
                                                     r"offers 160×120, 320×240, 640×480\)"):
        open_camera(iidc_settings(width=800, height=600))
    assert fake.live_objects() == 0


@pytest.mark.parametrize("function,what", [
    ("dc1394_camera_enumerate", "enumerating cameras"),
    ("dc1394_video_get_mode", "reading the video mode"),
    ("dc1394_video_get_supported_modes", "listing video modes"),
    ("dc1394_video_set_iso_speed", "setting ISO speed 400"),
    ("dc1394_video_set_mode", "setting video mode 68"),
    ("dc1394_video_get_supported_framerates", "listing rates"),
    ("dc1394_video_set_framerate", "setting 30 fps"),
    ("dc1394_capture_setup", "capture setup"),
    ("dc1394_video_set_transmission", "starting transmission"),
])
def test_iidc_a_failing_open_step_is_named_and_leaks_nothing(fake: FakeDc1394, function: str, what: str) -> None:
    fake.fail_next(function, -9)  # DC1394_IOCTL_FAILURE
    with pytest.raises(CameraUnavailableError, match=rf"^iidc: {what}: IOCTL failure$"):
        open_camera(iidc_settings())
    assert fake.live_objects() == 0  # incl. the capture when only the transmission failed
    with open_iidc(iidc_settings()) as cam:  # the camera is not left half set up
        assert fake.deliver(GUID_0) == QUEUED
        assert cam.read(5.0).seq == 0


def test_iidc_no_context_or_camera_handle(fake: FakeDc1394) -> None:
    fake.fail_next("dc1394_new", 0)
    with pytest.raises(CameraUnavailableError, match="dc1394_new failed"):
        open_camera(iidc_settings())
    fake.fail_next("dc1394_camera_new", 0)
    with pytest.raises(CameraUnavailableError, match="cannot open camera 0x00b09d0100a1b2c3"):
        open_camera(iidc_settings())
    assert fake.live_objects() == 0


def test_iidc_library_from_the_environment(fake: FakeDc1394, monkeypatch: pytest.MonkeyPatch,
                                           tmp_path: Path) -> None:
    assert iidc.find_libdc1394() == str(fake.path)
    missing = tmp_path / "libdc1394.so.25"
    monkeypatch.setenv(iidc.LIBRARY_ENV, str(missing))
    with pytest.raises(CameraUnavailableError, match=r"cannot load .*libdc1394\.so\.25 \(\$RHEX_LIBDC1394\)"):
        open_camera(iidc_settings())
    libm = ctypes.util.find_library("m")
    if libm is None:
        pytest.fail("no libm found to stand for a library that is not libdc1394")
    monkeypatch.setenv(iidc.LIBRARY_ENV, libm)
    with pytest.raises(CameraUnavailableError, match="missing dc1394_new: not libdc1394 version 2"):
        open_camera(iidc_settings())
    monkeypatch.delenv(iidc.LIBRARY_ENV)
    monkeypatch.setattr(iidc.ctypes.util, "find_library", lambda name: f"lib{name}.so.25")
    assert iidc.find_libdc1394() == "libdc1394.so.25"  # without the variable: the system's library


# ------------------------------------------------------------------------------------------------ IIDC: decoding


@pytest.mark.parametrize("mode,width,height,grey,tol", [
    (64, 160, 120, False, 2),  # YUV444
    (65, 320, 240, False, 2),  # YUV422
    (66, 640, 480, False, 2),  # YUV411
    (67, 640, 480, False, 2),  # YUV422
    (68, 640, 480, False, 0),  # RGB8
    (69, 640, 480, True, 0),  # MONO8
    (70, 640, 480, True, 0),  # MONO16 (big-endian, 16 significant bits)
])
def test_iidc_standard_modes_decode_to_the_colour_bars(fake: FakeDc1394, mode: int, width: int, height: int,
                                                      grey: bool, tol: int) -> None:
    fake.set_supported_modes(GUID_0, [mode])
    with open_iidc(iidc_settings(width=width, height=height)) as cam:
        assert fake.query(GUID_0, "mode") == mode
        assert fake.deliver(GUID_0) == QUEUED
        frame = cam.read(5.0)
    assert (frame.width, frame.height, frame.seq) == (width, height, 0)
    assert_bars(frame.image, grey=grey, tol=tol, margin=0)


@pytest.mark.parametrize("coding,color_filter,width,height", [
    (ColorCoding.RAW8, ColorFilter.RGGB, 640, 480),
    (ColorCoding.RAW8, ColorFilter.GBRG, 640, 480),
    (ColorCoding.RAW8, ColorFilter.GRBG, 640, 480),
    (ColorCoding.RAW8, ColorFilter.BGGR, 640, 480),
    (ColorCoding.RAW16, ColorFilter.GBRG, 320, 240),
    (ColorCoding.RGB16, ColorFilter.RGGB, 320, 240),
])
def test_iidc_format7_is_kept_and_bayer_frames_are_demosaiced(fake: FakeDc1394, coding: ColorCoding,
                                                              color_filter: ColorFilter, width: int,
                                                              height: int) -> None:
    fake.set_format7(GUID_1, width, height, coding, color_filter)
    with open_iidc(iidc_settings(guid=GUID_1, width=width, height=height)) as cam:
        assert fake.query(GUID_1, "mode") == 88  # left in Format 7 mode 0
        assert cam.describe() == f"iidc 0x00b09d0100a1b2c4 {width}×{height} Format 7 mode 88"
        assert fake.deliver(GUID_1) == QUEUED
        frame = cam.read(5.0)
    assert_bars(frame.image, grey=False, tol=1, margin=2)  # the bars' edges are interpolated


def test_iidc_raw_frame_without_a_bayer_pattern_is_a_read_error(fake: FakeDc1394) -> None:
    """A Format 7 RAW8 camera that does not report its colour filter (IIDC < 1.31) gives color_filter 0."""
    fake.set_format7(GUID_1, W, H, ColorCoding.RAW8, 0)
    with open_iidc(iidc_settings(guid=GUID_1)) as cam:
        assert fake.deliver(GUID_1) == QUEUED
        with pytest.raises(IIDCDecodeError, match="unknown Bayer pattern 0"):
            cam.read(5.0)
        assert fake.query(GUID_1, "held") == 0  # the buffer went back to the ring


def test_iidc_frame_of_another_size_is_refused_naming_the_fields(fake: FakeDc1394) -> None:
    fake.set_format7(GUID_1, 320, 240, ColorCoding.MONO8, 0)
    with open_iidc(iidc_settings(guid=GUID_1)) as cam:
        assert fake.deliver(GUID_1) == QUEUED
        with pytest.raises(CameraReadError, match=r"image size 320×240 differs from camera\.width_px×height_px "
                                                  r"640×480"):
            cam.read(5.0)


# ------------------------------------------------------------------------------------------------ IIDC: frames


@pytest.mark.parametrize("frames_behind", [False, True], ids=["juju", "video1394"])
def test_iidc_hands_out_the_newest_frame_and_counts_the_skipped_ones(fake: FakeDc1394, frames_behind: bool) -> None:
    """juju (libdc1394's Linux backend) reports frames_behind = 0; the old video1394 backend counted them."""
    fake.set_supported_modes(GUID_0, [68])
    fake.report_frames_behind(GUID_0, frames_behind)
    colours = [(200, 0, 0), (0, 200, 0), (0, 0, 200), (200, 200, 0), (0, 200, 200)]
    with open_iidc(iidc_settings()) as cam:
        fake.set_image(GUID_0, solid_rgb8(colours[0]))
        assert fake.deliver(GUID_0) == QUEUED
        first = cam.read(5.0)
        for c in colours[1:4]:  # three frames wait in the ring before the next read
            fake.set_image(GUID_0, solid_rgb8(c))
            assert fake.deliver(GUID_0) == QUEUED
        newest = cam.read(5.0)
        fake.set_image(GUID_0, solid_rgb8(colours[4]))
        assert fake.deliver(GUID_0) == QUEUED
        after = cam.read(5.0)
        assert cam.dropped == 2
        assert fake.query(GUID_0, "dequeued") == 5 and fake.query(GUID_0, "held") == 0
    assert [f.seq for f in (first, newest, after)] == [0, 3, 4]  # the gap is the two skipped frames
    for f, c in zip((first, newest, after), (colours[0], colours[3], colours[4]), strict=True):
        np.testing.assert_array_equal(f.image[0, 0], c[::-1])
        assert (f.image == f.image[0, 0]).all()


def test_iidc_a_full_ring_loses_frames_the_driver_cannot_see(fake: FakeDc1394) -> None:
    """With 4 DMA buffers and 6 frames unread, the camera's last 2 never reach the ring (the ring keeps the
    oldest); the driver hands out the newest it has and counts the 3 older ones it skipped."""
    with open_iidc(iidc_settings()) as cam:
        results = [fake.deliver(GUID_0) for _ in range(6)]
        assert results == [QUEUED] * 4 + [LOST_IN_RING] * 2
        frame = cam.read(5.0)
        assert (frame.seq, cam.dropped) == (3, 3)
        assert fake.query(GUID_0, "lost_in_ring") == 2
        assert fake.deliver(GUID_0) == QUEUED  # the ring has room again
        assert cam.read(5.0).seq == 4


def test_iidc_read_times_out_without_a_frame_and_wakes_when_one_arrives(fake: FakeDc1394) -> None:
    with open_iidc(iidc_settings()) as cam:
        with pytest.raises(CameraTimeoutError, match=r"iidc 0x00b09d0100a1b2c3: no frame within 0\.05 s") as e:
            cam.read(0.05)
        assert not isinstance(e.value, IIDCCaptureLostError)
        timer = threading.Timer(0.05, fake.deliver, args=(GUID_0,))
        timer.start()
        try:
            frame = cam.read(10.0)  # waits on the capture file descriptor until the frame is in the ring
        finally:
            timer.join()
        assert frame.seq == 0
        assert_bars(frame.image, grey=False, tol=0, margin=0)


def _read_bounds(cam: IIDCCamera) -> tuple[Frame, int, int, int, int]:
    """A frame and the monotonic and wall-clock readings (ns) just before and just after the read."""
    mono_b, real_b = time.monotonic_ns(), time.time_ns()
    frame = cam.read(5.0)
    real_a, mono_a = time.time_ns(), time.monotonic_ns()
    return frame, mono_b, real_b, real_a, mono_a


def test_iidc_stamps_come_from_the_frame_timestamp_on_the_monotonic_clock(fake: FakeDc1394) -> None:
    with open_iidc(iidc_settings()) as cam:
        base_us = time.time_ns() // 1000 - 300_000  # 0.3 s ago, then one frame every 33 ms
        stamps = []
        for i in range(5):
            ts_us = base_us + 33_333 * i
            assert fake.deliver(GUID_0, ts_us) == QUEUED
            frame, mono_b, real_b, real_a, mono_a = _read_bounds(cam)
            # stamp = monotonic now − (wall clock now − timestamp), both "now"s read inside read()
            assert mono_b - real_a + ts_us * 1000 <= frame.stamp_ns <= mono_a - real_b + ts_us * 1000
            assert frame.stamp_ns < mono_b  # the exposure, well before the read
            stamps.append(frame.stamp_ns)
        assert all(b > a for a, b in itertools.pairwise(stamps))


@pytest.mark.parametrize("case", ["no stamp", "in the future", "10 s old"])
def test_iidc_implausible_stamps_fall_back_to_the_dequeue_time(fake: FakeDc1394, case: str) -> None:
    """0 is what libdc1394 gives without a stamp (before 2.2, or when the bus cycle timer cannot be read)."""
    now_us = time.time_ns() // 1000
    ts_us = {"no stamp": 0, "in the future": now_us + 10_000_000, "10 s old": now_us - 10_000_000}[case]
    with open_iidc(iidc_settings()) as cam:
        assert fake.deliver(GUID_0, ts_us) == QUEUED
        frame, mono_b, _, _, mono_a = _read_bounds(cam)
    assert mono_b <= frame.stamp_ns <= mono_a


# ------------------------------------------------------------------------------------------------ IIDC: unplug


def test_iidc_unplug_is_a_lost_capture_and_reopening_recovers(fake: FakeDc1394) -> None:
    """No reconnection in the driver: after an unplug every read raises IIDCCaptureLostError (a
    CameraTimeoutError: the capture process turns unhealthy and systemd's watchdog restarts it); the restart
    cannot open the camera while it is away, and opens it again once it is back."""
    cam = open_iidc(iidc_settings())
    try:
        assert fake.deliver(GUID_0) == QUEUED
        assert cam.read(5.0).seq == 0
        assert fake.deliver(GUID_0) == QUEUED  # in the ring when the cable is pulled
        fake.set_present(GUID_0, False)
        assert fake.deliver(GUID_0) == -2  # nothing arrives from an unplugged camera
        assert cam.read(5.0).seq == 1  # what reached the ring is still handed out
        for _ in range(2):
            with pytest.raises(IIDCCaptureLostError, match=r"iidc 0x00b09d0100a1b2c3: dequeue failed \(Generic "
                                                           r"failure\): camera unplugged or bus reset\?") as e:
                cam.read(5.0)
            assert isinstance(e.value, CameraTimeoutError)
    finally:
        cam.close()
    cam.close()  # idempotent
    assert fake.live_objects() == 0

    with pytest.raises(CameraUnavailableError, match=r"no such camera; found 0x00b09d0100a1b2c4$"):
        open_camera(iidc_settings())
    fake.set_present(GUID_1, False)
    with pytest.raises(CameraUnavailableError, match="no IIDC camera on the FireWire bus"):
        open_camera(iidc_settings())
    assert fake.live_objects() == 0

    fake.set_present(GUID_0, True)
    with open_iidc(iidc_settings()) as again:
        assert fake.deliver(GUID_0) == QUEUED
        frame = again.read(5.0)
    assert frame.seq == 0  # a new camera object: its own counter
    assert_bars(frame.image, grey=False, tol=0, margin=0)
    assert fake.live_objects() == 0


# ------------------------------------------------------------------------------------------------ IIDC → vision


@pytest.fixture(scope="module")
def beacon_scene() -> tuple[Any, Any]:
    from sim_backend.render import Renderer, color_samples
    from vision.color_lut import build_color_table
    from vision.pipeline import BeaconPipeline

    renderer = Renderer()
    return renderer, BeaconPipeline(renderer.camera.calibration(), build_color_table(color_samples(renderer)))


@pytest.mark.parametrize("coding", ["YUV422", "RAW8 RGGB"])
def test_iidc_frames_give_bearings_through_the_beacon_pipeline(fake: FakeDc1394, beacon_scene: tuple[Any, Any],
                                                               coding: str) -> None:
    from control.camera_map import wrap_angle
    from sim_backend.render import Disturbance
    from vision.pipeline import Status

    renderer, pipeline = beacon_scene
    q = (0.9, -3.0, float(np.arctan2(0.9, 3.0)) + 0.08)
    rendered = renderer.render(q, Disturbance(light_gain=0.9), seed=3)
    if coding == "YUV422":
        guid, raw = GUID_0, bgr_to_uyvy(rendered.image)
        fake.set_supported_modes(GUID_0, [67])
    else:
        guid, raw = GUID_1, bgr_to_bayer_rggb(rendered.image)
    fake.set_image(guid, raw)
    with open_iidc(iidc_settings(guid=guid)) as cam:
        assert fake.deliver(guid) == QUEUED
        frame = cam.read(5.0)
    result = pipeline(frame.image, name=cam.describe())
    assert result.status is Status.OK, result.detail
    assert result.zeta is not None
    err_deg = np.degrees(np.abs(wrap_angle(result.zeta - rendered.zeta_true)))
    assert err_deg.max() < 0.2, f"bearing errors {err_deg} deg"
    np.testing.assert_allclose(result.centroids_px, rendered.centroids_px, atol=1.5)


# ------------------------------------------------------------------------------------------------ V4L2 stand-in


class FakeV4L2Device:
    """A UVC camera as OpenCV's V4L2 backend presents it. ``video_capture`` stands for ``cv2.VideoCapture``;
    the test queues what the next ``grab()`` calls see: a frame (BGR image or None for one that cannot be
    decoded, and the driver's buffer time as CAP_PROP_POS_MSEC gives it) or a timeout; ``plugged = False``
    makes every grab fail, as OpenCV does once the device is gone."""

    def __init__(self, *, opens: bool = True, size: tuple[int, int] | None = None) -> None:
        self.opens = opens
        self.size = size  # what the camera delivers whatever is asked; None: what is asked
        self.plugged = True
        self.events: deque[tuple[np.ndarray | None, float] | None] = deque()
        self.captures: list[FakeCapture] = []

    def video_capture(self, target: int | str, api: int = cv2.CAP_ANY) -> FakeCapture:
        cap = FakeCapture(self, target, api)
        self.captures.append(cap)
        return cap

    def frame(self, image: np.ndarray | None, pos_ms: float = 0.0) -> None:
        self.events.append((image, pos_ms))

    def timeout(self) -> None:
        self.events.append(None)


class FakeCapture:
    def __init__(self, device: FakeV4L2Device, target: int | str, api: int) -> None:
        self.device, self.target, self.api = device, target, api
        self.sets: list[tuple[int, float]] = []
        self.props: dict[int, float] = {}
        self.released = 0
        self.grabs = 0
        self._opened = device.opens and device.plugged
        self._pending: np.ndarray | None = None
        self._pos_ms = 0.0

    def isOpened(self) -> bool:
        return self._opened

    def set(self, prop: int, value: float) -> bool:
        self.sets.append((prop, float(value)))
        self.props[prop] = float(value)
        return True

    def get(self, prop: int) -> float:
        size = self.device.size
        if prop == cv2.CAP_PROP_FRAME_WIDTH and size is not None:
            return float(size[0])
        if prop == cv2.CAP_PROP_FRAME_HEIGHT and size is not None:
            return float(size[1])
        if prop == cv2.CAP_PROP_POS_MSEC:
            return self._pos_ms
        return self.props.get(prop, 0.0)

    def grab(self) -> bool:
        self.grabs += 1
        if not self._opened or not self.device.plugged or not self.device.events:
            return False
        event = self.device.events.popleft()
        if event is None:
            return False
        self._pending, self._pos_ms = event
        return True

    def retrieve(self) -> tuple[bool, np.ndarray | None]:
        image, self._pending = self._pending, None
        return image is not None, image

    def release(self) -> None:
        self.released += 1
        self._opened = False


class ManualClock:
    def __init__(self, now_ns: int) -> None:
        self.now_ns = now_ns

    def __call__(self) -> int:
        return self.now_ns


@pytest.fixture
def v4l2_dev(monkeypatch: pytest.MonkeyPatch) -> FakeV4L2Device:
    dev = FakeV4L2Device()
    monkeypatch.setattr(cv2, "VideoCapture", dev.video_capture)
    return dev


def v4l2_settings(device: str, width: int = W, height: int = H) -> CaptureSettings:
    return CaptureSettings(source="v4l2", device=device, width_px=width, height_px=height, rate_hz=30.0)


def picture(seed: int, width: int = W, height: int = H) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (height, width, 3), dtype=np.uint8)


def test_v4l2_open_asks_for_the_configured_stream(v4l2_dev: FakeV4L2Device, tmp_path: Path) -> None:
    node = tmp_path / "video0"
    node.touch()
    with open_camera(v4l2_settings(str(node))) as cam:
        assert isinstance(cam, V4L2Camera)
        cap = v4l2_dev.captures[-1]
        assert (cap.target, cap.api) == (str(node), cv2.CAP_V4L2)
        assert cap.sets == [(cv2.CAP_PROP_FRAME_WIDTH, 640.0), (cv2.CAP_PROP_FRAME_HEIGHT, 480.0),
                            (cv2.CAP_PROP_FPS, 30.0), (cv2.CAP_PROP_BUFFERSIZE, 1.0)]
        assert cam.describe() == f"v4l2 {node} 640×480 @ 30 Hz"
    assert cap.released == 1
    with open_camera(v4l2_settings("2")):
        assert v4l2_dev.captures[-1].target == 2  # an index, not a path


def test_v4l2_open_refuses_a_device_it_cannot_use(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    node = tmp_path / "video0"
    node.touch()
    closed = FakeV4L2Device(opens=False)
    monkeypatch.setattr(cv2, "VideoCapture", closed.video_capture)
    with pytest.raises(CameraUnavailableError, match="OpenCV's V4L2 backend cannot open it"):
        open_camera(v4l2_settings(str(node)))
    assert closed.captures[-1].released == 1
    small = FakeV4L2Device(size=(320, 240))
    monkeypatch.setattr(cv2, "VideoCapture", small.video_capture)
    with pytest.raises(CameraUnavailableError, match=r"delivers 320×240, not camera\.width_px×height_px 640×480"):
        open_camera(v4l2_settings(str(node)))
    assert small.captures[-1].released == 1


def test_v4l2_stamps_use_the_buffer_time_when_it_is_on_the_monotonic_clock(v4l2_dev: FakeV4L2Device) -> None:
    clock = ManualClock(50_000_000_000)
    cam = open_camera(v4l2_settings("0"), SourceContext(clock_ns=clock))
    wall_ms = time.time_ns() / 1e6
    v4l2_dev.frame(picture(1), pos_ms=49_970.0)  # 30 ms before the grab returned: the driver's stamp
    v4l2_dev.frame(picture(2), pos_ms=49_990.0)
    v4l2_dev.frame(picture(3), pos_ms=0.0)  # no stamp
    v4l2_dev.frame(picture(4), pos_ms=wall_ms)  # another clock (wall clock): far in the future
    v4l2_dev.frame(picture(5), pos_ms=49_000.0)  # 1 s old: not this frame's
    stamps = []
    for _ in range(5):
        stamps.append(cam.read(0.25).stamp_ns)
        clock.now_ns += 5_000_000
    assert stamps == [49_970_000_000, 49_990_000_000, 50_010_000_000, 50_015_000_000, 50_020_000_000]
    cap = v4l2_dev.captures[-1]
    timeouts = [v for p, v in cap.sets if p == cv2.CAP_PROP_READ_TIMEOUT_MSEC]
    assert timeouts == [250.0]  # set once, not per read
    v4l2_dev.frame(picture(6), pos_ms=50_024.0)
    assert cam.read(1.0).stamp_ns == 50_024_000_000
    assert [v for p, v in cap.sets if p == cv2.CAP_PROP_READ_TIMEOUT_MSEC] == [250.0, 1000.0]
    cam.close()


def test_v4l2_frames_pass_through_and_bad_ones_are_read_errors(v4l2_dev: FakeV4L2Device) -> None:
    """OpenCV converts the camera's YUYV/MJPG to BGR; the driver hands that on unchanged and refuses what is
    not 8-bit BGR of the calibrated size. ``seq`` counts the frames handed out; a timeout or an undecodable
    frame is an error for the capture process to count, not a gap."""
    cam = open_camera(v4l2_settings("0"))
    good = [picture(i) for i in range(3)]
    v4l2_dev.frame(good[0])
    v4l2_dev.timeout()
    v4l2_dev.frame(None)  # grabbed, cannot be decoded
    v4l2_dev.frame(np.zeros((H, W, 2), np.uint8))  # raw YUYV, as with CAP_PROP_CONVERT_RGB off
    v4l2_dev.frame(picture(9, width=320, height=240))
    v4l2_dev.frame(good[1])
    v4l2_dev.frame(good[2])
    first = cam.read(0.1)
    with pytest.raises(CameraTimeoutError, match=r"capture\.device = '0': no frame within 0\.1 s"):
        cam.read(0.1)
    with pytest.raises(CameraReadError, match="0: frame could not be decoded"):
        cam.read(0.1)
    with pytest.raises(CameraReadError, match=r"expected 8-bit BGR, got dtype uint8 shape \(480, 640, 2\)"):
        cam.read(0.1)
    with pytest.raises(CameraReadError, match="image size 320×240 differs"):
        cam.read(0.1)
    rest = [cam.read(0.1), cam.read(0.1)]
    cam.close()
    assert [f.seq for f in (first, *rest)] == [0, 1, 2]
    for f, img in zip((first, *rest), good, strict=True):
        np.testing.assert_array_equal(f.image, img)
        assert not f.replayed


def test_v4l2_unplug_times_out_and_reopening_recovers(v4l2_dev: FakeV4L2Device, tmp_path: Path) -> None:
    """No reconnection in the driver: an unplugged camera only times out (the capture process turns unhealthy
    and systemd's watchdog restarts it); the restart fails while the device node is gone and succeeds after."""
    node = tmp_path / "video0"
    node.touch()
    cam = open_camera(v4l2_settings(str(node)))
    v4l2_dev.frame(picture(1))
    v4l2_dev.frame(picture(2))
    assert cam.read(0.1).seq == 0
    v4l2_dev.plugged = False
    node.unlink()
    for _ in range(2):
        with pytest.raises(CameraTimeoutError, match="no frame within"):
            cam.read(0.1)
    cam.close()
    cam.close()
    assert v4l2_dev.captures[0].released == 1
    with pytest.raises(CameraUnavailableError, match="no such V4L2 device"):
        open_camera(v4l2_settings(str(node)))
    node.touch()
    v4l2_dev.plugged = True
    v4l2_dev.events.clear()  # the frame queued before the unplug is gone with the old stream
    with open_camera(v4l2_settings(str(node))) as again:
        v4l2_dev.frame(picture(3))
        frame = again.read(0.1)
    assert frame.seq == 0 and len(v4l2_dev.captures) == 2
    np.testing.assert_array_equal(frame.image, picture(3))


# ------------------------------------------------------------------------------------------------ v4l2loopback

_PTR = ctypes.sizeof(ctypes.c_void_p)
_V4L2_FORMAT_SIZE = 2 * 4 + 200 if _PTR == 8 else 4 + 200  # struct v4l2_format: type, (padding), 200-byte union
VIDIOC_QUERYCAP = (2 << 30) | (104 << 16) | (ord("V") << 8) | 0
VIDIOC_S_FMT = (3 << 30) | (_V4L2_FORMAT_SIZE << 16) | (ord("V") << 8) | 5
V4L2_BUF_TYPE_VIDEO_OUTPUT = 2
V4L2_FIELD_NONE = 1
V4L2_COLORSPACE_SRGB = 8
V4L2_PIX_FMT_YUYV = int.from_bytes(b"YUYV", "little")


def v4l2loopback_devices() -> list[Path]:
    """/dev/video* nodes whose driver (VIDIOC_QUERYCAP) is v4l2loopback and that this user can open."""
    found = []
    for node in sorted(Path("/dev").glob("video*")):
        try:
            fd = os.open(node, os.O_RDWR | os.O_NONBLOCK)
        except OSError:
            continue
        try:
            cap = bytearray(104)
            fcntl.ioctl(fd, VIDIOC_QUERYCAP, cap)
        except OSError:
            continue
        finally:
            os.close(fd)
        if bytes(cap[:16]).split(b"\0")[0] == b"v4l2 loopback":
            found.append(node)
    return found


def test_v4l2_against_v4l2loopback() -> None:
    """Frames written to a v4l2loopback device as YUYV come out of V4L2Camera as OpenCV decodes them, with
    stamps on the monotonic clock. Needs ``modprobe v4l2loopback`` (and access to the device node)."""
    devices = v4l2loopback_devices()
    if not devices:
        pytest.skip("no v4l2loopback device here (modprobe v4l2loopback): V4L2 tested against the "
                    "cv2.VideoCapture stand-in only")
    node = devices[0]
    packed = np.random.default_rng(7).integers(16, 240, (H, W // 2, 4), dtype=np.uint8)  # Y0 U Y1 V per pair
    expected = cv2.cvtColor(packed.reshape(H, W, 2), cv2.COLOR_YUV2BGR_YUYV)  # what OpenCV's backend does
    fd = os.open(node, os.O_RDWR)
    stop = threading.Event()
    try:
        fmt = bytearray(_V4L2_FORMAT_SIZE)
        struct.pack_into("=I", fmt, 0, V4L2_BUF_TYPE_VIDEO_OUTPUT)
        struct.pack_into("=12I", fmt, _V4L2_FORMAT_SIZE - 200, W, H, V4L2_PIX_FMT_YUYV, V4L2_FIELD_NONE, W * 2,
                         W * H * 2, V4L2_COLORSPACE_SRGB, 0, 0, 0, 0, 0)
        fcntl.ioctl(fd, VIDIOC_S_FMT, fmt)
        data = packed.tobytes()

        def produce() -> None:
            while not stop.is_set():
                os.write(fd, data)
                stop.wait(1 / 30)

        writer = threading.Thread(target=produce, daemon=True)
        writer.start()
        try:
            t0 = time.monotonic_ns()
            with open_camera(v4l2_settings(str(node))) as cam:
                frames = [cam.read(5.0) for _ in range(5)]
            t1 = time.monotonic_ns()
        finally:
            stop.set()
            writer.join(5.0)
    finally:
        os.close(fd)
    assert [f.seq for f in frames] == [0, 1, 2, 3, 4]
    for f in frames:
        assert t0 <= f.stamp_ns <= t1
        assert np.abs(f.image.astype(int) - expected).max() <= 2
    assert all(b.stamp_ns > a.stamp_ns for a, b in itertools.pairwise(frames))
