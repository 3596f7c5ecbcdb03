"""Timing of the vision pipeline per 640×480 frame on one core (``cv2.setNumThreads(1)``).

    python -m bench.vision [--frames 40] [--repeat 25]

Prints median and p99 milliseconds for each stage and for the whole pipeline, frames per second, the
colour-table variants (which all give identical decisions, checked here), and the rendered camera's cost.
Frames are rendered poses over the workspace with lighting and pitch/roll disturbances, cycled.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable, Sequence

import cv2
import numpy as np

from sim_backend.render import Disturbance, Renderer, color_samples
from vision.bearings import bearings_from_normalised, undistort_to_normalised
from vision.blobs import extract_blobs
from vision.color_lut import build_color_table, flat_index
from vision.pipeline import BeaconPipeline, PipelineConfig


def _stats(samples_s: list[float]) -> tuple[float, float]:
    a = np.asarray(samples_s) * 1e3
    return float(np.median(a)), float(np.percentile(a, 99))


def _time(fn: Callable[[int], object], n: int, repeat: int) -> tuple[float, float]:
    fn(0)
    ts = []
    for r in range(repeat):
        for i in range(n):
            t = time.perf_counter()
            fn(i)
            ts.append(time.perf_counter() - t)
        del r
    return _stats(ts)


def _intp_index(y: np.ndarray) -> np.ndarray:
    q = (y >> 2).astype(np.intp)
    return (q[..., 0] << 12) | (q[..., 1] << 6) | q[..., 2]


def make_frames(renderer: Renderer, n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    frames: list[np.ndarray] = []
    while len(frames) < n:
        r = rng.uniform(1.0, 5.0)
        side = rng.uniform(-0.8, 0.8)
        q = (r * math.sin(side), -r * math.cos(side), math.atan2(r * math.sin(side), r * math.cos(side)))
        d = Disturbance(roll_rad=rng.normal(0, 0.03), pitch_rad=rng.normal(0, 0.04),
                        light_gain=rng.uniform(0.6, 1.4), light_field=rng.uniform(0, 0.3))
        frames.append(renderer.render(q, d, seed=len(frames)).image)
    return frames


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=40, help="distinct rendered frames")
    ap.add_argument("--repeat", type=int, default=25, help="passes over the frames")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    renderer = Renderer()
    table = build_color_table(color_samples(renderer))
    frames = make_frames(renderer, args.frames)
    n, rep = len(frames), args.repeat
    pipe = BeaconPipeline(renderer.camera.calibration(), table)
    w, h = renderer.camera.size
    smalls = [cv2.resize(f, (w // 2, h // 2), interpolation=cv2.INTER_AREA) for f in frames]
    yuvs = [cv2.cvtColor(s, cv2.COLOR_BGR2YUV) for s in smalls]
    yuv_full = [cv2.cvtColor(f, cv2.COLOR_BGR2YUV) for f in frames]
    labels = [table.classify_yuv(y) for y in yuvs]
    blobs = [extract_blobs(lab, 3, 10) for lab in labels]
    results = [pipe(f) for f in frames]
    cents = [r.centroids_px for r in results if r.ok]
    k, d = pipe.calibration.camera_matrix, pipe.calibration.dist_coeffs

    print(f"## Vision pipeline timing, one core, {w}×{h} frames ({n} rendered frames × {rep} passes)\n")
    print("| stage | median (ms) | p99 (ms) |")
    print("|---|---|---|")
    stages: list[tuple[str, Callable[[int], object]]] = [
        ("downsample 2× (cv2.resize INTER_AREA)", lambda i: cv2.resize(frames[i % n], (w // 2, h // 2),
                                                                       interpolation=cv2.INTER_AREA)),
        ("BGR → YUV (half resolution)", lambda i: cv2.cvtColor(smalls[i % n], cv2.COLOR_BGR2YUV)),
        ("colour table: index + np.take (half resolution)", lambda i: table.classify_yuv(yuvs[i % n])),
        ("4-connected blobs (column runs + connectedComponentsWithStats)",
         lambda i: extract_blobs(labels[i % n], 3, 10)),
        ("one connectedComponentsWithStats on the whole half frame (for comparison)",
         lambda i: cv2.connectedComponentsWithStats(np.minimum(labels[i % n], 1), connectivity=4)),
        ("full-resolution centroid refinement (3 beacons)",
         lambda i: [pipe._refine(frames[i % n], b, b.cls, 2) for b in blobs[i % n][:3]]),
        ("undistortPoints + roll correction + bearings",
         lambda i: bearings_from_normalised(undistort_to_normalised(cents[i % len(cents)], k, d))),
    ]
    for name, fn in stages:
        med, p99 = _time(fn, n, rep)
        print(f"| {name} | {med:.3f} | {p99:.3f} |")
    print()
    print("| whole pipeline | median (ms) | p99 (ms) | frames/s (1 / median) |")
    print("|---|---|---|---|")
    for name, cfg in [("default (half resolution, refined)", PipelineConfig()),
                      ("half resolution, no refinement", PipelineConfig(refine=False)),
                      ("full resolution", PipelineConfig(downsample=1))]:
        p = BeaconPipeline(renderer.camera.calibration(), table, cfg)
        med, p99 = _time(lambda i, p=p: p(frames[i % n]), n, rep)  # type: ignore[misc]
        print(f"| {name} | {med:.3f} | {p99:.3f} | {1e3 / med:.0f} |")

    # colour-table variants with identical decisions
    full = table.expanded()
    flat256 = full.reshape(-1)
    ref = [table.classify_yuv(y) for y in yuv_full]
    variants: list[tuple[str, Callable[[np.ndarray], np.ndarray]]] = [
        ("256³ table, fancy indexing lut[y, u, v]", lambda y: full[y[..., 0], y[..., 1], y[..., 2]]),
        ("256³ table, flat index (y<<16|u<<8|v) + np.take",
         lambda y: np.take(flat256, (y[..., 0].astype(np.int32) << 16) | (y[..., 1].astype(np.int32) << 8)
                           | y[..., 2])),
        ("64³ table, flat index (intp) + np.take",
         lambda y: np.take(table.flat, _intp_index(y))),
        ("64³ table, flat index (int32) + np.take — used", lambda y: np.take(table.flat, flat_index(y))),
    ]
    print("\n| colour table evaluation, BGR→YUV excluded | full frame median (ms) | half frame median (ms) | "
          "same decisions |")
    print("|---|---|---|---|")
    for name, variant in variants:
        same = all(np.array_equal(variant(y), r) for y, r in zip(yuv_full, ref, strict=True))
        med_f, _ = _time(lambda i, fn=variant: fn(yuv_full[i % n]), n, max(2, rep // 3))  # type: ignore[misc]
        med_h, _ = _time(lambda i, fn=variant: fn(yuvs[i % n]), n, max(2, rep // 3))  # type: ignore[misc]
        print(f"| {name} | {med_f:.3f} | {med_h:.3f} | {'yes' if same else 'NO'} |")

    # the rendered camera
    rng = np.random.default_rng(5)
    poses = [(rng.uniform(-1, 1), -rng.uniform(1, 5), rng.uniform(-0.3, 0.3)) for _ in range(n)]
    dist = Disturbance(roll_rad=0.03, pitch_rad=0.03, light_gain=0.9, light_field=0.2)
    med, p99 = _time(lambda i: renderer.render(poses[i % n], dist, seed=i), n, max(2, rep // 5))
    print(f"\nRendered camera (640×480, clutter, distortion, lighting, noise, blur): median {med:.2f} ms, "
          f"p99 {p99:.2f} ms per frame ({1e3 / med:.0f} frames/s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
