"""Regions of interest (vision/tracking.py, BeaconPipeline.search with rois): a tracked frame's result is the
untracked one bit for bit — on long rendered walks, with a beacon-coloured decoy coming into view, and in each
case where the regions cannot prove it (then the frame is searched whole) — and the bounds the proof rests on
hold for every colour."""

from __future__ import annotations

import dataclasses
from collections import Counter

import cv2
import numpy as np
import pytest

from bench.vision import PreviousPipeline, result_difference, walking_frames
from runtime.config import load_config
from runtime.processes import wiring
from runtime.twin import Twin
from sim_backend.render import Cylinder, Disturbance, Renderer, color_samples
from vision.blobs import Blob, blob_order, extract_blobs
from vision.color_lut import ColorTable, build_color_table, side_facets
from vision.pipeline import (
    FALLBACK_BORDER,
    FALLBACK_EMPTY,
    FALLBACK_OUTSIDE,
    FALLBACK_TIE,
    BeaconPipeline,
    Status,
    downsample,
    merge_rois,
)
from vision.tracking import BeaconTracker, TrackMargins, TrackState, next_state, track

CFG = load_config(None, [])


@pytest.fixture(scope="module")
def pipe() -> BeaconPipeline:
    return wiring.beacon_pipeline(CFG)[0]


@pytest.fixture(scope="module")
def walk() -> list[np.ndarray]:
    return walking_frames(300, CFG)  # 10 s: the search turn (beacons missing), then the walk to the goal


def _run(pipe: BeaconPipeline, frames: list[np.ndarray], full_search_every: int = 30
         ) -> tuple[BeaconTracker, Counter[str], list[int], list[str]]:
    """Tracked and untracked side by side; asserts identity frame by frame, field by field. Returns the
    tracker, the status counts, the number of blobs of each frame found from ROIs, the statuses in order."""
    tracker = BeaconTracker(pipe, full_search_every)
    order: list[str] = []
    roi_blobs: list[int] = []
    for i, frame in enumerate(frames):
        tracked = tracker(frame, name=f"frame {i}")
        untracked = pipe(frame)
        assert result_difference(tracked, untracked) == "", (i, result_difference(tracked, untracked),
                                                             tracker.last)
        order.append(untracked.status.value)
        if tracker.last is not None and tracker.last.from_rois:
            roi_blobs.append(len(untracked.blobs))
    return tracker, Counter(order), roi_blobs, order


def test_tracked_is_untracked_bit_for_bit_on_a_walk(pipe: BeaconPipeline, walk: list[np.ndarray]) -> None:
    tracker, statuses, _, _ = _run(pipe, walk)
    assert statuses["OK"] > 200 and statuses["MISSING_BEACON"] > 10  # the walk has both
    assert tracker.searches["rois"] > 0.75 * statuses["OK"]  # most OK frames were searched in their ROIs
    assert not tracker.fallbacks  # the margins hold on this walk


def test_every_frame_after_an_ok_one_is_searched_in_rois(pipe: BeaconPipeline, walk: list[np.ndarray]) -> None:
    tracker, _, _, order = _run(pipe, walk, full_search_every=10_000)
    assert not tracker.fallbacks
    assert tracker.searches["rois"] == sum(a == "OK" for a in order[:-1])


def test_full_search_every_frame_is_the_untracked_pipeline(pipe: BeaconPipeline, walk: list[np.ndarray]) -> None:
    tracker, _, _, _ = _run(pipe, walk[60:120], full_search_every=1)
    assert tracker.searches["rois"] == 0 and tracker.searches["whole frame"] == 60


def test_a_decoy_in_view_is_tracked_as_one_more_region(pipe: BeaconPipeline) -> None:
    """A rendered beacon-coloured cylinder near the landmark: untracked says AMBIGUOUS while it is as large as
    the beacon; tracked says the same, frame by frame, and keeps an ROI on it (its blob) when OK."""
    base = wiring.renderer_factory(CFG)()
    decoy = Cylinder(-2.0, 3.0, 0.06, 0.5, base.scene.beacons[2].bgr)
    frames = walking_frames(240, CFG, renderer=Renderer(base.camera, dataclasses.replace(base.scene,
                                                                                          objects=(decoy,))))
    _, statuses, roi_blobs, _ = _run(pipe, frames)
    assert statuses["AMBIGUOUS"] > 0 and statuses["OK"] > 100
    assert sum(n >= 4 for n in roi_blobs) > 10  # frames with the decoy in view, found from ROIs all the same


def test_a_blob_appearing_outside_the_regions_is_caught(pipe: BeaconPipeline, walk: list[np.ndarray],
                                                        colours: tuple[tuple[int, int, int], ...]) -> None:
    """On the walk, from frame 150 on, a patch of b3's colour as large as b3 where no ROI is: that very frame
    the bound outside the ROIs sends the search to the whole frame (AMBIGUOUS), and it is tracked after."""
    frames = [f.copy() for f in walk[100:200]]
    for f in frames[50:]:
        f[30:80, 40:54] = colours[2]
    tracker = BeaconTracker(pipe)
    for i, frame in enumerate(frames):
        tracked, untracked = tracker(frame), pipe(frame)
        assert result_difference(tracked, untracked) == "", i
        assert tracker.last is not None
        if i == 50:
            assert untracked.status is Status.AMBIGUOUS and tracker.last.fallback == FALLBACK_OUTSIDE
    assert tracker.fallbacks == Counter({FALLBACK_OUTSIDE: 1})


def test_the_twin_pixel_level_tracks_as_the_process_does() -> None:
    tracked = Twin(CFG, (-0.083, -1.93, 0.308), level="pixels", seed=1)
    assert isinstance(tracked.vision, BeaconTracker) and tracked.vision.full_search_every == 30
    off = Twin(load_config(None, ["vision.track_rois=false"]), (-0.083, -1.93, 0.308), level="pixels", seed=1)
    assert off.vision is off.pipeline


# ---- each reason to search the whole frame ---------------------------------------------------------------


def _frame(boxes: list[tuple[int, int, int, int, tuple[int, int, int]]]) -> np.ndarray:
    img = np.full((480, 640, 3), 110, np.uint8)
    for x, y, w, h, bgr in boxes:
        cv2.rectangle(img, (x, y), (x + w - 1, y + h - 1), bgr, -1)
    return img


@pytest.fixture(scope="module")
def colours(pipe: BeaconPipeline) -> tuple[tuple[int, int, int], ...]:
    """Each beacon's median colour as the simulated camera renders it (flat rectangles of it are classified)."""
    f = wiring.renderer_factory(CFG)().render((0.0, -2.0, 0.0), Disturbance(noise_sigma=0.0))
    out = tuple(tuple(int(v) for v in np.median(f.image[f.labels == i], axis=0)) for i in (1, 2, 3))
    lab = pipe.colors.classify(np.array([out], np.uint8))
    assert lab.tolist() == [[1, 2, 3]]
    return out  # type: ignore[return-value]


BEACONS = [(150, 200, 12, 60), (300, 200, 12, 60), (450, 200, 12, 60)]


def _rois(boxes: list[tuple[int, int, int, int]], m: int = 4) -> list[tuple[int, int, int, int]]:
    """ROIs (half resolution) around full-resolution boxes, ``m`` half-res pixels of margin."""
    return [(x // 2 - m, y // 2 - m, (x + w) // 2 + m, (y + h) // 2 + m) for x, y, w, h in boxes]


def _check(pipe: BeaconPipeline, frame: np.ndarray, rois: list[tuple[int, int, int, int]], from_rois: bool,
           fallback: str = "") -> Status:
    found = pipe.search(frame, rois=rois)
    assert result_difference(found.result, pipe(frame)) == ""
    assert (found.from_rois, found.fallback) == (from_rois, fallback)
    return found.result.status


def test_rois_around_the_beacons_are_enough(pipe: BeaconPipeline, colours: tuple[tuple[int, int, int], ...]) -> None:
    frame = _frame([(*b, c) for b, c in zip(BEACONS, colours, strict=True)])
    assert _check(pipe, frame, _rois(BEACONS), True) is Status.OK
    specks = frame.copy()
    specks[100, 100] = specks[101, 100] = specks[300, 601] = colours[0]  # fewer than a blob's pixels outside
    assert _check(pipe, specks, _rois(BEACONS), True) is Status.OK


def test_a_region_cutting_a_beacon(pipe: BeaconPipeline, colours: tuple[tuple[int, int, int], ...]) -> None:
    frame = _frame([(*b, c) for b, c in zip(BEACONS, colours, strict=True)])
    rois = _rois(BEACONS)
    rois[1] = (rois[1][0], rois[1][1] + 20, rois[1][2], rois[1][3])  # its top cuts b2
    assert _check(pipe, frame, rois, False, FALLBACK_OUTSIDE) is Status.OK
    # a speck of b1's colour, 3 × 2 half-resolution pixels, across the right border of b1's region: too few
    # pixels outside for a blob, but one may go on outside, so the region proves nothing
    x1 = _rois(BEACONS)[0][2]
    speck = frame.copy()
    speck[220:224, 2 * (x1 - 2):2 * (x1 + 1)] = colours[0]
    assert _check(pipe, speck, _rois(BEACONS), False, FALLBACK_BORDER) is Status.OK


def test_a_beacon_coloured_blob_outside_the_regions(pipe: BeaconPipeline,
                                                    colours: tuple[tuple[int, int, int], ...]) -> None:
    decoy = (560, 100, 12, 60, colours[2])
    frame = _frame([*[(*b, c) for b, c in zip(BEACONS, colours, strict=True)], decoy])
    assert _check(pipe, frame, _rois(BEACONS), False, FALLBACK_OUTSIDE) is Status.AMBIGUOUS
    assert _check(pipe, frame, _rois([*BEACONS, decoy[:4]]), True) is Status.AMBIGUOUS  # the decoy in an ROI too
    assert _check(pipe, frame, _rois(BEACONS[:2]), False, FALLBACK_OUTSIDE) is Status.AMBIGUOUS  # b3 outside


def test_blobs_of_the_same_area_are_ordered_alike(pipe: BeaconPipeline,
                                                  colours: tuple[tuple[int, int, int], ...]) -> None:
    twin_b1 = (40, 330, 12, 60, colours[0])  # as large as b1 (and b2, b3): ordered by position, not by search
    frame = _frame([*[(*b, c) for b, c in zip(BEACONS, colours, strict=True)], twin_b1])
    assert _check(pipe, frame, _rois([*BEACONS, twin_b1[:4]]), True) is Status.AMBIGUOUS


def test_two_blobs_with_the_same_area_and_box_origin(pipe: BeaconPipeline,
                                                     colours: tuple[tuple[int, int, int], ...]) -> None:
    """A 2 × 7 block (less a corner) and an L around it: both 13 pixels, both boxes start at the same pixel.
    Their order in the whole-frame search depends on the column runs; the ROI search cannot reproduce it."""
    frame = _frame([(*b, c) for b, c in zip(BEACONS, colours, strict=True)])
    half = np.zeros((240, 320), bool)
    r0, c0 = 170, 60
    half[r0:r0 + 2, c0:c0 + 7] = True
    half[r0 + 1, c0 + 6] = False  # the block: 13
    half[r0:r0 + 4, c0 + 9] = True
    half[r0 + 3, c0:c0 + 9] = True  # the L: 4 + 9 = 13, top at r0, left at c0
    frame[np.repeat(np.repeat(half, 2, axis=0), 2, axis=1)] = colours[2]
    rois = [*_rois(BEACONS), (c0 - 3, r0 - 3, c0 + 13, r0 + 7)]
    assert _check(pipe, frame, rois, False, FALLBACK_TIE) is Status.OK  # (too small to compete with b3)


def test_regions_outside_the_image_and_dark_frames(pipe: BeaconPipeline,
                                                   colours: tuple[tuple[int, int, int], ...]) -> None:
    frame = _frame([(*b, c) for b, c in zip(BEACONS, colours, strict=True)])
    assert _check(pipe, frame, [(400, 300, 500, 400), (-50, -50, 0, 10)], False, FALLBACK_EMPTY) is Status.OK
    dark = (frame // 12).astype(np.uint8)
    assert _check(pipe, dark, _rois(BEACONS), False) is Status.TOO_DARK


# ---- the state ----------------------------------------------------------------------------------------------


def test_the_state_predicts_and_schedules(pipe: BeaconPipeline, walk: list[np.ndarray]) -> None:
    s = TrackState(((10, 20, 18, 70),), ((2.0, -3.0),), 0, ((100, 100, 110, 130),))
    (a, b) = s.rois(TrackMargins(3, 0.05))
    assert a == (10 + 2 - 6, 20 - 3 - 9, 18 + 2 + 6, 70 - 3 + 9)  # moved by (2, −3), grown by 3 + ⌈5 % + |d|⌉
    assert b == (100 + 2 - 6, 100 - 3 - 8, 110 + 2 + 6, 130 - 3 + 8)  # the beacons' mean motion
    fresh = TrackState(((10, 20, 18, 70),), None, 0)  # motion unknown: 6 more on every side
    assert fresh.rois(TrackMargins(3, 0.05)) == [(10 - 10, 20 - 12, 18 + 10, 70 + 12)]
    state = None
    since: list[int] = []
    for frame in walk[100:160]:
        found, state = track(pipe, frame, state, full_search_every=7)
        assert state is not None and found.result.ok
        since.append(state.since_full)
    assert max(since) == 6 and since.count(0) >= 60 // 7  # a whole-frame search at least every 7th frame
    bad = dataclasses.replace(track(pipe, walk[100], None)[0], result=pipe(np.zeros((480, 640, 3), np.uint8)))
    assert next_state(state, bad) is None  # after a frame that is not OK: the whole frame
    tracker = BeaconTracker(pipe)
    tracker(walk[100])
    assert tracker.state is not None
    tracker.reset()
    assert tracker.state is None
    with pytest.raises(ValueError, match="full_search_every"):
        BeaconTracker(pipe, 0)


def test_merge_rois() -> None:
    assert merge_rois([(0, 0, 10, 10), (5, 5, 20, 20), (30, 30, 40, 40)], 100, 100) == [(0, 0, 20, 20),
                                                                                         (30, 30, 40, 40)]
    assert merge_rois([(-5, -5, 3, 3), (95, 95, 120, 130), (50, 50, 50, 60)], 100, 100) == [(0, 0, 3, 3),
                                                                                            (95, 95, 100, 100)]
    assert merge_rois([(0, 0, 10, 10), (10, 0, 20, 10)], 100, 100) == [(0, 0, 10, 10), (10, 0, 20, 10)]  # touching


# ---- the bounds, on every colour -------------------------------------------------------------------------------


def _all_bgr(r: int) -> np.ndarray:
    """The 65536 colours with red ``r``: pixel (g, b)."""
    img = np.empty((256, 256, 3), np.uint8)
    img[..., 0] = np.arange(256, dtype=np.uint8)[None, :]
    img[..., 1] = np.arange(256, dtype=np.uint8)[:, None]
    img[..., 2] = r
    return img


def test_the_bgr_table_is_the_yuv_table_of_opencvs_yuv(pipe: BeaconPipeline, walk: list[np.ndarray]) -> None:
    colors = pipe.colors
    bgr = colors.bgr()
    for r in range(0, 256, 5):  # a fifth of all colours, every class
        img = _all_bgr(r)
        assert np.array_equal(bgr.classify(img), colors.classify_yuv(cv2.cvtColor(img, cv2.COLOR_BGR2YUV)))
    for frame in walk[::25]:
        view = frame[13:401, 7:600]  # a view, as the pipeline passes regions
        assert np.array_equal(bgr.classify(view), colors.classify_yuv(cv2.cvtColor(view, cv2.COLOR_BGR2YUV)))
    assert np.array_equal(colors.classify(walk[100]), colors.classify_yuv(cv2.cvtColor(walk[100],
                                                                                       cv2.COLOR_BGR2YUV)))


def test_bgr_facets_hold_every_colour_of_each_class(pipe: BeaconPipeline) -> None:
    bgr = pipe.colors.bgr()
    for r in range(256):
        img = _all_bgr(r)
        radial = cv2.transform(img, bgr.facets)
        wedge = cv2.min(radial, cv2.min(*(cv2.transform(img, m) for m in bgr.sides)))
        lab = bgr.table[r << 16:(r + 1) << 16].reshape(256, 256)
        for c in (1, 2, 3):
            assert (wedge[..., c - 1][lab == c] >= 1).all(), (r, c)  # (the wedge is within the radial bound)


def test_yuv_facets_hold_every_yuv_value_of_each_class(pipe: BeaconPipeline) -> None:
    colors = pipe.colors
    rows = [colors.facets(), *side_facets(colors.table)]
    img = np.empty((256, 256, 3), np.uint8)
    img[..., 1] = np.arange(256, dtype=np.uint8)[:, None]
    img[..., 2] = np.arange(256, dtype=np.uint8)[None, :]
    for y in range(256):
        img[..., 0] = y
        out = [cv2.transform(img, m) for m in rows]
        lab = colors.classify_yuv(img)
        for c in (1, 2, 3):
            for o in out:
                assert (o[..., c - 1][lab == c] >= 1).all(), (y, c)


def test_the_facets_are_tight_enough_to_be_useful(pipe: BeaconPipeline, walk: list[np.ndarray]) -> None:
    """On rendered frames the bound counts few more pixels than there are classified ones; in the default
    scene, whose clutter has the beacons' saturation at other hues, the wedge removes most of the rest."""
    bgr = pipe.colors.bgr()
    for frame in walk[100::40]:
        small = downsample(frame, 2)
        possible = int(cv2.countNonZero(cv2.transform(small, bgr.facets).reshape(small.shape[0], -1)))
        classified = int(np.count_nonzero(bgr.classify(small)))
        assert classified <= possible <= 1.5 * classified + 50
    cluttered = Renderer()  # the default scene and beacon colours, with a table learnt from it
    other = BeaconPipeline(cluttered.camera.calibration(), build_color_table(color_samples(cluttered))).colors.bgr()
    extra_radial = extra_wedge = 0
    for i, x in enumerate(np.linspace(-1.5, 1.5, 6)):
        small = downsample(cluttered.render((float(x), -2.5, -0.2 * float(x)), seed=i).image, 2)
        radial = cv2.transform(small, other.facets)
        wedge = cv2.min(radial, cv2.min(*(cv2.transform(small, m) for m in other.sides)))
        classified = int(np.count_nonzero(other.classify(small)))
        extra_radial += int(cv2.countNonZero(radial.reshape(240, -1))) - classified
        extra_wedge += int(cv2.countNonZero(wedge.reshape(240, -1))) - classified
    assert 0 <= extra_wedge < 0.3 * extra_radial


def test_a_table_without_a_class_gets_a_never_facet() -> None:
    table = np.zeros((64, 64, 64), np.uint8)
    table[20:30, 40:50, 40:50] = 1  # class 2 and 3 empty
    m = ColorTable(("b1", "b2", "b3"), table).facets()
    assert (m[1] == (0, 0, 0, -1)).all() and (m[2] == (0, 0, 0, -1)).all()


def test_the_luma_bound_holds(pipe: BeaconPipeline, walk: list[np.ndarray]) -> None:
    bgr = pipe.colors.bgr()
    assert 0.5 <= bgr.luma_error < 0.6  # rounding to the nearest grey level, and OpenCV's fixed point
    rng = np.random.default_rng(3)
    images = [downsample(f, 2) for f in walk[::30]]
    images += [rng.integers(0, 256, (240, 320, 3), dtype=np.uint8) for _ in range(5)]
    images += [(f // 13).astype(np.uint8) for f in images[:4]]
    for img in images:
        lo, hi = bgr.mean_luma_bounds(img)
        assert lo <= cv2.mean(cv2.cvtColor(img, cv2.COLOR_BGR2YUV))[0] <= hi and hi - lo < 1.3


def test_downsample_is_the_rounded_two_by_two_mean() -> None:
    """Every sum of four 8-bit values (0 … 1020), in each channel, and random frames."""
    img = np.zeros((480, 640, 3), np.uint8)
    blocks = np.arange(240 * 320).reshape(240, 320)
    for ch in range(3):
        total = (blocks + 97 * ch) % 1021
        parts = [np.clip(total - 255 * k, 0, 255) for k in range(4)]  # four values summing to total
        img[0::2, 0::2, ch], img[0::2, 1::2, ch], img[1::2, 0::2, ch], img[1::2, 1::2, ch] = parts
    rng = np.random.default_rng(0)
    for f in [img, *[rng.integers(0, 256, (480, 640, 3), dtype=np.uint8) for _ in range(3)]]:
        q = f.astype(np.int32)
        mean = (q[0::2, 0::2] + q[0::2, 1::2] + q[1::2, 0::2] + q[1::2, 1::2] + 2) // 4
        assert np.array_equal(downsample(f, 2), mean)
        assert np.array_equal(downsample(f, 2), cv2.resize(f, (320, 240), interpolation=cv2.INTER_AREA))


# ---- the current untracked pipeline is the previous one ------------------------------------------------------


def test_the_whole_frame_search_gives_the_previous_results(pipe: BeaconPipeline, walk: list[np.ndarray]) -> None:
    """Against the pipeline before regions of interest (kept in bench/vision.py): every result field equal; the
    blobs equal but for their own centroids (now relative to their boxes: at most a rounding apart)."""
    previous = PreviousPipeline(pipe.calibration, ColorTable(pipe.colors.class_names, pipe.colors.table),
                                pipe.config)
    for frame in walk[::3]:
        now, before = pipe(frame), previous(frame)
        assert result_difference(now, before, blobs=False) == ""
        earlier = sorted(before.blobs, key=blob_order)  # equal areas: now ordered by position
        assert [(b.cls, b.area, b.bbox, b.class_counts) for b in now.blobs] == [
            (b.cls, b.area, b.bbox, b.class_counts) for b in earlier]
        for p, q in zip(now.blobs, earlier, strict=True):
            assert np.array_equal(p.mask, q.mask)
            assert np.allclose(p.centroid, q.centroid, rtol=0, atol=1e-9)


def test_the_batched_refinement_is_the_per_beacon_one(pipe: BeaconPipeline, walk: list[np.ndarray]) -> None:
    """Including neighbourhoods that leave the frame (never after the edge check, but the code clips them)."""
    previous = PreviousPipeline(pipe.calibration, ColorTable(pipe.colors.class_names, pipe.colors.table),
                                pipe.config)
    bgr = pipe.colors.bgr()
    for frame in walk[100::20]:
        blobs = extract_blobs(bgr.classify(downsample(frame, 2)), 3, 10)[:3]
        assert len(blobs) == 3
        for dx, dy in ((0, 0), (-blobs[0].bbox[0], -blobs[0].bbox[1])):  # then the first blob moved to the corner
            moved = [Blob(b.cls, b.area, b.centroid, (b.bbox[0] + dx * (i == 0), b.bbox[1] + dy * (i == 0),
                          *b.bbox[2:]), b.class_counts, b.mask) for i, b in enumerate(blobs)]  # fmt: skip
            assert pipe._refine(frame, moved, 2) == [previous._previous_refine(frame, b, c, 2)
                                                     for c, b in zip((1, 2, 3), moved, strict=True)]
        # a neighbourhood wholly outside the frame (the previous code failed on it; never passed in use): None
        gone = [Blob(b.cls, b.area, b.centroid, (-b.bbox[2] - 5, b.bbox[1], *b.bbox[2:]), b.class_counts, b.mask)
                if i == 1 else b for i, b in enumerate(blobs)]  # fmt: skip
        assert pipe._refine(frame, gone, 2)[1] is None
        one = BeaconPipeline(pipe.calibration, pipe.colors, dataclasses.replace(pipe.config, downsample=1))
        full = extract_blobs(bgr.classify(frame), 3, 40)[:3]
        assert one._refine(frame, full, 1) == [previous._previous_refine(frame, b, c, 1)
                                               for c, b in zip((1, 2, 3), full, strict=True)]
