"""Accuracy of the vision pipeline against the rendered camera's ground truth (issue 3's evaluation).

    python -m bench.vision_eval [--poses 600] [--seed 0] [--out docs/figures]

1. Camera calibration from rendered checkerboards (15 views) → focal length error vs the renderer's.
2. Colour table from three rendered sample frames (as ``calibrate colors`` would learn it).
3. ≥ 500 poses spread over the visible workspace (distance 0.8–6 m to the middle beacon, both sides, all
   three beacons inside the field of view), each with random lighting (global gain 0.6–1.4, spatial field
   up to ±30 %), pitch (σ 2.5°, ≤ 8°) and roll (σ 2°) disturbances, noise σ 2 and blur 0.6 px; the pipeline
   runs with the *calibrated* camera, not the true one. Bearing error (deg) over OK frames; pose error
   (cm, deg) from the inverse camera map by distance; status counts; variants (paper's eq. 57, pitch
   compensation, no refinement, full resolution, and the renderer's true intrinsics instead of the
   calibrated ones) on the same frames.
4. Tracking on (``vision.tracking.BeaconTracker``, what the vision process runs) beside off: each pose is
   also rendered 1/30 s earlier (the robot walking at 0.25 m/s and turning at 0.3 rad/s, the gait's pitch
   and roll a little different); a fresh tracker sees that frame, then the evaluated one, which it searches
   in the regions of interest of the first when that provably gives the same result. Its bearing errors are
   reported beside the untracked ones, with how many frames were searched in ROIs and whether every result
   was identical.

Writes ``vision_eval.png`` and ``vision_eval.json`` to ``--out`` and prints markdown tables.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any, NotRequired, TypedDict

import cv2
import numpy as np

from bench.vision import result_difference
from control.camera_map import camera_map, inverse_camera_map, wrap_angle
from control.errors import ControlError
from sim_backend.camera_model import CameraModel
from sim_backend.render import Disturbance, Renderer, board_views, color_samples, render_checkerboard
from vision.camera_calibration import calibrate_camera
from vision.color_lut import build_color_table
from vision.pipeline import BeaconPipeline, PipelineConfig
from vision.tracking import BeaconTracker

DIST_BINS_M = (0.8, 1.5, 2.5, 3.5, 4.5, 6.0)
FRAME_S = 1.0 / 30.0
WALK_MPS, TURN_RADPS = 0.25, 0.3  # the motion between the tracked frame and the one before it
_FOV_MARGIN_RAD = math.radians(3.0)


class _Row(TypedDict):
    """One rendered pose through the default pipeline (a row of the pose-accuracy table and figure)."""

    r_m: float
    status: str
    pitch_deg: float
    roll_deg: float
    zeta_err_deg: NotRequired[list[float]]
    pos_err_cm: NotRequired[float]
    head_err_deg: NotRequired[float]
    pose_status: NotRequired[str]


def sample_poses(n: int, camera: CameraModel, rng: np.random.Generator, landmark_renderer: Renderer
                 ) -> list[tuple[np.ndarray, Disturbance]]:
    """Poses with all beacons inside the horizontal field of view (minus 3°), and their disturbances."""
    half_fov = math.atan((camera.width_px / 2) / camera.fx_px)
    lm = landmark_renderer.scene.landmark
    out: list[tuple[np.ndarray, Disturbance]] = []
    while len(out) < n:
        r = math.exp(rng.uniform(math.log(DIST_BINS_M[0]), math.log(DIST_BINS_M[-1])))  # log-uniform
        side = rng.uniform(-1.1, 1.1)  # polar angle of the robot seen from the landmark, from −y
        p = np.array([r * math.sin(side), -r * math.cos(side)])
        th = math.atan2(p[0], -p[1]) + rng.uniform(-0.35, 0.35)  # heading (−sin θ, cos θ) ≈ towards b2
        q = np.array([p[0], p[1], th])
        z = camera_map(q, lm)
        if np.abs(z - math.pi / 2).max() > half_fov - _FOV_MARGIN_RAD:
            continue
        dist = Disturbance(
            roll_rad=float(np.clip(rng.normal(0, math.radians(2.0)), -0.15, 0.15)),
            pitch_rad=float(np.clip(rng.normal(0, math.radians(2.5)), -math.radians(8), math.radians(8))),
            light_gain=float(rng.uniform(0.6, 1.4)), light_field=float(rng.uniform(0.0, 0.3)),
            noise_sigma=2.0, blur_sigma_px=0.6,
        )
        out.append((q, dist))
    return out


def calibrate_from_boards(camera: CameraModel, n_views: int, seed: int) -> dict[str, Any]:
    """Calibrate from ``n_views`` rendered 9×6 boards; the calibration and its errors against ``camera``."""
    board, square = (9, 6), 0.03
    views = board_views(n_views, board, square, seed=seed, camera=camera)
    images = [(f"view{i}", render_checkerboard(v, board, square, camera, seed=seed + i)[0])
              for i, v in enumerate(views)]
    res = calibrate_camera(images, board, square)
    k = res.calibration.camera_matrix
    info = {
        "views": n_views, "used": len(res.used), "rms_px": res.rms_px,
        "fx_px": float(k[0, 0]), "fy_px": float(k[1, 1]), "cx_px": float(k[0, 2]), "cy_px": float(k[1, 2]),
        "fx_error_pct": 100 * (k[0, 0] - camera.fx_px) / camera.fx_px,
        "fy_error_pct": 100 * (k[1, 1] - camera.fy_px) / camera.fy_px,
        "dist": res.calibration.dist_coeffs.ravel().tolist(), "dist_true": list(camera.dist_coeffs),
    }
    return {"calibration": res.calibration, **info}


def _pct(a: np.ndarray, p: float) -> float:
    return float(np.percentile(a, p)) if len(a) else math.nan


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--poses", type=int, default=600)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("docs/figures"))
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    t0 = time.perf_counter()
    camera = CameraModel()
    renderer = Renderer(camera)
    cal = calibrate_from_boards(camera, 15, args.seed)
    calib = cal.pop("calibration")
    colors = build_color_table(color_samples(renderer))
    rng = np.random.default_rng(args.seed)
    poses = sample_poses(args.poses, camera, rng, renderer)
    variants = {
        "default": PipelineConfig(),
        "paper eq. 57": PipelineConfig(roll_formula="paper"),
        "pitch compensation": PipelineConfig(pitch_compensation=True),
        "no refinement": PipelineConfig(refine=False),
        "full resolution": PipelineConfig(downsample=1),
    }
    pipes = {k: BeaconPipeline(calib, colors, c) for k, c in variants.items()}
    variants["true intrinsics"] = PipelineConfig()
    pipes["true intrinsics"] = BeaconPipeline(camera.calibration(), colors, PipelineConfig())
    lm = renderer.scene.landmark
    rows: list[_Row] = []
    var_err: dict[str, list[float]] = {k: [] for k in variants}
    var_status: dict[str, Counter[str]] = {k: Counter() for k in variants}
    tracked_err: list[float] = []
    tracked_status: Counter[str] = Counter()
    tracked_rois = tracked_same = 0
    for i, (q, dist) in enumerate(poses):
        frame = renderer.render(q, dist, seed=args.seed * 100003 + i)
        # the frame before: 1/30 s earlier on a walk along the heading (−sin θ, cos θ), turning
        th = float(q[2])
        q_before = np.array([q[0] + WALK_MPS * FRAME_S * math.sin(th), q[1] - WALK_MPS * FRAME_S * math.cos(th),
                             th - TURN_RADPS * FRAME_S])
        d_before = replace(dist, pitch_rad=dist.pitch_rad + 0.004, roll_rad=dist.roll_rad - 0.003)
        before = renderer.render(q_before, d_before, seed=args.seed * 100003 + i + 50_000)
        tracker = BeaconTracker(pipes["default"])
        tracker(before.image)
        tracked = tracker(frame.image)
        tracked_rois += int(tracker.last is not None and tracker.last.from_rois)
        tracked_status[tracked.status.value] += 1
        if tracked.ok and tracked.zeta is not None:
            tracked_err.extend(np.degrees(np.abs(wrap_angle(tracked.zeta - frame.zeta_true))).tolist())
        for name, pipe in pipes.items():
            res = pipe(frame.image)
            if name == "default":
                tracked_same += int(result_difference(tracked, res) == "")
            var_status[name][res.status.value] += 1
            if res.ok and res.zeta is not None:
                var_err[name].extend(np.degrees(np.abs(wrap_angle(res.zeta - frame.zeta_true))).tolist())
            if name != "default":
                continue
            row: _Row = {"r_m": float(np.hypot(q[0], q[1])), "status": res.status.value,
                   "pitch_deg": math.degrees(dist.pitch_rad), "roll_deg": math.degrees(dist.roll_rad)}
            if res.ok and res.zeta is not None:
                row["zeta_err_deg"] = np.degrees(wrap_angle(res.zeta - frame.zeta_true)).tolist()
                try:
                    qe = inverse_camera_map(res.zeta, lm)
                    row["pos_err_cm"] = 100 * float(np.hypot(*(qe[:2] - q[:2])))
                    row["head_err_deg"] = math.degrees(float(abs(wrap_angle(qe[2] - q[2]))))
                except ControlError:
                    row["pose_status"] = "NOT_INVERTIBLE"
            rows.append(row)
    # oblique views where beacons hide each other: everything must be a failure status or accurate
    hard: Counter[str] = Counter()
    hard_ok_err: list[float] = []
    for i in range(200):
        r = rng.uniform(1.5, 5.0)
        side = rng.choice([-1, 1]) * rng.uniform(1.25, 1.52)
        p = np.array([r * math.sin(side), -r * math.cos(side)])
        q = np.array([p[0], p[1], math.atan2(p[0], -p[1]) + rng.uniform(-0.05, 0.05)])
        frame = renderer.render(q, Disturbance(light_gain=float(rng.uniform(0.7, 1.3))), seed=77 + i)
        res = pipes["true intrinsics"](frame.image)
        hard[res.status.value] += 1
        if res.ok and res.zeta is not None:
            hard_ok_err.append(float(np.degrees(np.abs(wrap_angle(res.zeta - frame.zeta_true))).max()))
    elapsed = time.perf_counter() - t0

    # ---- bearing accuracy
    print(f"## Vision evaluation ({len(poses)} poses, seed {args.seed}, {elapsed:.1f} s)\n")
    print("Camera calibration from 15 rendered checkerboard views: "
          f"RMS {cal['rms_px']:.3f} px, fx {cal['fx_px']:.2f} px ({cal['fx_error_pct']:+.3f} %), "
          f"fy {cal['fy_px']:.2f} px ({cal['fy_error_pct']:+.3f} %), cx {cal['cx_px']:.2f}, cy {cal['cy_px']:.2f}; "
          f"k1 {cal['dist'][0]:.4f} (true {cal['dist_true'][0]}), k2 {cal['dist'][1]:.4f} "
          f"(true {cal['dist_true'][1]})\n")
    print("| variant | OK frames | bearing error median (deg) | p95 (deg) | max (deg) | statuses |")
    print("|---|---|---|---|---|---|")
    summary_var = {}
    for name in variants:
        e = np.array(var_err[name])
        st = dict(var_status[name])
        summary_var[name] = {"ok": st.get("OK", 0), "median_deg": _pct(e, 50), "p95_deg": _pct(e, 95),
                             "max_deg": float(e.max()) if len(e) else math.nan, "statuses": st}
        others = ", ".join(f"{k} {v}" for k, v in sorted(st.items()) if k != "OK")
        print(f"| {name} | {st.get('OK', 0)}/{len(poses)} | {_pct(e, 50):.4f} | {_pct(e, 95):.4f} | "
              f"{summary_var[name]['max_deg']:.4f} | {others or '—'} |")

    te = np.array(tracked_err)
    dflt = summary_var["default"]
    summary_var["default, tracked"] = {
        "ok": tracked_status.get("OK", 0), "median_deg": _pct(te, 50), "p95_deg": _pct(te, 95),
        "max_deg": float(te.max()) if len(te) else math.nan, "statuses": dict(tracked_status),
        "searched_in_rois": tracked_rois, "identical_to_untracked": tracked_same}
    print("\n| tracking | OK frames | bearing error median (deg) | p95 (deg) | max (deg) | searched in ROIs |")
    print("|---|---|---|---|---|---|")
    print(f"| off (default) | {dflt['ok']}/{len(poses)} | {dflt['median_deg']:.4f} | {dflt['p95_deg']:.4f} | "
          f"{dflt['max_deg']:.4f} | — |")
    print(f"| on | {tracked_status.get('OK', 0)}/{len(poses)} | {_pct(te, 50):.4f} | {_pct(te, 95):.4f} | "
          f"{summary_var['default, tracked']['max_deg']:.4f} | {tracked_rois}/{len(poses)} |")
    print(f"\nTracked results identical to untracked (every field, bit for bit): {tracked_same}/{len(poses)}")

    he_ok = np.array(hard_ok_err)
    print(f"\nOblique views (200 poses 72–87° off the landmark's axis, beacons hiding each other; true "
          f"intrinsics): {', '.join(f'{k} {v}' for k, v in sorted(hard.items()))}; worst bearing error of an "
          f"OK frame {he_ok.max() if len(he_ok) else math.nan:.3f}°")

    # ---- pose accuracy by distance
    print("\n| distance to b2 (m) | frames | OK | position error median (cm) | p95 (cm) | "
          "heading error median (deg) | p95 (deg) |")
    print("|---|---|---|---|---|---|---|")
    table = []
    for lo, hi in itertools.pairwise(DIST_BINS_M):
        sel = [r for r in rows if lo <= r["r_m"] < hi]
        ok = [r for r in sel if "pos_err_cm" in r]
        pe = np.array([r["pos_err_cm"] for r in ok])
        he = np.array([r["head_err_deg"] for r in ok])
        table.append({"lo_m": lo, "hi_m": hi, "frames": len(sel), "ok": len(ok), "pos_median_cm": _pct(pe, 50),
                      "pos_p95_cm": _pct(pe, 95), "head_median_deg": _pct(he, 50), "head_p95_deg": _pct(he, 95)})
        print(f"| {lo}–{hi} | {len(sel)} | {len(ok)} | {_pct(pe, 50):.2f} | {_pct(pe, 95):.2f} | "
              f"{_pct(he, 50):.3f} | {_pct(he, 95):.3f} |")

    args.out.mkdir(parents=True, exist_ok=True)
    _plot(rows, args.out / "vision_eval.png")
    with open(args.out / "vision_eval.json", "w") as fh:
        json.dump({"poses": len(poses), "seed": args.seed, "calibration": cal, "variants": summary_var,
                   "pose_by_distance": table,
                   "oblique": {"statuses": dict(hard), "ok_max_err_deg": float(he_ok.max()) if len(he_ok) else None}},
                  fh, indent=1)
    print(f"\nwrote {args.out / 'vision_eval.png'} and {args.out / 'vision_eval.json'}")
    return 0


def _plot(rows: list[_Row], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [r for r in rows if "pos_err_cm" in r]
    r_m = np.array([r["r_m"] for r in ok])
    pe = np.array([r["pos_err_cm"] for r in ok])
    he = np.array([r["head_err_deg"] for r in ok])
    ze = np.abs(np.array([r["zeta_err_deg"] for r in ok])).ravel()
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.2))
    centres, med_p, p95_p, med_h, p95_h = [], [], [], [], []
    for lo, hi in itertools.pairwise(DIST_BINS_M):
        s = (r_m >= lo) & (r_m < hi)
        if s.any():
            centres.append((lo + hi) / 2)
            med_p.append(np.median(pe[s]))
            p95_p.append(np.percentile(pe[s], 95))
            med_h.append(np.median(he[s]))
            p95_h.append(np.percentile(he[s], 95))
    ax[0].scatter(r_m, np.maximum(pe, 1e-3), s=5, alpha=0.4, label="frames")
    ax[0].plot(centres, med_p, "o-", color="C1", label="median")
    ax[0].plot(centres, p95_p, "s--", color="C3", label="95th percentile")
    ax[0].set(yscale="log", xlabel="distance to the middle beacon (m)", ylabel="position error (cm)",
              title="Position from rendered images")
    ax[0].legend()
    ax[1].scatter(r_m, np.maximum(he, 1e-4), s=5, alpha=0.4)
    ax[1].plot(centres, med_h, "o-", color="C1")
    ax[1].plot(centres, p95_h, "s--", color="C3")
    ax[1].set(yscale="log", xlabel="distance to the middle beacon (m)", ylabel="heading error (deg)",
              title="Heading from rendered images")
    ax[2].hist(ze, bins=60)
    ax[2].set(xlabel="|bearing error| (deg)", ylabel="beacon bearings",
              title=f"Bearings: median {np.median(ze):.3f}°, p95 {np.percentile(ze, 95):.3f}°")
    for a in ax:
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())

