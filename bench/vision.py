"""Timing of the vision pipeline per 640×480 frame on one core (``cv2.setNumThreads(1)``).

    python -m bench.vision [--frames 300] [--repeat 3] [--full-search-every 30] [--no-stages]

The comparison, on one realistic sequence: the lockstep twin's robot (runtime/twin.py, default disturbances:
gait pitch and roll, slip) searching for the landmark from outside Q, then walking to the goal, each camera
frame rendered as the simulated camera renders it (the configured scene, the pose's pitch and roll, sensor
noise). Every frame, in order, goes through

- **previous**: the pipeline as it was before regions of interest (kept verbatim below, only to be measured
  beside the current one in the same run — there is no other copy of it to run);
- **untracked**: ``BeaconPipeline(frame)``, the whole-frame search (what replay runs);
- **tracked**: ``BeaconTracker(pipeline)`` (what the vision process and the twin's pixel level run),

interleaved frame by frame (the order rotating), so that the three see the same machine load. Printed: per-frame
median and p90 of wall-clock and of thread CPU time (``time.thread_time``: not counting the time the thread
waited for a core — the better figure on a loaded machine), the ratios previous / tracked and untracked /
tracked, how the tracked frames were searched, and the machine line (``runtime.figures.machine``, with the load
average). The results are checked identical: tracked against untracked field by field (blobs included),
previous against untracked on every field of the result (the blobs' own centroids are now computed relative
to their boxes, so they may differ from the previous ones in the last bit; the bearings never do).

Then (unless ``--no-stages``) the stages of the current pipeline and the colour-table variants.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

import cv2
import numpy as np

from runtime.config import RobotConfig, load_config
from runtime.figures import machine
from runtime.processes import wiring
from runtime.twin import Twin
from sim_backend.render import Disturbance, Renderer
from vision.bearings import bearings_from_normalised, coarse_bearings, line_offset, undistort_to_normalised
from vision.blobs import Blob, _column_runs, extract_blobs
from vision.color_lut import ColorTable, flat_index
from vision.pipeline import BeaconPipeline, BearingResult, Status, downsample
from vision.tracking import DEFAULT_FULL_SEARCH_EVERY, BeaconTracker

WALK_START = (-1.0, -3.0, 0.3)
"""Outside Q: the supervisor first turns to find the landmark (frames with beacons missing), then walks."""


# ----------------------------------------------------------------------------------------------------------
# the walking sequence


class _CameraPoses(Twin):
    """The twin at the bearings level, recording the true pose, pitch and roll at each camera exposure."""

    def __init__(self, cfg: RobotConfig, start: tuple[float, float, float], seed: int) -> None:
        super().__init__(cfg, start, level="bearings", seed=seed)
        self.exposures: list[tuple[tuple[float, float, float], float, float]] = []

    def camera(self, state: Any) -> None:
        self.exposures.append(((state.x_m, state.y_m, state.theta_rad), state.pitch_rad, state.roll_rad))
        super().camera(state)


def walking_frames(n: int, cfg: RobotConfig | None = None, start: tuple[float, float, float] = WALK_START,
                   seed: int = 2, renderer: Renderer | None = None) -> list[np.ndarray]:
    """``n`` consecutive camera frames (30 frames/s) of the robot walking from ``start``, rendered (by the
    configuration's simulated camera unless ``renderer`` is given)."""
    cfg = cfg or load_config(None, [])
    twin = _CameraPoses(cfg, start, seed)
    twin.run(n / cfg.sim_robot.truth_rate_hz + 1.0)
    renderer = renderer or wiring.renderer_factory(cfg)()
    frames = []
    for i, (pose, pitch, roll) in enumerate(twin.exposures[:n]):
        d = Disturbance(roll_rad=roll, pitch_rad=pitch, noise_sigma=cfg.sim_robot.pixel_noise_std)
        frames.append(renderer.render(pose, d, seed=i).image)
    return frames


# ----------------------------------------------------------------------------------------------------------
# the previous implementation (vision/pipeline.py and vision/blobs.py before regions of interest), verbatim
# but for names; measured beside the current one, never used elsewhere


def _previous_extract_blobs(labels: np.ndarray, n_classes: int, min_area: int) -> list[Blob]:
    mask01 = np.minimum(labels, 1)
    blobs: list[Blob] = []
    for x0, x1 in _column_runs(mask01, min_area):
        strip = mask01[:, x0:x1]
        rows = np.flatnonzero(cv2.reduce(strip, 1, cv2.REDUCE_MAX).ravel())
        y0, y1 = int(rows[0]), int(rows[-1]) + 1
        sub = strip[y0:y1]
        n, comp, stats, cents = cv2.connectedComponentsWithStats(sub, connectivity=4, ltype=cv2.CV_32S)
        for k in range(1, n):
            area = int(stats[k, cv2.CC_STAT_AREA])
            if area < min_area:
                continue
            x, y, w, h = (int(v) for v in stats[k, :4])
            in_blob = comp[y:y + h, x:x + w] == k
            cls_roi = labels[y0 + y:y0 + y + h, x0 + x:x0 + x + w]
            counts = np.bincount(cls_roi[in_blob], minlength=n_classes + 1)[: n_classes + 1]
            cls = int(np.argmax(counts[1:]) + 1)
            blobs.append(Blob(cls, area, (float(cents[k, 0]) + x0, float(cents[k, 1]) + y0),
                              (x + x0, y + y0, w, h), tuple(int(c) for c in counts),
                              in_blob.astype(np.uint8) * 255))
    blobs.sort(key=lambda b: -b.area)
    return blobs


def _previous_classify(colors: ColorTable, bgr: np.ndarray) -> np.ndarray:
    return np.take(colors.flat, flat_index(cv2.cvtColor(bgr, cv2.COLOR_BGR2YUV)))


_K3 = np.ones((3, 3), np.uint8)


class PreviousPipeline(BeaconPipeline):
    """The pipeline before regions of interest: 64³ YUV table, INTER_AREA, per-beacon refinement."""

    def __call__(self, frame: np.ndarray, name: str = "frame") -> BearingResult:
        result = self._previous(frame, name)
        if result.zeta is not None:
            return replace(result, seen_zeta=np.asarray(result.zeta, dtype=float).copy())
        if not np.isfinite(result.centroids_px).any():
            return result
        return replace(result, seen_zeta=coarse_bearings(result.centroids_px, self._k, self._d))

    def _previous(self, frame: np.ndarray, name: str) -> BearingResult:
        self.check_frame(frame, name)
        cfg = self.config
        s = cfg.downsample
        h, w = frame.shape[:2]
        small = frame if s == 1 else cv2.resize(frame, (w // s, h // s), interpolation=cv2.INTER_AREA)
        yuv = cv2.cvtColor(small, cv2.COLOR_BGR2YUV)
        nan3 = np.full((3, 2), np.nan)
        mean_y = cv2.mean(yuv)[0]
        if mean_y < cfg.dark_luma:
            return BearingResult(Status.TOO_DARK, None, nan3, np.zeros(3),
                                 detail=f"mean luminance {mean_y:.1f} < {cfg.dark_luma}")
        labels = np.take(self.colors.flat, flat_index(yuv))
        area_scale = s * s
        min_area = max(1, int(cfg.min_area_px / area_scale))
        blobs = _previous_extract_blobs(labels, 3, min_area)
        blobs_t = tuple(blobs)
        merge_px = max(1.0, 0.5 * cfg.min_area_px / area_scale)
        chosen: list[Blob] = []
        cents = nan3.copy()
        areas = np.zeros(3)
        missing: list[int] = []
        ambiguous: tuple[int, str] | None = None
        for c in (1, 2, 3):
            cands = [b for b in blobs if c in b.significant_classes(merge_px, cfg.merge_fraction) or b.cls == c]
            if not cands:
                missing.append(c)
                continue
            cands.sort(key=lambda b: -b.class_counts[c])
            best = cands[0]
            if ambiguous is None and len(cands) > 1 and (
                cands[1].class_counts[c] >= cfg.ambiguity_ratio * best.class_counts[c]
            ):
                ambiguous = (c, f"b{c}: blobs of {best.class_counts[c] * area_scale} and "
                                f"{cands[1].class_counts[c] * area_scale} px")
            chosen.append(best)
            cents[c - 1] = (best.centroid[0] * s + (s - 1) / 2.0, best.centroid[1] * s + (s - 1) / 2.0)
            areas[c - 1] = best.class_counts[c] * area_scale
        if missing:
            names = ", ".join(f"b{c}" for c in missing)
            return BearingResult(Status.MISSING_BEACON, None, cents, areas, blobs=blobs_t,
                                 detail=f"no blob of class {names} with ≥ {cfg.min_area_px:g} px")
        if ambiguous is not None:
            cents[ambiguous[0] - 1] = np.nan
            areas[ambiguous[0] - 1] = 0.0
            return BearingResult(Status.AMBIGUOUS, None, cents, areas, blobs=blobs_t, detail=ambiguous[1])
        for c, b in zip((1, 2, 3), chosen, strict=True):
            others = [k for k in b.significant_classes(merge_px, cfg.merge_fraction) if k != c]
            if others or len({id(x) for x in chosen}) < 3:
                names = ", ".join(f"b{k}" for k in sorted({c, *others}))
                return BearingResult(Status.MERGED, None, cents, areas, blobs=blobs_t,
                                     detail=f"one blob holds the classes {names}")
        for i in range(3):
            for j in range(i + 1, 3):
                (xi, _, wi, _), (xj, _, wj, _) = chosen[i].bbox, chosen[j].bbox
                gap = max(xj - (xi + wi), xi - (xj + wj)) * s
                if gap < cfg.min_gap_px:
                    return BearingResult(Status.MERGED, None, cents, areas, blobs=blobs_t,
                                         detail=f"b{i + 1} and b{j + 1} are {max(gap, 0)} px apart "
                                                f"(< {cfg.min_gap_px:g})")
        m = cfg.edge_margin_px
        for c, b in zip((1, 2, 3), chosen, strict=True):
            x, y, bw, bh = b.bbox
            if x * s <= m or y * s <= m or (x + bw) * s >= w - m or (y + bh) * s >= h - m:
                return BearingResult(Status.AT_IMAGE_EDGE, None, cents, areas, blobs=blobs_t,
                                     detail=f"b{c} touches the image border")
        heights = np.array([b.bbox[3] * s for b in chosen], dtype=float)
        if cfg.refine:
            for i, (c, b) in enumerate(zip((1, 2, 3), chosen, strict=True)):
                ref = self._previous_refine(frame, b, c, s)
                if ref is not None:
                    cents[i], areas[i], heights[i] = ref
        aspect = areas / np.maximum(heights, 1.0) ** 2
        worst = int(np.argmin(aspect))
        if aspect[worst] < cfg.min_relative_aspect * aspect.max():
            return BearingResult(Status.PARTIALLY_OCCLUDED, None, cents, areas, blobs=blobs_t,
                                 detail=f"b{worst + 1} is {aspect[worst] / aspect.max():.2f} as wide for its "
                                        f"height as the widest beacon (< {cfg.min_relative_aspect:g})")
        xn = undistort_to_normalised(cents, self._k, self._d)
        zeta, slope, _ = bearings_from_normalised(xn, formula=cfg.roll_formula,
                                                  pitch_compensation=cfg.pitch_compensation)
        if not math.isfinite(slope) or abs(math.atan(slope)) > cfg.max_roll_rad:
            return BearingResult(Status.TILTED, None, cents, areas, slope, blobs=blobs_t,
                                 detail=f"beacon line slope {slope:.3f} beyond ±{cfg.max_roll_rad} rad")
        off = line_offset(xn[:, 0], xn[:, 1], slope)
        off_px = np.abs(off - off.mean()) * self.calibration.fy
        min_h = min(b.bbox[3] for b in chosen) * s
        if off_px.max() > cfg.collinear_tol * min_h:
            return BearingResult(Status.NOT_COLLINEAR, None, cents, areas, slope, blobs=blobs_t,
                                 detail=f"a centroid is {off_px.max():.1f} px off the beacon line "
                                        f"(> {cfg.collinear_tol:g} × {min_h} px)")
        if not (zeta[0] > zeta[1] > zeta[2]):
            return BearingResult(Status.OUT_OF_ORDER, None, cents, areas, slope, blobs=blobs_t,
                                 detail="beacons are not in the order 1, 2, 3 from left to right")
        return BearingResult(Status.OK, zeta, cents, areas, slope, blobs=blobs_t)

    def _previous_refine(self, frame: np.ndarray, blob: Blob, cls: int, s: int
                         ) -> tuple[tuple[float, float], float, float] | None:
        x, y, bw, bh = blob.bbox
        fh, fw = frame.shape[:2]
        if s == 1:
            x0, y0 = x, y
            near = blob.mask
        else:
            grown = cv2.resize(blob.mask, (bw * s, bh * s), interpolation=cv2.INTER_NEAREST)
            grown = cv2.dilate(cv2.copyMakeBorder(grown, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0), _K3)
            up = np.asarray(grown, dtype=np.uint8)
            gx0, gy0 = x * s - 1, y * s - 1
            x0, y0 = max(0, gx0), max(0, gy0)
            x1, y1 = min(fw, gx0 + up.shape[1]), min(fh, gy0 + up.shape[0])
            near = up[y0 - gy0:y1 - gy0, x0 - gx0:x1 - gx0]
        hh, ww = near.shape
        lab = _previous_classify(self.colors, frame[y0:y0 + hh, x0:x0 + ww])
        mask = cv2.bitwise_and(near, cv2.compare(lab, cls, cv2.CMP_EQ))  # type: ignore[call-overload]
        mom = cv2.moments(mask, binaryImage=True)
        if mom["m00"] <= 0:
            return None
        height = cv2.boundingRect(mask)[3]
        return (mom["m10"] / mom["m00"] + x0, mom["m01"] / mom["m00"] + y0), float(mom["m00"]), float(height)


# ----------------------------------------------------------------------------------------------------------
# comparing results


def _same_array(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    if a is None or b is None:
        return a is b
    return a.shape == b.shape and bool(np.array_equal(a, b, equal_nan=True))


def result_difference(a: BearingResult, b: BearingResult, *, blobs: bool = True) -> str:
    """The first field in which two results differ ("" when identical, bit for bit)."""
    if a.status is not b.status:
        return "status"
    for name in ("zeta", "centroids_px", "areas_px", "seen_zeta"):
        if not _same_array(getattr(a, name), getattr(b, name)):
            return name
    if not (a.roll_slope == b.roll_slope or (math.isnan(a.roll_slope) and math.isnan(b.roll_slope))):
        return "roll_slope"
    if a.detail != b.detail:
        return "detail"
    if blobs:
        if len(a.blobs) != len(b.blobs):
            return "blobs"
        for i, (p, q) in enumerate(zip(a.blobs, b.blobs, strict=True)):
            if (p.cls, p.area, p.centroid, p.bbox, p.class_counts) != (q.cls, q.area, q.centroid, q.bbox,
                                                                        q.class_counts):
                return f"blobs[{i}]"
            if not _same_array(p.mask, q.mask):
                return f"blobs[{i}].mask"
    return ""


# ----------------------------------------------------------------------------------------------------------
# timing


def _pct(ns: list[int], p: float) -> float:
    return float(np.percentile(np.asarray(ns) / 1e6, p))


def compare(frames: Sequence[np.ndarray], pipe: BeaconPipeline, previous: BeaconPipeline, repeat: int,
            full_search_every: int) -> dict[str, Any]:
    """The three implementations over ``frames`` in order, ``repeat`` times, interleaved (see the module doc)."""
    names = ("previous", "untracked", "tracked")
    cpu: dict[str, list[int]] = {k: [] for k in names}
    wall: dict[str, list[int]] = {k: [] for k in names}
    differences: list[str] = []
    tracker = BeaconTracker(pipe, full_search_every)
    for rep in range(repeat):
        tracker = BeaconTracker(pipe, full_search_every)  # each pass starts untracked, as the process does
        fns: dict[str, Callable[[np.ndarray], BearingResult]] = {
            "previous": previous, "untracked": pipe, "tracked": tracker}
        for i, frame in enumerate(frames):
            out: dict[str, BearingResult] = {}
            for k in range(3):
                name = names[(i + k) % 3]
                c0, w0 = time.thread_time_ns(), time.perf_counter_ns()
                out[name] = fns[name](frame)
                cpu[name].append(time.thread_time_ns() - c0)
                wall[name].append(time.perf_counter_ns() - w0)
            if rep == 0:
                d = result_difference(out["tracked"], out["untracked"])
                if d:
                    differences.append(f"frame {i}: tracked vs untracked differ in {d}")
                d = result_difference(out["previous"], out["untracked"], blobs=False)
                if d:
                    differences.append(f"frame {i}: previous vs untracked differ in {d}")
    return {"cpu": cpu, "wall": wall, "differences": differences, "searches": dict(tracker.searches),
            "fallbacks": dict(tracker.fallbacks)}


def _time(fn: Callable[[int], object], n: int, repeat: int) -> tuple[float, float]:
    fn(0)
    ts = []
    for _ in range(repeat):
        for i in range(n):
            t = time.thread_time_ns()
            fn(i)
            ts.append(time.thread_time_ns() - t)
    return _pct(ts, 50), _pct(ts, 90)


def _intp_index(y: np.ndarray) -> np.ndarray:
    q = (y >> 2).astype(np.intp)
    return (q[..., 0] << 12) | (q[..., 1] << 6) | q[..., 2]


def stages(frames: Sequence[np.ndarray], pipe: BeaconPipeline, repeat: int) -> None:
    """Stage timings of the current pipeline and the colour-table variants (thread CPU time)."""
    n = len(frames)
    table = pipe.colors
    bgr = table.bgr()
    smalls = [downsample(f, 2) for f in frames]
    tracker = BeaconTracker(pipe)
    roi_frames: list[tuple[np.ndarray, list[tuple[int, int, int, int]]]] = []  # (half frame, ROIs) searched so
    cents: list[np.ndarray] = []
    for f, small in zip(frames, smalls, strict=True):
        rois = tracker.state.rois(tracker.margins) if tracker.state is not None else None
        result = tracker(f)
        if rois and tracker.last is not None and tracker.last.from_rois:
            roi_frames.append((small, rois))
        if result.ok:
            cents.append(result.centroids_px)
    labels = [bgr.classify(s) for s in smalls]
    blobs = [extract_blobs(lab, 3, 10) for lab in labels]
    ok = [i for i in range(n) if len(blobs[i]) >= 3]
    k, d = pipe.calibration.camera_matrix, pipe.calibration.dist_coeffs
    print(f"\n## Stages of the current pipeline (thread CPU time; {n} frames × {repeat} passes)\n")
    print("| stage | median (ms) | p90 (ms) |")
    print("|---|---|---|")
    rows: list[tuple[str, Callable[[int], object], int]] = [
        ("downsample 2× (cv2.resize INTER_LINEAR = the 2×2 block means)", lambda i: downsample(frames[i], 2), n),
        ("darkness: bound on the mean Y from cv2.sumElems", lambda i: bgr.mean_luma_bounds(smalls[i]), n),
        ("colour table on the half frame (BGR table, uint32 view)", lambda i: bgr.classify(smalls[i]), n),
        ("4-connected blobs on the half frame (column runs)", lambda i: extract_blobs(labels[i], 3, 10), n),
        ("tracked: facet bound outside the ROIs + ROI mosaic classification + blobs",
         lambda i: pipe._roi_blobs(*roi_frames[i % len(roi_frames)], 10), len(roi_frames)),
        ("full-resolution refinement of the 3 beacons (one mosaic)",
         lambda i: pipe._refine(frames[ok[i % len(ok)]], blobs[ok[i % len(ok)]][:3], 2), len(ok)),
        ("undistortPoints + roll correction + bearings",
         lambda i: bearings_from_normalised(undistort_to_normalised(cents[i % len(cents)], k, d)), len(cents)),
    ]
    for name, fn, count in rows:
        if count:
            med, p90 = _time(fn, count, repeat)
            print(f"| {name} | {med:.3f} | {p90:.3f} |")

    yuv_half = [cv2.cvtColor(s, cv2.COLOR_BGR2YUV) for s in smalls]
    full = table.expanded()
    flat256 = full.reshape(-1)
    ref = [table.classify_yuv(y) for y in yuv_half]
    def flat256_index(y: np.ndarray) -> np.ndarray:
        c = [np.asarray(y[..., j], dtype=np.int32) for j in range(3)]
        return np.asarray((c[0] << 16) | (c[1] << 8) | c[2])

    variants: list[tuple[str, Callable[[int], object]]] = [
        ("256³ table, fancy indexing lut[y, u, v] (YUV given)",
         lambda i: full[yuv_half[i][..., 0], yuv_half[i][..., 1], yuv_half[i][..., 2]]),
        ("256³ table, flat index (y<<16|u<<8|v) + np.take (YUV given)",
         lambda i: np.take(flat256, flat256_index(yuv_half[i]))),
        ("64³ table, flat index (intp) + np.take (YUV given)", lambda i: np.take(table.flat, _intp_index(yuv_half[i]))),
        ("64³ table, flat index (int32) + np.take (YUV given) — previous",
         lambda i: np.take(table.flat, flat_index(yuv_half[i]))),
        ("64³ table, BGR → YUV + flat index (int32) + np.take",
         lambda i: np.take(table.flat, flat_index(cv2.cvtColor(smalls[i], cv2.COLOR_BGR2YUV)))),
        ("2²⁴ BGR table, BGRA padding read as uint32 + np.take — used", lambda i: bgr.classify(smalls[i])),
    ]
    print("\n| colour table on the half frame | median (ms) | same decisions |")
    print("|---|---|---|")
    for name, variant in variants:
        same = all(np.array_equal(np.asarray(variant(i)), ref[i]) for i in range(n))
        med, _ = _time(variant, n, max(1, repeat // 2))
        print(f"| {name} | {med:.3f} | {'yes' if same else 'NO'} |")


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=300, help="consecutive frames of the walking sequence")
    ap.add_argument("--repeat", type=int, default=3, help="passes over the sequence")
    ap.add_argument("--full-search-every", type=int, default=DEFAULT_FULL_SEARCH_EVERY)
    ap.add_argument("--no-stages", action="store_true", help="only the comparison")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    cfg = load_config(None, [])
    t0 = time.perf_counter()
    frames = walking_frames(args.frames, cfg)
    render_s = time.perf_counter() - t0
    pipe = wiring.beacon_pipeline(cfg)[0]
    previous = PreviousPipeline(pipe.calibration, ColorTable(pipe.colors.class_names, pipe.colors.table),
                                pipe.config)
    pipe.colors.bgr()  # compiled before timing, as the vision process does at start
    load_before = machine()
    r = compare(frames, pipe, previous, args.repeat, args.full_search_every)
    load_after = os.getloadavg()[0] if hasattr(os, "getloadavg") else math.nan
    n = len(frames)
    print(f"## Vision per frame, one core, 640×480: {n} consecutive frames of the walking twin "
          f"(start {WALK_START}) × {args.repeat} passes, interleaved\n")
    print(f"Machine: {load_before}; load average {load_after:.2f} after the run. Rendering the sequence took "
          f"{render_s:.1f} s ({1e3 * render_s / max(n, 1):.1f} ms a frame).\n")
    print("| implementation | CPU median (ms) | CPU p90 (ms) | wall median (ms) | wall p90 (ms) |")
    print("|---|---|---|---|---|")
    for name in ("previous", "untracked", "tracked"):
        c, w = r["cpu"][name], r["wall"][name]
        print(f"| {name} | {_pct(c, 50):.3f} | {_pct(c, 90):.3f} | {_pct(w, 50):.3f} | {_pct(w, 90):.3f} |")
    print()
    for num in ("previous", "untracked"):
        rc = _pct(r["cpu"][num], 50) / _pct(r["cpu"]["tracked"], 50)
        rw = _pct(r["wall"][num], 50) / _pct(r["wall"]["tracked"], 50)
        rc90 = _pct(r["cpu"][num], 90) / _pct(r["cpu"]["tracked"], 90)
        print(f"Ratio {num} / tracked: median CPU {rc:.2f}, median wall {rw:.2f}, p90 CPU {rc90:.2f}")
    searched = ", ".join(f"{k} {v}" for k, v in sorted(r["searches"].items()))
    fallbacks = ", ".join(f"{k}: {v}" for k, v in sorted(r["fallbacks"].items())) or "none"
    print(f"\nTracked frames (last pass, full search every {args.full_search_every}): {searched}; "
          f"fallbacks: {fallbacks}")
    if r["differences"]:
        print(f"\nRESULTS DIFFER on {len(r['differences'])} frames, e.g. {r['differences'][:3]}")
    else:
        print(f"\nResults identical on all {n} frames: tracked = untracked field by field (blobs included); "
              "previous = untracked on every result field.")
    if not args.no_stages:
        stages(frames, pipe, args.repeat)
    return 1 if r["differences"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
