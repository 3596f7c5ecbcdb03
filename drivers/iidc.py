"""FireWire IIDC cameras through libdc1394 (ctypes), and the pure decoding of their raw frames to BGR.

The camera part is optional: it loads ``libdc1394`` at open time (Debian/Ubuntu package ``libdc1394-25``)
and fails with :class:`~drivers.camera_sources.CameraUnavailableError` naming that package if it is absent.
The environment variable ``RHEX_LIBDC1394`` (:data:`LIBRARY_ENV`) names the library to load instead of
searching for it: a path (a build in /opt, the fake libdc1394 the tests compile) or a soname.
The decoding part (:func:`decode_frame`) is pure numpy/OpenCV and independent of the library:

=============  ===========================================================================================
MONO8          grey → BGR
RAW8           Bayer mosaic (RGGB, GBRG, GRBG, BGGR: the colours of the top-left 2×2 cell, row by row) →
               BGR by OpenCV's bilinear demosaicing
YUV411         ``U Y Y V Y Y`` per 4 pixels (IIDC order)
YUV422         ``U Y V Y`` (UYVY, IIDC's default) or ``Y U Y V`` (YUYV) per 2 pixels
YUV444         ``U Y V`` per pixel
RGB8           R G B per pixel
MONO16, RAW16  16-bit big-endian (IIDC) unless ``little_endian``; shifted down to 8 bits by ``data_depth``
RGB16          16-bit R G B per pixel, as MONO16
=============  ===========================================================================================

YUV is full-range YCbCr with the BT.601 matrix, as libdc1394's own conversions use it (R = Y + 1.402 V′,
G = Y − 0.344 U′ − 0.714 V′, B = Y + 1.772 U′, U′ = U − 128, V′ = V − 128); chroma shared by 2 (4:2:2) or 4
(4:1:1) pixels is repeated for each of them, as libdc1394 does.

Camera selection: ``[capture] device`` is the camera's GUID in hex (``0x00b09d0100a1b2c3``), or empty for
the first camera on the bus. A standard (Format 0–2) mode of the configured image size is chosen, preferring
RGB8, then YUV422, YUV444, YUV411, MONO8, MONO16; the frame rate is the fastest standard rate not above
``[capture] rate_hz``. A camera already put into a Format 7 mode (e.g. a RAW8 Bayer ROI set up with
coriander) is left in it.

Reads hand out the newest frame in the DMA ring: older ones waiting are given back unread, counted in
``dropped`` and skipped in the frame counter (``Frame.seq``), so the consumer sees the gap. This does not
rely on the frame's ``frames_behind``, which libdc1394's Linux (juju) backend always sets to 0: the ring is
polled until it is empty. Frames lost because the ring was full are not seen by libdc1394 and not counted.

Frame stamps: libdc1394 stamps a frame with the wall clock (µs; the juju backend: the estimated start of
the frame from the bus cycle timer); that is converted to this host's monotonic clock. A frame without a
stamp (0: libdc1394 before 2.2, or a failed cycle-timer read), or with one in the future or more than
:data:`STAMP_MAX_AGE_NS` old, is stamped with the time it was dequeued instead.

A failed dequeue means the capture channel is gone (camera unplugged, bus reset): :class:`IIDCCaptureLostError`,
a :class:`~drivers.camera_sources.CameraTimeoutError` because no frame will come, on this and every later
read. There is no reconnection here: the capture process turns unhealthy on it, systemd's watchdog
restarts it and the restart opens the camera again (docs/processes.md).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import enum
import math
import os
import select
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from drivers.camera_sources import (
    Camera,
    CameraConfigError,
    CameraReadError,
    CameraTimeoutError,
    CameraUnavailableError,
    CaptureSettings,
    Frame,
    SourceContext,
    check_size,
    choose_stamp_ns,
)

DEBIAN_PACKAGE = "libdc1394-25"
LIBRARY_NAMES = ("dc1394",)
"""Names given to ctypes.util.find_library (libdc1394.so.25 on current Debian/Ubuntu, .22 on older ones)."""
LIBRARY_ENV = "RHEX_LIBDC1394"
"""Environment variable: the libdc1394 to load (a path or a soname) instead of the one find_library finds."""
STAMP_MAX_AGE_NS = 2_000_000_000
"""Oldest plausible frame stamp at read time (> one frame at 1.875 fps plus its transfer)."""


class ColorCoding(enum.IntEnum):
    """dc1394color_coding_t."""

    MONO8 = 352
    YUV411 = 353
    YUV422 = 354
    YUV444 = 355
    RGB8 = 356
    MONO16 = 357
    RGB16 = 358
    MONO16S = 359
    RGB16S = 360
    RAW8 = 361
    RAW16 = 362


class ColorFilter(enum.IntEnum):
    """dc1394color_filter_t: the colours of the mosaic's top-left 2×2 cell, row by row."""

    RGGB = 512
    GBRG = 513
    GRBG = 514
    BGGR = 515


class ByteOrder(enum.IntEnum):
    """dc1394byte_order_t (4:2:2 only)."""

    UYVY = 800
    YUYV = 801


_BAYER_CODES = {
    ColorFilter.RGGB: cv2.COLOR_BayerRGGB2BGR,
    ColorFilter.GBRG: cv2.COLOR_BayerGBRG2BGR,
    ColorFilter.GRBG: cv2.COLOR_BayerGRBG2BGR,
    ColorFilter.BGGR: cv2.COLOR_BayerBGGR2BGR,
}

_BYTES_PER_PIXEL = {
    ColorCoding.MONO8: 1.0,
    ColorCoding.RAW8: 1.0,
    ColorCoding.YUV411: 1.5,
    ColorCoding.YUV422: 2.0,
    ColorCoding.YUV444: 3.0,
    ColorCoding.RGB8: 3.0,
    ColorCoding.MONO16: 2.0,
    ColorCoding.RAW16: 2.0,
    ColorCoding.RGB16: 6.0,
}


class IIDCDecodeError(CameraReadError):
    """A raw frame that cannot be decoded (unsupported coding, wrong size)."""


class IIDCCaptureLostError(CameraTimeoutError):
    """libdc1394 cannot dequeue any more (camera unplugged, bus reset): no frame will come until reopened."""


def packed_stride(width: int, coding: int) -> int:
    """Bytes per row of ``width`` pixels in ``coding`` without padding (1 byte/pixel for unknown codings)."""
    try:
        bpp = _BYTES_PER_PIXEL.get(ColorCoding(coding), 1.0)
    except ValueError:
        bpp = 1.0
    return math.ceil(width * bpp)


# ------------------------------------------------------------------------------------------------ decoding


def ycbcr_to_bgr(y: np.ndarray, cb: np.ndarray, cr: np.ndarray) -> np.ndarray:
    """Full-range BT.601 Y, Cb (U), Cr (V) planes of one size (uint8) → BGR (H, W, 3) uint8."""
    return cv2.cvtColor(np.ascontiguousarray(np.dstack([y, cr, cb])), cv2.COLOR_YCrCb2BGR)


def bayer_to_bgr(raw: np.ndarray, pattern: ColorFilter | int) -> np.ndarray:
    """A Bayer mosaic (H, W) uint8 with ``pattern`` at its top-left 2×2 cell → BGR (bilinear)."""
    try:
        code = _BAYER_CODES[ColorFilter(pattern)]
    except ValueError:
        raise IIDCDecodeError(f"unknown Bayer pattern {pattern!r}") from None
    return cv2.cvtColor(np.ascontiguousarray(raw), code)


def _rows(buf: np.ndarray, width_bytes: int, height: int, stride: int) -> np.ndarray:
    """The (height, width_bytes) image rows of a buffer with ``stride`` bytes per row."""
    need = stride * (height - 1) + width_bytes
    if buf.size < need:
        raise IIDCDecodeError(f"raw frame has {buf.size} bytes, {need} needed ({height} rows of stride {stride})")
    return np.lib.stride_tricks.as_strided(buf, shape=(height, width_bytes), strides=(stride, 1))


def _to_8bit(words: np.ndarray, data_depth: int | None) -> np.ndarray:
    depth = 16 if data_depth is None or not 8 <= data_depth <= 16 else data_depth
    return (words >> (depth - 8)).astype(np.uint8)


def decode_frame(
    data: bytes | bytearray | memoryview | np.ndarray,
    width: int,
    height: int,
    coding: ColorCoding | int,
    *,
    stride: int | None = None,
    color_filter: ColorFilter | int = ColorFilter.RGGB,
    byte_order: ByteOrder | int = ByteOrder.UYVY,
    data_depth: int | None = None,
    little_endian: bool = False,
) -> np.ndarray:
    """Decode one raw IIDC frame to BGR (H, W, 3) uint8 (pure; see the module docstring for the codings).

    ``stride``: bytes per row (default: packed rows). ``color_filter``: RAW8/RAW16 mosaic. ``byte_order``:
    YUV422 order. ``data_depth``: significant bits of 16-bit codings. Raises IIDCDecodeError.
    """
    try:
        cc = ColorCoding(coding)
    except ValueError:
        raise IIDCDecodeError(f"unknown IIDC colour coding {coding!r}") from None
    if cc not in _BYTES_PER_PIXEL:
        raise IIDCDecodeError(f"IIDC colour coding {cc.name} is not supported")
    if width < 1 or height < 1:
        raise IIDCDecodeError(f"frame size {width}×{height} is empty")
    row_bytes = width * _BYTES_PER_PIXEL[cc]
    group = {ColorCoding.YUV422: 2, ColorCoding.YUV411: 4}.get(cc, 1)
    if row_bytes != int(row_bytes) or width % group:
        raise IIDCDecodeError(f"width {width} does not fit {cc.name}'s pixel groups")
    row_bytes_i = int(row_bytes)
    s = row_bytes_i if stride is None else int(stride)
    if s < row_bytes_i:
        raise IIDCDecodeError(f"stride {s} < {row_bytes_i} bytes per row of {width} {cc.name} pixels")
    buf = np.frombuffer(data, dtype=np.uint8) if not isinstance(data, np.ndarray) else data.reshape(-1).view(np.uint8)
    rows = _rows(buf, row_bytes_i, height, s)

    if cc in (ColorCoding.MONO8, ColorCoding.RAW8):
        plane = np.ascontiguousarray(rows)
        if cc is ColorCoding.RAW8:
            return bayer_to_bgr(plane, color_filter)
        return cv2.cvtColor(plane, cv2.COLOR_GRAY2BGR)
    if cc in (ColorCoding.MONO16, ColorCoding.RAW16, ColorCoding.RGB16):
        words = np.ascontiguousarray(rows).view("<u2" if little_endian else ">u2").astype(np.uint16)
        plane = _to_8bit(words, data_depth)
        if cc is ColorCoding.RGB16:
            return np.ascontiguousarray(plane.reshape(height, width, 3)[:, :, ::-1])
        if cc is ColorCoding.RAW16:
            return bayer_to_bgr(plane, color_filter)
        return cv2.cvtColor(plane, cv2.COLOR_GRAY2BGR)
    if cc is ColorCoding.RGB8:
        return np.ascontiguousarray(rows.reshape(height, width, 3)[:, :, ::-1])
    if cc is ColorCoding.YUV444:
        uyv = rows.reshape(height, width, 3)
        return ycbcr_to_bgr(uyv[:, :, 1], uyv[:, :, 0], uyv[:, :, 2])
    if cc is ColorCoding.YUV422:
        quads = rows.reshape(height, width // 2, 4)
        try:
            order = ByteOrder(byte_order)
        except ValueError:
            raise IIDCDecodeError(f"unknown YUV422 byte order {byte_order!r}") from None
        if order is ByteOrder.UYVY:
            u, y0, v, y1 = (quads[:, :, i] for i in range(4))
        else:
            y0, u, y1, v = (quads[:, :, i] for i in range(4))
        y = np.stack([y0, y1], axis=-1).reshape(height, width)
        return ycbcr_to_bgr(y, np.repeat(u, 2, axis=1), np.repeat(v, 2, axis=1))
    # YUV411: U Y Y V Y Y
    groups = rows.reshape(height, width // 4, 6)
    u, v = groups[:, :, 0], groups[:, :, 3]
    y = groups[:, :, [1, 2, 4, 5]].reshape(height, width)
    return ycbcr_to_bgr(y, np.repeat(u, 4, axis=1), np.repeat(v, 4, axis=1))


# ------------------------------------------------------------------------------------------------ choices

# Standard (Format 0-2) video modes: dc1394video_mode_t value → (width, height, coding).
STANDARD_MODES: dict[int, tuple[int, int, ColorCoding]] = {
    64: (160, 120, ColorCoding.YUV444),
    65: (320, 240, ColorCoding.YUV422),
    66: (640, 480, ColorCoding.YUV411),
    67: (640, 480, ColorCoding.YUV422),
    68: (640, 480, ColorCoding.RGB8),
    69: (640, 480, ColorCoding.MONO8),
    70: (640, 480, ColorCoding.MONO16),
    71: (800, 600, ColorCoding.YUV422),
    72: (800, 600, ColorCoding.RGB8),
    73: (800, 600, ColorCoding.MONO8),
    74: (1024, 768, ColorCoding.YUV422),
    75: (1024, 768, ColorCoding.RGB8),
    76: (1024, 768, ColorCoding.MONO8),
    77: (800, 600, ColorCoding.MONO16),
    78: (1024, 768, ColorCoding.MONO16),
    79: (1280, 960, ColorCoding.YUV422),
    80: (1280, 960, ColorCoding.RGB8),
    81: (1280, 960, ColorCoding.MONO8),
    82: (1600, 1200, ColorCoding.YUV422),
    83: (1600, 1200, ColorCoding.RGB8),
    84: (1600, 1200, ColorCoding.MONO8),
    85: (1280, 960, ColorCoding.MONO16),
    86: (1600, 1200, ColorCoding.MONO16),
}
FORMAT7_MODES = range(88, 96)
MODE_PREFERENCE = (
    ColorCoding.RGB8, ColorCoding.YUV422, ColorCoding.YUV444, ColorCoding.YUV411, ColorCoding.MONO8, ColorCoding.MONO16,
)
# dc1394framerate_t value → frames per second.
FRAMERATES: dict[int, float] = {32: 1.875, 33: 3.75, 34: 7.5, 35: 15.0, 36: 30.0, 37: 60.0, 38: 120.0, 39: 240.0}


def choose_video_mode(supported: Iterable[int], width: int, height: int) -> int | None:
    """The supported standard mode of this size with the most preferred coding (:data:`MODE_PREFERENCE`)."""
    candidates = [m for m in supported if m in STANDARD_MODES and STANDARD_MODES[m][:2] == (width, height)]
    if not candidates:
        return None
    return min(candidates, key=lambda m: MODE_PREFERENCE.index(STANDARD_MODES[m][2]))


def choose_framerate(supported: Iterable[int], rate_hz: float) -> int | None:
    """The fastest supported rate not above ``rate_hz`` (else the slowest supported one)."""
    rates = [r for r in supported if r in FRAMERATES]
    if not rates:
        return None
    below = [r for r in rates if FRAMERATES[r] <= rate_hz + 1e-9]
    return max(below, key=FRAMERATES.__getitem__) if below else min(rates, key=FRAMERATES.__getitem__)


def parse_guid(text: str, field_name: str = "capture.device") -> int | None:
    """A camera GUID from hex text (``0x…`` optional); empty text → None (the first camera)."""
    t = text.strip().lower()
    if not t:
        return None
    digits = t[2:] if t.startswith("0x") else t
    try:
        value = int(digits, 16)
    except ValueError:
        value = -1
    if not 0 < value < 2**64 or not digits:
        raise CameraConfigError(
            f"{field_name}: expected an IIDC camera GUID in hex (e.g. 0x00b09d0100a1b2c3) or empty for the "
            f"first camera, got {text!r}"
        )
    return value


def realtime_us_to_monotonic_ns(stamp_us: int, realtime_now_ns: int, monotonic_now_ns: int) -> int:
    """A wall-clock stamp (µs, as libdc1394 gives it) on the monotonic clock, via the two clocks' readings now."""
    return monotonic_now_ns - (realtime_now_ns - stamp_us * 1000)


# ------------------------------------------------------------------------------------------------ libdc1394


class _CameraId(ctypes.Structure):
    _fields_ = (("unit", ctypes.c_uint16), ("guid", ctypes.c_uint64))


class _CameraList(ctypes.Structure):
    _fields_ = (("num", ctypes.c_uint32), ("ids", ctypes.POINTER(_CameraId)))


class _VideoModes(ctypes.Structure):
    _fields_ = (("num", ctypes.c_uint32), ("modes", ctypes.c_int * 32))


class _Framerates(ctypes.Structure):
    _fields_ = (("num", ctypes.c_uint32), ("framerates", ctypes.c_int * 8))


class _VideoFrame(ctypes.Structure):
    """dc1394video_frame_t (dc1394/video.h)."""

    _fields_ = (
        ("image", ctypes.POINTER(ctypes.c_ubyte)),
        ("size", ctypes.c_uint32 * 2),
        ("position", ctypes.c_uint32 * 2),
        ("color_coding", ctypes.c_int),
        ("color_filter", ctypes.c_int),
        ("yuv_byte_order", ctypes.c_uint32),
        ("data_depth", ctypes.c_uint32),
        ("stride", ctypes.c_uint32),
        ("video_mode", ctypes.c_int),
        ("total_bytes", ctypes.c_uint64),
        ("image_bytes", ctypes.c_uint32),
        ("padding_bytes", ctypes.c_uint32),
        ("packet_size", ctypes.c_uint32),
        ("packets_per_frame", ctypes.c_uint32),
        ("timestamp", ctypes.c_uint64),
        ("frames_behind", ctypes.c_uint32),
        ("camera", ctypes.c_void_p),
        ("id", ctypes.c_uint32),
        ("allocated_image_bytes", ctypes.c_uint64),
        ("little_endian", ctypes.c_int),
        ("data_in_padding", ctypes.c_int),
    )


_ISO_SPEED_400 = 2
_CAPTURE_FLAGS_DEFAULT = 0x4
_CAPTURE_POLICY_POLL = 673
_ON, _OFF = 1, 0
_DMA_BUFFERS = 4

_PROTOTYPES: dict[str, tuple[Any, tuple[Any, ...]]] = {
    "dc1394_new": (ctypes.c_void_p, ()),
    "dc1394_free": (None, (ctypes.c_void_p,)),
    "dc1394_camera_enumerate": (ctypes.c_int, (ctypes.c_void_p, ctypes.POINTER(ctypes.POINTER(_CameraList)))),
    "dc1394_camera_free_list": (None, (ctypes.POINTER(_CameraList),)),
    "dc1394_camera_new": (ctypes.c_void_p, (ctypes.c_void_p, ctypes.c_uint64)),
    "dc1394_camera_free": (None, (ctypes.c_void_p,)),
    "dc1394_video_get_supported_modes": (ctypes.c_int, (ctypes.c_void_p, ctypes.POINTER(_VideoModes))),
    "dc1394_video_get_supported_framerates": (
        ctypes.c_int, (ctypes.c_void_p, ctypes.c_int, ctypes.POINTER(_Framerates))),
    "dc1394_video_get_mode": (ctypes.c_int, (ctypes.c_void_p, ctypes.POINTER(ctypes.c_int))),
    "dc1394_video_set_mode": (ctypes.c_int, (ctypes.c_void_p, ctypes.c_int)),
    "dc1394_video_set_framerate": (ctypes.c_int, (ctypes.c_void_p, ctypes.c_int)),
    "dc1394_video_set_iso_speed": (ctypes.c_int, (ctypes.c_void_p, ctypes.c_int)),
    "dc1394_video_set_transmission": (ctypes.c_int, (ctypes.c_void_p, ctypes.c_int)),
    "dc1394_capture_setup": (ctypes.c_int, (ctypes.c_void_p, ctypes.c_uint32, ctypes.c_uint32)),
    "dc1394_capture_stop": (ctypes.c_int, (ctypes.c_void_p,)),
    "dc1394_capture_get_fileno": (ctypes.c_int, (ctypes.c_void_p,)),
    "dc1394_capture_dequeue": (
        ctypes.c_int, (ctypes.c_void_p, ctypes.c_int, ctypes.POINTER(ctypes.POINTER(_VideoFrame)))),
    "dc1394_capture_enqueue": (ctypes.c_int, (ctypes.c_void_p, ctypes.POINTER(_VideoFrame))),
    "dc1394_error_get_string": (ctypes.c_char_p, (ctypes.c_int,)),
}


def find_libdc1394(names: Sequence[str] = LIBRARY_NAMES) -> str | None:
    """The libdc1394 to load: ``$RHEX_LIBDC1394`` if set (not checked here), else the shared-library name
    ctypes.util.find_library gives for ``names``, or None."""
    explicit = os.environ.get(LIBRARY_ENV, "").strip()
    if explicit:
        return explicit
    for n in names:
        found = ctypes.util.find_library(n)
        if found:
            return found
    return None


def load_libdc1394(field_name: str = "capture.source") -> ctypes.CDLL:
    """Load libdc1394 with typed prototypes; CameraUnavailableError naming the Debian package if absent."""
    path = find_libdc1394()
    if path is None:
        raise CameraUnavailableError(
            f"{field_name} = 'iidc' needs libdc1394, which is not installed here "
            f"(Debian/Ubuntu: sudo apt install {DEBIAN_PACKAGE})"
        )
    try:
        lib = ctypes.CDLL(path)
    except OSError as e:
        origin = f"${LIBRARY_ENV}" if os.environ.get(LIBRARY_ENV, "").strip() else DEBIAN_PACKAGE
        raise CameraUnavailableError(f"{field_name} = 'iidc': cannot load {path} ({origin}): {e}") from e
    for name, (restype, argtypes) in _PROTOTYPES.items():
        try:
            fn = getattr(lib, name)
        except AttributeError as e:
            raise CameraUnavailableError(f"{path}: missing {name}: not libdc1394 version 2") from e
        fn.restype = restype
        fn.argtypes = list(argtypes)
    return lib


@dataclass(frozen=True)
class RawFrame:
    """A copy of one dequeued frame: bytes and the fields decode_frame needs."""

    data: bytes
    width: int
    height: int
    coding: int
    color_filter: int
    byte_order: int
    data_depth: int
    stride: int
    little_endian: bool
    timestamp_us: int
    frames_behind: int


class IIDCCamera(Camera):
    """One IIDC camera on the FireWire bus (see the module docstring for mode, rate and stamp choices)."""

    name = "iidc"

    def __init__(self, lib: ctypes.CDLL, ctx: int, cam: int, guid: int, mode: int, settings: CaptureSettings,
                 context: SourceContext) -> None:
        self._lib = lib
        self._ctx = ctx
        self._cam = cam
        self.guid = guid
        self.mode = mode
        self._settings = settings
        self._clock = context.clock_ns
        self._fd = lib.dc1394_capture_get_fileno(cam)
        self._seq = 0
        self._closed = False
        self.dropped = 0

    @staticmethod
    def _check(lib: ctypes.CDLL, err: int, what: str) -> None:
        if err < 0:
            text = lib.dc1394_error_get_string(err)
            raise CameraUnavailableError(f"iidc: {what}: {text.decode(errors='replace') if text else err}")

    @classmethod
    def open(cls, settings: CaptureSettings, context: SourceContext) -> IIDCCamera:
        guid = parse_guid(settings.device, settings.field("device"))
        lib = load_libdc1394(settings.field("source"))
        ctx = lib.dc1394_new()
        if not ctx:
            raise CameraUnavailableError("iidc: dc1394_new failed (no FireWire controller, or no access to /dev/fw*)")
        cam = None
        capturing = False
        try:
            listing = ctypes.POINTER(_CameraList)()
            cls._check(lib, lib.dc1394_camera_enumerate(ctx, ctypes.byref(listing)), "enumerating cameras")
            try:
                found = [listing.contents.ids[i].guid for i in range(listing.contents.num)]
            finally:
                lib.dc1394_camera_free_list(listing)
            if not found:
                raise CameraUnavailableError("iidc: no IIDC camera on the FireWire bus")
            if guid is None:
                guid = found[0]
            elif guid not in found:
                raise CameraUnavailableError(
                    f"{settings.field('device')} = {settings.device!r}: no such camera; found "
                    + ", ".join(f"{g:#018x}" for g in found)
                )
            cam = lib.dc1394_camera_new(ctx, ctypes.c_uint64(guid))
            if not cam:
                raise CameraUnavailableError(f"iidc: cannot open camera {guid:#018x}")
            mode = cls._configure(lib, cam, settings)
            cls._check(lib, lib.dc1394_capture_setup(cam, _DMA_BUFFERS, _CAPTURE_FLAGS_DEFAULT), "capture setup")
            capturing = True
            cls._check(lib, lib.dc1394_video_set_transmission(cam, _ON), "starting transmission")
        except BaseException:
            if capturing:  # dc1394_camera_free does not stop a capture (DMA ring, iso context)
                lib.dc1394_capture_stop(cam)
            if cam:
                lib.dc1394_camera_free(cam)
            lib.dc1394_free(ctx)
            raise
        return cls(lib, ctx, cam, guid, mode, settings, context)

    @classmethod
    def _configure(cls, lib: ctypes.CDLL, cam: int, settings: CaptureSettings) -> int:
        current = ctypes.c_int()
        cls._check(lib, lib.dc1394_video_get_mode(cam, ctypes.byref(current)), "reading the video mode")
        if current.value in FORMAT7_MODES:
            return int(current.value)  # set up outside (ROI, RAW8 Bayer...): keep it
        modes = _VideoModes()
        cls._check(lib, lib.dc1394_video_get_supported_modes(cam, ctypes.byref(modes)), "listing video modes")
        supported = [modes.modes[i] for i in range(modes.num)]
        mode = choose_video_mode(supported, settings.width_px, settings.height_px)
        if mode is None:
            sizes = sorted({STANDARD_MODES[m][:2] for m in supported if m in STANDARD_MODES})
            raise CameraUnavailableError(
                f"camera.width_px×height_px {settings.width_px}×{settings.height_px}: no standard IIDC mode of this "
                f"size (camera offers {', '.join(f'{w}×{h}' for w, h in sizes) or 'only Format 7'})"
            )
        cls._check(lib, lib.dc1394_video_set_iso_speed(cam, _ISO_SPEED_400), "setting ISO speed 400")
        cls._check(lib, lib.dc1394_video_set_mode(cam, mode), f"setting video mode {mode}")
        rates = _Framerates()
        cls._check(lib, lib.dc1394_video_get_supported_framerates(cam, mode, ctypes.byref(rates)), "listing rates")
        rate = choose_framerate([rates.framerates[i] for i in range(rates.num)], settings.rate_hz)
        if rate is None:
            raise CameraUnavailableError(f"iidc: mode {mode} offers no standard frame rate")
        cls._check(lib, lib.dc1394_video_set_framerate(cam, rate), f"setting {FRAMERATES[rate]:g} fps")
        return mode

    def describe(self) -> str:
        w, h, cc = STANDARD_MODES.get(self.mode, (self._settings.width_px, self._settings.height_px, None))
        kind = cc.name if cc is not None else f"Format 7 mode {self.mode}"
        return f"iidc {self.guid:#018x} {w}×{h} {kind}"

    def _dequeue(self) -> Any:
        """The next filled frame of the ring (a ``POINTER(_VideoFrame)``, to be given back with _enqueue), or
        None if there is none now. IIDCCaptureLostError if libdc1394 cannot dequeue (the channel is gone)."""
        ptr = ctypes.POINTER(_VideoFrame)()
        err = self._lib.dc1394_capture_dequeue(self._cam, _CAPTURE_POLICY_POLL, ctypes.byref(ptr))
        if err < 0:
            text = self._lib.dc1394_error_get_string(err)
            raise IIDCCaptureLostError(
                f"iidc {self.guid:#018x}: dequeue failed ({text.decode(errors='replace') if text else err}): "
                "camera unplugged or bus reset? No frame will come until the camera is opened again"
            )
        return ptr if ptr else None

    def _enqueue(self, ptr: Any) -> None:
        self._lib.dc1394_capture_enqueue(self._cam, ptr)

    @staticmethod
    def _copy(ptr: Any) -> RawFrame:
        f = ptr.contents
        width, height = int(f.size[0]), int(f.size[1])
        stride = int(f.stride) or packed_stride(width, int(f.color_coding))
        nbytes = min(int(f.image_bytes) or stride * height, int(f.total_bytes) or stride * height)
        return RawFrame(
            ctypes.string_at(f.image, nbytes), width, height, int(f.color_coding), int(f.color_filter),
            int(f.yuv_byte_order), int(f.data_depth), stride, bool(f.little_endian), int(f.timestamp),
            int(f.frames_behind),
        )

    def read(self, timeout_s: float = 1.0) -> Frame:
        ready, _, _ = select.select([self._fd], [], [], max(0.0, timeout_s))
        if not ready:
            raise CameraTimeoutError(f"iidc {self.guid:#018x}: no frame within {timeout_s:g} s")
        ptr = self._dequeue()
        if ptr is None:
            raise CameraTimeoutError(f"iidc {self.guid:#018x}: woken without a frame")
        skipped = 0
        try:
            while True:  # hand out the newest frame, not a queued old one (frames_behind is 0 with juju)
                try:
                    newer = self._dequeue()
                except IIDCCaptureLostError:
                    break  # this frame is good; the next read reports the loss
                if newer is None:
                    break
                self._enqueue(ptr)
                ptr = newer
                skipped += 1
            raw = self._copy(ptr)
        finally:
            self._enqueue(ptr)
        self.dropped += skipped
        self._seq += skipped  # the skipped frames count, so the consumer sees the gap
        image = decode_frame(
            raw.data, raw.width, raw.height, raw.coding, stride=raw.stride, color_filter=raw.color_filter,
            byte_order=raw.byte_order, data_depth=raw.data_depth, little_endian=raw.little_endian,
        )
        check_size(image, self._settings, f"iidc {self.guid:#018x}")
        now = self._clock()
        driver_ns = realtime_us_to_monotonic_ns(raw.timestamp_us, time.time_ns(), now) if raw.timestamp_us else None
        frame = Frame(image, choose_stamp_ns(driver_ns, now, STAMP_MAX_AGE_NS), self._seq)
        self._seq += 1
        return frame

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._lib.dc1394_video_set_transmission(self._cam, _OFF)
        self._lib.dc1394_capture_stop(self._cam)
        self._lib.dc1394_camera_free(self._cam)
        self._lib.dc1394_free(self._ctx)
