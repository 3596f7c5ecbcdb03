"""The per-frame pipeline on rendered frames: accuracy, one test per failure status, and bad frames."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from control.camera_map import wrap_angle
from sim_backend.render import BEACON_BLUE, Cylinder, Disturbance, Renderer, Scene
from vision.color_lut import ColorTable
from vision.errors import ColorTableError, FrameError
from vision.pipeline import BeaconPipeline, PipelineConfig, Status


@pytest.fixture(scope="module")
def pipe(renderer: Renderer, colors: ColorTable) -> BeaconPipeline:
    return BeaconPipeline(renderer.camera.calibration(), colors)


def facing_origin(x: float, y: float, turn: float = 0.0) -> tuple[float, float, float]:
    return (x, y, math.atan2(x, -y) + turn)


def bearing_error_deg(res_zeta: np.ndarray, true: np.ndarray) -> np.ndarray:
    return np.degrees(np.abs(wrap_angle(res_zeta - true)))


@pytest.mark.parametrize("q,dist", [
    ((0.0, -2.0, 0.0), Disturbance()),
    (facing_origin(1.2, -3.5, 0.1), Disturbance(light_gain=0.6, light_field=0.25)),
    (facing_origin(-1.5, -2.5, -0.15), Disturbance(light_gain=1.4, pitch_rad=0.04)),
    (facing_origin(0.4, -5.5), Disturbance(roll_rad=0.06, light_gain=0.9)),
    (facing_origin(-0.3, -1.1, 0.05), Disturbance(roll_rad=-0.05, pitch_rad=-0.05)),
])
def test_bearings_accuracy(renderer: Renderer, pipe: BeaconPipeline, q: tuple[float, float, float],
                           dist: Disturbance) -> None:
    f = renderer.render(q, dist, seed=5)
    res = pipe(f.image, name="render")
    assert res.status is Status.OK, res.detail
    assert res.zeta is not None and res.zeta.shape == (3,)
    assert bearing_error_deg(res.zeta, f.zeta_true).max() < 0.15
    assert res.zeta[0] > res.zeta[1] > res.zeta[2]
    np.testing.assert_allclose(res.centroids_px, f.centroids_px, atol=1.5)


def test_level_camera_has_zero_roll_slope(renderer: Renderer, pipe: BeaconPipeline) -> None:
    res = pipe(renderer.render((0.0, -2.0, 0.0), Disturbance(noise_sigma=0.0)).image)
    assert res.ok and abs(res.roll_slope) < 2e-3
    rolled = pipe(renderer.render((0.0, -2.0, 0.0), Disturbance(roll_rad=0.08, noise_sigma=0.0)).image)
    assert rolled.ok and rolled.roll_slope == pytest.approx(-math.tan(0.08), abs=3e-3)


def test_ok_frames_are_never_far_off(renderer: Renderer, pipe: BeaconPipeline) -> None:
    """A sweep including oblique views (beacons hiding each other): OK frames are accurate, others flagged."""
    rng = np.random.default_rng(4)
    statuses = set()
    for i in range(24):
        r = rng.uniform(1.2, 5.0)
        side = rng.uniform(-1.5, 1.5)
        q = facing_origin(r * math.sin(side), -r * math.cos(side), rng.uniform(-0.1, 0.1))
        f = renderer.render(q, Disturbance(light_gain=float(rng.uniform(0.7, 1.3))), seed=i)
        res = pipe(f.image)
        statuses.add(res.status)
        if res.ok:
            assert res.zeta is not None
            assert bearing_error_deg(res.zeta, f.zeta_true).max() < 0.2
        else:
            assert res.zeta is None
    assert Status.OK in statuses and len(statuses) > 1


# ---- one test per failure status ---------------------------------------------------------------------


def test_occluded_beacon_is_missing(colors: ColorTable) -> None:
    r = Renderer(scene=Scene(objects=(Cylinder(0.0, -1.0, 0.1, 0.8, (120, 120, 120)),)))
    res = BeaconPipeline(r.camera.calibration(), colors)(r.render((0.0, -2.0, 0.0)).image)
    assert res.status is Status.MISSING_BEACON and "b2" in res.detail
    assert res.zeta is None


def test_beacon_outside_the_field_of_view(renderer: Renderer, pipe: BeaconPipeline) -> None:
    res = pipe(renderer.render((0.0, -1.5, -0.5)).image)
    assert res.status is Status.MISSING_BEACON and "b1" in res.detail


def test_beacon_cut_by_the_image_edge(renderer: Renderer, pipe: BeaconPipeline) -> None:
    # turn right until b1's image is cut by the left border
    res = None
    for turn in np.linspace(-0.2, -0.45, 26):
        f = renderer.render((0.0, -1.5, float(turn)), Disturbance(noise_sigma=0.0))
        if 0 < f.areas_px[0] < 0.6 * f.areas_px[1]:
            res = pipe(f.image)
            break
    assert res is not None
    assert res.status is Status.AT_IMAGE_EDGE and "b1" in res.detail


def test_extra_beacon_coloured_blob_is_ambiguous(colors: ColorTable) -> None:
    r = Renderer(scene=Scene(objects=(Cylinder(1.0, 0.0, 0.06, 0.5, BEACON_BLUE),)))
    res = BeaconPipeline(r.camera.calibration(), colors)(r.render((0.0, -2.0, 0.0)).image)
    assert res.status is Status.AMBIGUOUS and "b3" in res.detail


def test_small_far_decoy_does_not_confuse(colors: ColorTable) -> None:
    r = Renderer(scene=Scene(objects=(Cylinder(2.5, 4.0, 0.06, 0.5, BEACON_BLUE),)))
    f = r.render((0.0, -2.0, 0.0))
    res = BeaconPipeline(r.camera.calibration(), colors)(f.image)
    assert res.ok and res.zeta is not None
    assert bearing_error_deg(res.zeta, f.zeta_true).max() < 0.15


def test_exact_colour_clutter_is_caught(colors: ColorTable) -> None:
    r = Renderer(scene=Scene(exact_color_clutter=True, seed=3))
    statuses = {BeaconPipeline(r.camera.calibration(), colors)(r.render((x, -2.5, th)).image).status
                for x, th in [(0.0, 0.0), (0.5, 0.4), (-0.5, -0.4), (0.0, 0.9), (0.0, -0.9)]}
    assert statuses & {Status.AMBIGUOUS, Status.MISSING_BEACON}


def test_two_beacons_merged(renderer: Renderer, pipe: BeaconPipeline) -> None:
    res = pipe(renderer.render(facing_origin(-2.5, -0.6)).image)
    assert res.status is Status.MERGED
    assert "b1" in res.detail and "b2" in res.detail


def test_partly_hidden_beacon_is_not_used(renderer: Renderer, pipe: BeaconPipeline) -> None:
    # b2 and b3 peek out from behind b1 as thin slivers, separate from it
    f = renderer.render((-3.0, -0.3, -math.atan2(3.0, 0.3)), Disturbance(noise_sigma=0.0))
    assert 0 < f.areas_px[1] < 0.5 * f.areas_px[0]
    res = pipe(f.image)
    assert res.status in (Status.MERGED, Status.PARTIALLY_OCCLUDED)
    loose = BeaconPipeline(pipe.calibration, pipe.colors, PipelineConfig(min_gap_px=0))
    assert loose(f.image).status is Status.PARTIALLY_OCCLUDED


@pytest.mark.parametrize("gain", [0.05, 0.0])
def test_all_dark_frame(renderer: Renderer, pipe: BeaconPipeline, gain: float) -> None:
    res = pipe(renderer.render((0.0, -2.0, 0.0), Disturbance(light_gain=gain)).image)
    assert res.status is Status.TOO_DARK and res.zeta is None


def test_seen_from_behind_is_out_of_order(renderer: Renderer, pipe: BeaconPipeline) -> None:
    res = pipe(renderer.render((0.0, 2.0, math.pi)).image)
    assert res.status is Status.OUT_OF_ORDER


def _synthetic(pipe: BeaconPipeline, boxes: list[tuple[int, int, int, int]]) -> np.ndarray:
    """Grey frame with beacon-coloured rectangles (x, y, w, h) for b1, b2, b3."""
    img = np.full((480, 640, 3), 110, np.uint8)
    colours = [(30, 30, 165), (35, 150, 30), (165, 70, 25)]
    for (x, y, w, h), c in zip(boxes, colours, strict=True):
        cv2.rectangle(img, (x, y), (x + w - 1, y + h - 1), c, -1)
    return img


def test_not_collinear(pipe: BeaconPipeline) -> None:
    ok = pipe(_synthetic(pipe, [(150, 200, 12, 60), (300, 200, 12, 60), (450, 200, 12, 60)]))
    assert ok.status is Status.OK
    bad = pipe(_synthetic(pipe, [(150, 200, 12, 60), (300, 260, 12, 60), (450, 200, 12, 60)]))
    assert bad.status is Status.NOT_COLLINEAR


def test_tilted(pipe: BeaconPipeline) -> None:
    res = pipe(_synthetic(pipe, [(150, 80, 12, 60), (250, 200, 12, 60), (350, 320, 12, 60)]))
    assert res.status is Status.TILTED


# ---- bad input ---------------------------------------------------------------------------------------


def test_wrong_size_frame_names_the_frame_and_field(pipe: BeaconPipeline) -> None:
    with pytest.raises(FrameError, match=r"cam0\.png.*320×240.*image_width×image_height 640×480"):
        pipe(np.zeros((240, 320, 3), np.uint8), name="cam0.png")


@pytest.mark.parametrize("frame", [np.zeros((480, 640), np.uint8), np.zeros((480, 640, 3), np.float32),
                                   np.zeros((480, 640, 4), np.uint8)])
def test_wrong_format_frame(pipe: BeaconPipeline, frame: np.ndarray) -> None:
    with pytest.raises(FrameError, match=r"x\.png: image must be 8-bit 3-channel BGR"):
        pipe(frame, name="x.png")


def test_pipeline_needs_beacon_classes(renderer: Renderer, colors: ColorTable) -> None:
    other = ColorTable(("red", "green", "blue"), colors.table)
    with pytest.raises(ColorTableError, match="red"):
        BeaconPipeline(renderer.camera.calibration(), other)


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="downsample"):
        PipelineConfig(downsample=3)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="min_area_px"):
        PipelineConfig(min_area_px=float("nan"))


def test_result_json(renderer: Renderer, pipe: BeaconPipeline) -> None:
    ok = pipe(renderer.render((0.0, -2.0, 0.0)).image).to_json()
    assert ok["status"] == "OK" and len(ok["zeta"]) == 3  # type: ignore[arg-type]
    missing = pipe(renderer.render((0.0, -1.5, -0.5)).image).to_json()
    assert missing["zeta"] is None and missing["status"] == "MISSING_BEACON"


@pytest.mark.parametrize(("q", "missing"), [
    ((-1.0, -3.0, 0.3), {2, 3}),  # turned left of the landmark: b2, b3 beyond the right edge
    ((-0.083, -1.93, 0.308), {3}),
    ((0.0, -2.0, 0.7), {2, 3}),
    ((0.0, -2.0, -0.7), {1, 2}),
])
def test_a_partly_seen_landmark_gives_the_bearings_of_the_beacons_found(
    renderer: Renderer, pipe: BeaconPipeline, q: tuple[float, float, float], missing: set[int]
) -> None:
    """MISSING_BEACON still reports where the other beacons are (``seen_zeta``), for the search."""
    f = renderer.render(q, Disturbance(), seed=3)
    res = pipe(f.image, name="render")
    in_lens = {i + 1 for i, z in enumerate(f.zeta_true) if abs(z - math.pi / 2) < math.atan(320 / 520) - 0.02}
    assert {1, 2, 3} - in_lens == missing  # the scene is what the test says
    assert res.status in (Status.MISSING_BEACON, Status.AT_IMAGE_EDGE), res.detail
    for i in range(3):
        if i + 1 in missing and res.status is Status.MISSING_BEACON:
            assert math.isnan(res.seen_zeta[i])
        elif i + 1 not in missing:
            assert bearing_error_deg(res.seen_zeta[i], f.zeta_true[i]) < 0.3
    assert res.to_json()["seen_zeta"] == [None if math.isnan(z) else float(z) for z in res.seen_zeta]


def test_an_ok_frame_has_seen_zeta_equal_to_zeta(renderer: Renderer, pipe: BeaconPipeline) -> None:
    res = pipe(renderer.render((0.0, -2.0, 0.0), Disturbance()).image)
    assert res.status is Status.OK and res.zeta is not None
    np.testing.assert_array_equal(res.seen_zeta, res.zeta)


def test_nothing_seen_has_no_bearings(renderer: Renderer, pipe: BeaconPipeline) -> None:
    res = pipe(renderer.render((0.0, -2.0, math.pi), Disturbance()).image)  # facing away
    assert res.status is Status.MISSING_BEACON and np.isnan(res.seen_zeta).all()
