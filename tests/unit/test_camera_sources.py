"""Camera sources: registry and errors, replay on real files, the simulated camera, IIDC raw-frame decoding."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from drivers import camera_sources as cs
from drivers import iidc
from drivers.camera_sources import (
    CameraConfigError,
    CameraEndOfStreamError,
    CameraReadError,
    CameraTimeoutError,
    CameraUnavailableError,
    CaptureSettings,
    Pacer,
    SourceContext,
    open_camera,
)
from drivers.iidc import ByteOrder, ColorCoding, ColorFilter, decode_frame
from sim_backend.sim_camera import SimCamera, TruePose

W, H = 64, 48


class FakeClock:
    """A monotonic clock that only moves when something sleeps on it (pacing without waiting)."""

    def __init__(self) -> None:
        self.now_ns = 1_000_000_000
        self.sleeps: list[float] = []

    def __call__(self) -> int:
        return self.now_ns

    def sleep(self, s: float) -> None:
        self.sleeps.append(s)
        self.now_ns += round(s * 1e9)


def smooth_image(h: int = H, w: int = W, seed: int = 0) -> np.ndarray:
    """A BGR image with smooth gradients (so that demosaicing can recover it) and distinct channels."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w].astype(float)
    chans = []
    for _ in range(3):
        a, b, c = rng.uniform(0.02, 0.08, 3)
        chans.append(128 + 90 * np.sin(a * xx + b * yy + c * 10))
    return np.clip(np.dstack(chans), 0, 255).astype(np.uint8)


def settings(**kw: object) -> CaptureSettings:
    base: dict[str, object] = {"source": "replay", "width_px": W, "height_px": H, "rate_hz": 50.0}
    base.update(kw)
    return CaptureSettings(**base)  # type: ignore[arg-type]


# ------------------------------------------------------------------------------------------------ registry


def test_unknown_source_names_the_field_and_the_known_ones() -> None:
    with pytest.raises(CameraConfigError, match=r"capture\.source: unknown camera source 'gopro'") as e:
        open_camera(settings(source="gopro"))
    for name in ("iidc", "replay", "v4l2"):
        assert name in str(e.value)


def test_bad_rate_and_size_name_their_fields() -> None:
    with pytest.raises(CameraConfigError, match=r"capture\.rate_hz"):
        settings(rate_hz=0.0)
    with pytest.raises(CameraConfigError, match=r"capture\.rate_hz"):
        settings(rate_hz=math.nan)
    with pytest.raises(CameraConfigError, match=r"camera\.width_px"):
        settings(width_px=0)


def test_v4l2_missing_device_is_unavailable_naming_the_device(tmp_path: Path) -> None:
    dev = str(tmp_path / "video9")
    with pytest.raises(CameraUnavailableError, match=r"capture\.device = '.*video9': no such V4L2 device"):
        open_camera(settings(source="v4l2", device=dev))
    with pytest.raises(CameraConfigError, match=r"capture\.device"):
        open_camera(settings(source="v4l2", device=" "))


def test_iidc_without_libdc1394_names_the_debian_package(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(iidc.ctypes.util, "find_library", lambda name: None)
    with pytest.raises(CameraUnavailableError, match="libdc1394-25"):
        open_camera(settings(source="iidc", device=""))
    with pytest.raises(CameraConfigError, match=r"capture\.device: expected an IIDC camera GUID"):
        open_camera(settings(source="iidc", device="/dev/video0"))


def test_sim_source_needs_its_process_resources() -> None:
    with pytest.raises(CameraConfigError, match="renderer and a true-pose feed"):
        open_camera(settings(source="sim"))  # the drivers know nothing of the simulator


# ------------------------------------------------------------------------------------------------ pacing


def test_pacer_ticks_at_the_rate_and_skips_what_a_late_caller_missed() -> None:
    clock = FakeClock()
    pacer = Pacer(10.0, clock, clock.sleep)
    t0 = pacer.wait()
    ticks = [pacer.wait() for _ in range(3)]
    assert [t - t0 for t in ticks] == [100_000_000, 200_000_000, 300_000_000]
    clock.now_ns += 350_000_000  # the caller was busy for 3.5 periods: ticks 400 and 500 ms are gone
    late = pacer.wait()
    assert pacer.skipped == 2 and late - t0 == 600_000_000 and clock.now_ns - t0 == 650_000_000  # no sleep
    assert pacer.wait() - t0 == 700_000_000 and clock.sleeps[-1] == pytest.approx(0.05)


# ------------------------------------------------------------------------------------------------ replay


def _write_pngs(folder: Path, n: int) -> list[np.ndarray]:
    folder.mkdir(exist_ok=True)
    images = [smooth_image(seed=i) for i in range(n)]
    for i, img in enumerate(images):
        assert cv2.imwrite(str(folder / f"frame_{i:03d}.png"), img)
    (folder / "notes.txt").write_text("not an image")
    return images


def test_replay_folder_in_order_paced_and_ending(tmp_path: Path) -> None:
    images = _write_pngs(tmp_path / "rec", 3)
    clock = FakeClock()
    ctx = SourceContext(clock_ns=clock, sleep=clock.sleep)
    with open_camera(settings(replay_path=str(tmp_path / "rec")), ctx) as cam:
        frames = [cam.read() for _ in range(3)]
        with pytest.raises(CameraEndOfStreamError):
            cam.read()
    for f, img in zip(frames, images, strict=True):
        np.testing.assert_array_equal(f.image, img)  # PNG is lossless
    assert [f.seq for f in frames] == [0, 1, 2]
    assert [f.stamp_ns - frames[0].stamp_ns for f in frames] == [0, 20_000_000, 40_000_000]  # 50 Hz


def test_replay_folder_loops(tmp_path: Path) -> None:
    images = _write_pngs(tmp_path / "rec", 2)
    clock = FakeClock()
    ctx = SourceContext(clock_ns=clock, sleep=clock.sleep)
    with open_camera(settings(replay_path=str(tmp_path / "rec"), loop_replay=True), ctx) as cam:
        frames = [cam.read() for _ in range(5)]
    np.testing.assert_array_equal(frames[2].image, images[0])
    np.testing.assert_array_equal(frames[4].image, images[0])
    assert [f.seq for f in frames] == [0, 1, 2, 3, 4]


def test_replay_video_file(tmp_path: Path) -> None:
    path = tmp_path / "rec.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (W, H))
    if not writer.isOpened():
        pytest.fail("OpenCV cannot write MJPG .avi here: the replay of video files cannot be checked")
    images = [smooth_image(seed=i) for i in range(4)]
    for img in images:
        writer.write(img)
    writer.release()
    clock = FakeClock()
    with open_camera(settings(replay_path=str(path)), SourceContext(clock_ns=clock, sleep=clock.sleep)) as cam:
        frames = [cam.read() for _ in range(4)]
        with pytest.raises(CameraEndOfStreamError):
            cam.read()
    for f, img in zip(frames, images, strict=True):
        assert f.image.shape == (H, W, 3)
        assert np.abs(f.image.astype(int) - img).mean() < 6  # JPEG-compressed


def test_replay_errors_name_the_file_or_field(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    with pytest.raises(CameraConfigError, match=r"capture\.replay_path = '.*empty': no image files"):
        open_camera(settings(replay_path=str(tmp_path / "empty")))
    with pytest.raises(CameraConfigError, match=r"capture\.replay_path = '.*nope': no such file or folder"):
        open_camera(settings(replay_path=str(tmp_path / "nope")))
    with pytest.raises(CameraConfigError, match=r"capture\.replay_path: source 'replay' needs"):
        open_camera(settings(replay_path=""))
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "a.png").write_bytes(b"\x89PNG not really")
    cv2.imwrite(str(bad / "b.png"), np.zeros((H + 2, W, 3), np.uint8))
    cv2.imwrite(str(bad / "c.png"), smooth_image())
    clock = FakeClock()
    with open_camera(settings(replay_path=str(bad)), SourceContext(clock_ns=clock, sleep=clock.sleep)) as cam:
        with pytest.raises(CameraReadError, match=r"a\.png: cannot read the image"):
            cam.read()
        with pytest.raises(CameraReadError, match=rf"b\.png: image size {W}×{H + 2} differs from camera\.width_px"):
            cam.read()
        assert cam.read().image.shape == (H, W, 3)  # a bad file does not end the replay


# ------------------------------------------------------------------------------------------------ sim


def test_sim_camera_renders_the_true_pose_with_its_stamp() -> None:
    from sim_backend.render import Disturbance, Renderer

    renderer = Renderer()
    poses = [TruePose(0.3, -1.8, 0.1, 0.02, -0.01, 123_456_789), None]
    clock = FakeClock()
    ctx = SourceContext(clock_ns=clock, sleep=clock.sleep)
    cam = SimCamera.open(
        settings(source="sim", width_px=640, height_px=480, pixel_noise_std=2.0),
        renderer,
        lambda timeout_s: poses.pop(0),
        ctx,
    )
    frame = cam.read()
    assert frame.stamp_ns == 123_456_789 and frame.seq == 0
    expected = renderer.render((0.3, -1.8, 0.1), Disturbance(roll_rad=-0.01, pitch_rad=0.02, noise_sigma=2.0), seed=0)
    np.testing.assert_array_equal(frame.image, expected.image)
    level = renderer.render((0.3, -1.8, 0.1), Disturbance(noise_sigma=2.0), seed=0)
    assert not np.array_equal(frame.image, level.image)  # pitch and roll are rendered
    with pytest.raises(CameraTimeoutError, match="no fresh true pose"):
        cam.read()


def test_sim_camera_size_must_match_the_configured_size() -> None:
    from sim_backend.render import Renderer

    with pytest.raises(CameraConfigError, match=r"camera\.width_px×height_px 64×48"):
        SimCamera.open(settings(source="sim"), Renderer(), lambda timeout_s: None)


def test_v4l2_stamp_choice() -> None:
    now = 10_000_000_000
    assert cs.choose_stamp_ns(now - 30_000_000, now, 500_000_000) == now - 30_000_000
    assert cs.choose_stamp_ns(None, now, 500_000_000) == now
    assert cs.choose_stamp_ns(now + 1, now, 500_000_000) == now  # from the future: another clock
    assert cs.choose_stamp_ns(1_000, now, 500_000_000) == now  # far in the past: another clock


# ------------------------------------------------------------------------------------------------ IIDC decoding


def mosaic(bgr: np.ndarray, pattern: str) -> np.ndarray:
    """The raw Bayer frame a sensor with ``pattern`` (top-left 2×2, row by row) would give for ``bgr``."""
    index = {"B": 0, "G": 1, "R": 2}
    raw = np.zeros(bgr.shape[:2], np.uint8)
    for k, (dy, dx) in enumerate(((0, 0), (0, 1), (1, 0), (1, 1))):
        raw[dy::2, dx::2] = bgr[dy::2, dx::2, index[pattern[k]]]
    return raw


@pytest.mark.parametrize("pattern", ["RGGB", "GBRG", "GRBG", "BGGR"])
def test_bayer_patterns_decode_to_the_original_colours(pattern: str) -> None:
    bgr = smooth_image(seed=3)
    raw = mosaic(bgr, pattern)
    out = decode_frame(raw.tobytes(), W, H, ColorCoding.RAW8, color_filter=ColorFilter[pattern])
    inner = (slice(2, -2), slice(2, -2))
    err = np.abs(out[inner].astype(int) - bgr[inner]).mean(axis=(0, 1))
    assert (err < 4).all(), f"{pattern}: mean error per channel {err}"
    wrong = {"RGGB": "BGGR", "BGGR": "RGGB", "GBRG": "GRBG", "GRBG": "GBRG"}[pattern]
    swapped = decode_frame(raw.tobytes(), W, H, ColorCoding.RAW8, color_filter=ColorFilter[wrong])
    assert np.abs(swapped[inner].astype(int) - bgr[inner]).mean() > 10  # the test can tell patterns apart


def ycbcr(bgr: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Full-range BT.601 planes (Y, Cb, Cr) of a BGR image, computed here from the definition."""
    b, g, r = (bgr[..., i].astype(float) for i in range(3))
    y = 0.299 * r + 0.587 * g + 0.114 * b
    cb = 128 + (b - y) / 1.772
    cr = 128 + (r - y) / 1.402
    return tuple(np.clip(np.rint(p), 0, 255).astype(np.uint8) for p in (y, cb, cr))  # type: ignore[return-value]


def chroma_shared(bgr: np.ndarray, group: int) -> np.ndarray:
    """An image whose colour is constant over runs of ``group`` pixels along a row (lossless 4:2:2 / 4:1:1)."""
    return np.repeat(bgr[:, ::group], group, axis=1)


@pytest.mark.parametrize("order", [ByteOrder.UYVY, ByteOrder.YUYV])
def test_yuv422_decodes_to_the_original_colours(order: ByteOrder) -> None:
    bgr = chroma_shared(smooth_image(seed=5), 2)
    y, cb, cr = ycbcr(bgr)
    packed = np.empty((H, W // 2, 4), np.uint8)
    u, v = cb[:, ::2], cr[:, ::2]
    if order is ByteOrder.UYVY:
        packed[..., 0], packed[..., 1], packed[..., 2], packed[..., 3] = u, y[:, ::2], v, y[:, 1::2]
    else:
        packed[..., 0], packed[..., 1], packed[..., 2], packed[..., 3] = y[:, ::2], u, y[:, 1::2], v
    out = decode_frame(packed.tobytes(), W, H, ColorCoding.YUV422, byte_order=order)
    assert np.abs(out.astype(int) - bgr).max() <= 3


def test_yuv422_matches_libdc1394s_formula_on_one_pixel() -> None:
    # Y = 100, U = 178, V = 98: R = 100 + 1.402·(−30), G = 100 − 0.344·50 − 0.714·(−30), B = 100 + 1.772·50
    packed = np.array([178, 100, 98, 100], np.uint8)
    out = decode_frame(packed.tobytes(), 2, 1, ColorCoding.YUV422)
    np.testing.assert_allclose(out[0, 0], [188.6, 104.22, 57.94], atol=1.0)
    np.testing.assert_array_equal(out[0, 0], out[0, 1])


def test_yuv411_yuv444_rgb8_mono_decode() -> None:
    bgr = chroma_shared(smooth_image(seed=6), 4)
    y, cb, cr = ycbcr(bgr)
    g = np.empty((H, W // 4, 6), np.uint8)
    g[..., 0], g[..., 3] = cb[:, ::4], cr[:, ::4]
    g[..., 1], g[..., 2], g[..., 4], g[..., 5] = y[:, 0::4], y[:, 1::4], y[:, 2::4], y[:, 3::4]
    assert np.abs(decode_frame(g.tobytes(), W, H, ColorCoding.YUV411).astype(int) - bgr).max() <= 3

    full = smooth_image(seed=7)
    y, cb, cr = ycbcr(full)
    uyv = np.dstack([cb, y, cr])
    assert np.abs(decode_frame(uyv.tobytes(), W, H, ColorCoding.YUV444).astype(int) - full).max() <= 3

    rgb = np.ascontiguousarray(full[..., ::-1])
    np.testing.assert_array_equal(decode_frame(rgb.tobytes(), W, H, ColorCoding.RGB8), full)

    grey = full[..., 1]
    np.testing.assert_array_equal(decode_frame(grey.tobytes(), W, H, ColorCoding.MONO8), np.dstack([grey] * 3))
    words = (grey.astype(np.uint16) << 4).astype(">u2")  # 12-bit data, big-endian as IIDC sends it
    np.testing.assert_array_equal(
        decode_frame(words.tobytes(), W, H, ColorCoding.MONO16, data_depth=12), np.dstack([grey] * 3))
    little = (grey.astype(np.uint16) << 8).astype("<u2")
    np.testing.assert_array_equal(
        decode_frame(little.tobytes(), W, H, ColorCoding.MONO16, little_endian=True), np.dstack([grey] * 3))


def test_padded_rows_are_skipped_by_stride() -> None:
    full = smooth_image(seed=8)
    rgb = full[..., ::-1].reshape(H, W * 3)
    padded = np.zeros((H, W * 3 + 10), np.uint8)
    padded[:, : W * 3] = rgb
    padded[:, W * 3:] = 255
    np.testing.assert_array_equal(decode_frame(padded.tobytes(), W, H, ColorCoding.RGB8, stride=W * 3 + 10), full)


def test_decode_errors() -> None:
    with pytest.raises(iidc.IIDCDecodeError, match="needed"):
        decode_frame(b"\x00" * 10, W, H, ColorCoding.MONO8)
    with pytest.raises(iidc.IIDCDecodeError, match="not supported"):
        decode_frame(b"\x00" * (W * H * 2), W, H, ColorCoding.MONO16S)
    with pytest.raises(iidc.IIDCDecodeError, match="unknown IIDC colour coding"):
        decode_frame(b"\x00" * (W * H), W, H, 999)
    with pytest.raises(iidc.IIDCDecodeError, match="pixel groups"):
        decode_frame(b"\x00" * 100, 3, 1, ColorCoding.YUV422)
    assert issubclass(iidc.IIDCDecodeError, CameraReadError)


def test_iidc_choices_guid_and_clock() -> None:
    assert iidc.choose_video_mode([69, 67, 66], 640, 480) == 67  # YUV422 before YUV411 and MONO8
    assert iidc.choose_video_mode([69, 68, 67], 640, 480) == 68  # RGB8 first
    assert iidc.choose_video_mode([65, 88], 640, 480) is None
    assert iidc.choose_framerate([34, 35, 36, 37], 30.0) == 36
    assert iidc.choose_framerate([34, 35, 36, 37], 20.0) == 35
    assert iidc.choose_framerate([36, 37], 10.0) == 36  # nothing slower: the slowest there is
    assert iidc.parse_guid("0x00b09d0100a1b2c3") == 0x00B09D0100A1B2C3
    assert iidc.parse_guid("") is None
    with pytest.raises(CameraConfigError, match=r"capture\.device"):
        iidc.parse_guid("zz")
    assert iidc.realtime_us_to_monotonic_ns(1_700_000_000_000_000, 1_700_000_000_020_000_000, 5_000_000_000) == (
        4_980_000_000)
