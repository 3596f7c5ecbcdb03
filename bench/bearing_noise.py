"""The bearings level's noise model against the pixel level, figure by figure.

    rhex-servo bench bearing-noise [--poses 200] [--seed 0] [--out DIR]

Poses are drawn uniformly over the visibility set Q of the default goal (as ``campaign stack --starts
uniform-q`` draws starts) plus a quarter of them within a few centimetres of the goal, where the final
error is made. At each pose the simulated camera renders a frame (the twin's pixel level: the renderer with
the configured sensor noise) and the vision pipeline measures it; the twin's bearings level
(``runtime.twin.BearingsCamera`` with ``sim_backend.centroid_error``, one fresh field per pose) observes the
same pose. For both it prints:

1. the column error of the beacons' centroids against the projection of their centres (px): mean, std, and
   its white part (the same pose re-rendered with new sensor noise / re-observed);
2. how fast that error decorrelates: its correlation after the beacon moves by δ px in image column (the
   robot turns by δ/f) and after its image radius grows by δ px (the robot walks towards it);
3. the bearing error against the true bearings (eq. 2), rms and p95, by distance to the middle beacon, with
   the gait's pitch and roll drawn at each pose.

Writes ``bearing_noise.json`` and ``report.md`` to ``--out`` when given.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from control.camera_map import camera_map, inverse_camera_map, wrap_angle
from control.errors import ControlError
from runtime.config import RobotConfig, load_config
from runtime.figures import machine
from runtime.processes import wiring
from runtime.processes.supervisor import plan_for
from runtime.twin import BearingsCamera, Disturbances
from sim_backend.render import Disturbance
from sim_backend.starts import draw_starts

Pose = tuple[float, float, float]
U_SHIFTS_PX = (0.05, 0.1, 0.25, 0.5, 1.0, 2.0)
R_SHIFTS_PX = (0.1, 0.25, 0.5, 1.0)
ROLLS_RAD = (0.0, 0.002, 0.004, 0.008, 0.02)
RADIUS_BINS_PX = (0.0, 8.0, 12.0, 16.0, 20.0, 60.0)
DIST_BINS_M = (0.0, 1.0, 1.5, 2.0, 2.5, 3.5, 6.0)


class Levels:
    """Both levels at one configuration, measuring the same poses."""

    def __init__(self, cfg: RobotConfig, seed: int) -> None:
        self.cfg = cfg
        self.renderer = wiring.renderer_factory(cfg)()
        self.pipeline = wiring.beacon_pipeline(cfg)[0]
        self.camera = wiring.camera_model(cfg)
        self.beacons_w = wiring.beacon_points(cfg)
        self.landmark = wiring.landmark(cfg)
        self.model = Disturbances().centroid_model
        self.rng = np.random.default_rng(seed)
        self.bearings = BearingsCamera(cfg)

    def radius_px(self, pose: Pose, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
        _, depth = self.camera.project_world(self.beacons_w, pose, roll, pitch)
        return np.asarray(self.camera.fx_px * self.cfg.landmark.beacon_radius_m / depth)

    def centre_px(self, pose: Pose, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
        return np.asarray(self.camera.project_world(self.beacons_w, pose, roll, pitch)[0])

    def pixels(self, pose: Pose, pitch: float, roll: float, seed: int) -> tuple[np.ndarray, np.ndarray] | None:
        """The pipeline on a rendered frame: (column errors px, bearings) or None when the frame is not OK."""
        d = Disturbance(pitch_rad=pitch, roll_rad=roll, noise_sigma=self.cfg.sim_robot.pixel_noise_std)
        r = self.pipeline(self.renderer.render(pose, d, seed=seed).image)
        if r.zeta is None:
            return None
        return r.centroids_px[:, 0] - self.centre_px(pose, pitch, roll)[:, 0], np.asarray(r.zeta)

    def new_field(self) -> None:
        self.bearings.field = self.model.draw(self.rng)

    def bearings_level(self, pose: Pose, pitch: float, roll: float) -> tuple[np.ndarray, np.ndarray] | None:
        r = self.bearings.observe(pose, pitch, roll, 0.0, self.rng)
        if r.zeta is None:
            return None
        return r.centroids_px[:, 0] - self.centre_px(pose, pitch, roll)[:, 0], np.asarray(r.zeta)


def draw_poses(cfg: RobotConfig, n: int, seed: int) -> list[Pose]:
    goal = tuple(float(v) for v in cfg.supervisor.goal)
    nav = plan_for(cfg, pose=goal).nav
    far = draw_starts(n - n // 4, seed, "uniform-q", goal, min_goal_distance_m=0.0,  # type: ignore[arg-type]
                      inside_q=lambda q: bool(nav.inside([q])[0]))  # fmt: skip
    rng = np.random.default_rng([seed, 1])
    near = [(goal[0] + float(rng.normal(0, 0.03)), goal[1] + float(rng.normal(0, 0.03)),
             goal[2] + float(rng.normal(0, 0.03))) for _ in range(n // 4)]  # fmt: skip
    return far + near


def _corr(a: list[float], b: list[float]) -> float:
    return float(np.corrcoef(np.asarray(a), np.asarray(b))[0, 1]) if len(a) > 2 else math.nan


def _pose_from(zeta: np.ndarray, levels: Levels) -> tuple[float, float, float] | None:
    try:
        x, y, theta = (float(v) for v in inverse_camera_map(tuple(float(z) for z in zeta), levels.landmark))
    except ControlError:
        return None
    return x, y, theta


def measure(levels: Levels, poses: Sequence[Pose], progress: bool = True, near: int = 0) -> dict[str, Any]:
    """Both levels at ``poses``; the last ``near`` of them (near the goal) also give the standing pose error.

    Like for like: a figure counts only the observations both levels made (the same pose, turn, step and
    camera tilt). A probe pass of the bearings level finds which it makes, the pixel level then observes only
    those and the bearings level only those the pixels made (the model says OK for a few poses within a metre
    of the landmark where the pipeline refuses the frame: those would otherwise weigh on one side only)."""
    cfg = levels.cfg
    fx, radius = cfg.camera.fx_px, cfg.landmark.beacon_radius_m
    out: dict[str, Any] = {}
    made: dict[str, set[tuple[Any, ...]]] = {"probe": set(), "pixels": set()}
    for name in ("probe", "pixels", "bearings"):
        allowed = {"probe": None, "pixels": made["probe"], "bearings": made["pixels"]}[name]
        col: list[float] = []
        radii: list[float] = []
        white: list[float] = []
        u_pairs: dict[float, tuple[list[float], list[float]]] = {d: ([], []) for d in U_SHIFTS_PX}
        r_pairs: dict[float, tuple[list[float], list[float]]] = {d: ([], []) for d in R_SHIFTS_PX}
        bearing: list[tuple[float, float]] = []  # (distance to the middle beacon, bearing error rad)
        by_roll: dict[float, list[float]] = {r: [] for r in ROLLS_RAD}
        per_beacon: dict[float, list[np.ndarray]] = {r: [] for r in (0.0, ROLLS_RAD[-1])}
        at_goal: list[tuple[float, float]] = []  # (position error m, heading error rad), standing near the goal
        for i, pose in enumerate(poses):
            if progress:
                print(f"\r{name}: pose {i + 1}/{len(poses)}", end="", file=sys.stderr)

            def obs(q: Pose, pitch: float = 0.0, roll: float = 0.0, seed: int = 0, _n: str = name,
                    _i: int = i, _allowed: set[tuple[Any, ...]] | None = allowed
                    ) -> tuple[np.ndarray, np.ndarray] | None:  # fmt: skip
                key = (_i, seed, q, pitch, roll)
                if _allowed is not None and key not in _allowed:
                    return None
                r = levels.pixels(q, pitch, roll, seed=1000 * _i + seed) if _n == "pixels" else (
                    levels.bearings_level(q, pitch, roll))  # fmt: skip
                if r is not None and _n in made:
                    made[_n].add(key)
                return r

            if name != "pixels":
                levels.new_field()
            base = obs(pose)
            if base is None:
                continue
            col += base[0].tolist()
            radii += levels.radius_px(pose).tolist()
            for roll in ROLLS_RAD:
                rolled = base if roll == 0 else obs(pose, 0.0, roll, seed=5)
                if rolled is not None:
                    by_roll[roll] += rolled[0].tolist()
                    if roll in per_beacon:
                        per_beacon[roll].append(rolled[0])
            if i >= len(poses) - near:  # standing near the goal: the pose from four frames' mean bearings
                frames = [o for o in (obs(pose, seed=6 + k) for k in range(4)) if o is not None]
                if frames:
                    est = _pose_from(np.mean([o[1] for o in frames], axis=0), levels)
                    if est is not None:
                        at_goal.append((math.hypot(est[0] - pose[0], est[1] - pose[1]),
                                        abs(float(wrap_angle(est[2] - pose[2])))))  # fmt: skip
            again = obs(pose, seed=1)
            if again is not None:
                white += (again[0] - base[0]).tolist()
            for d in U_SHIFTS_PX:  # turn so that the image moves by d px
                shifted = obs((pose[0], pose[1], pose[2] + d / fx), seed=2)
                if shifted is not None:
                    u_pairs[d][0].extend(base[0].tolist())
                    u_pairs[d][1].extend(shifted[0].tolist())
            r_mid = float(levels.radius_px(pose)[1])
            ang = math.atan2(levels.beacons_w[1, 1] - pose[1], levels.beacons_w[1, 0] - pose[0])
            for d in R_SHIFTS_PX:  # walk towards the middle beacon until its radius grows by d px
                step = fx * radius / r_mid - fx * radius / (r_mid + d)
                q = (pose[0] + step * math.cos(ang), pose[1] + step * math.sin(ang), pose[2])
                shifted = obs(q, seed=3)
                if shifted is not None:
                    r_pairs[d][0].append(float(base[0][1]))
                    r_pairs[d][1].append(float(shifted[0][1]))
            gait = np.random.default_rng([i, 4]).uniform(-1, 1, 2)  # the same for both levels
            pitch, roll = float(gait[0]) * 0.03, float(gait[1]) * 0.02  # the gait's amplitudes ([sim_robot])
            walking = obs(pose, pitch, roll, seed=4)
            if walking is not None:
                err = wrap_angle(walking[1] - camera_map(np.asarray(pose, dtype=float), levels.landmark))
                dist = math.hypot(pose[0] - levels.beacons_w[1, 0], pose[1] - levels.beacons_w[1, 1])
                bearing += [(dist, float(e)) for e in err]
        if progress:
            print(file=sys.stderr)
        if name == "probe":
            continue
        c, wh, rad = np.asarray(col), np.asarray(white), np.asarray(radii)
        by_radius = []
        for lo, hi in itertools.pairwise(RADIUS_BINS_PX):
            m = (rad >= lo) & (rad < hi)
            by_radius.append({"lo_px": lo, "hi_px": hi, "n": int(m.sum()),
                              "std_px": float(c[m].std()) if m.sum() > 1 else None})  # fmt: skip
        be = np.asarray(bearing)
        by_distance = []
        for lo, hi in itertools.pairwise(DIST_BINS_M):
            m = (be[:, 0] >= lo) & (be[:, 0] < hi)
            e = np.degrees(np.abs(be[m, 1]))
            by_distance.append({"lo_m": lo, "hi_m": hi, "n": int(m.sum()),
                                "rms_deg": float(np.sqrt((e**2).mean())) if m.any() else None,
                                "p95_deg": float(np.percentile(e, 95)) if m.any() else None})  # fmt: skip
        e_all = np.degrees(np.abs(be[:, 1]))
        g = np.asarray(at_goal)
        out[name] = {
            "beacons": len(c),
            "column_mean_px": float(c.mean()),
            "column_std_px": float(c.std()),
            "white_std_px": float(wh.std() / math.sqrt(2)) if len(wh) else None,
            "column_by_radius": by_radius,
            "column_by_roll": [{"roll_rad": r, "n": len(v), "mean_px": float(np.mean(v)) if v else None,
                                "std_px": float(np.std(v)) if v else None} for r, v in by_roll.items()],
            "corr_after_u_shift": {str(d): _corr(*u_pairs[d]) for d in U_SHIFTS_PX},
            "corr_after_r_shift": {str(d): _corr(*r_pairs[d]) for d in R_SHIFTS_PX},
            "bearing_rms_deg": float(np.sqrt((e_all**2).mean())),
            "bearing_median_deg": float(np.median(e_all)),
            "bearing_p95_deg": float(np.percentile(e_all, 95)),
            "bearing_by_distance": by_distance,
            "column_by_beacon": [{"roll_rad": r, "n": len(v), "mean_px": np.mean(v, axis=0).tolist(),
                                  "std_px": np.std(v, axis=0).tolist()} for r, v in per_beacon.items() if v],
            "at_goal": {"n": len(g), "position_rms_mm": float(1e3 * np.sqrt((g[:, 0] ** 2).mean())),
                        "position_median_mm": float(1e3 * np.median(g[:, 0])),
                        "heading_rms_mrad": float(1e3 * np.sqrt((g[:, 1] ** 2).mean()))} if len(g) else None,
        }
    return out


def _f(v: Any, fmt: str = ".3f") -> str:
    return "–" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


def _figures(v: Any) -> str:
    return "(" + ", ".join(f"{e:g}" for e in v) + ")" if isinstance(v, list | tuple) else f"{v:g}"


def report(res: dict[str, Any], command: str) -> str:
    p, b = res["pixels"], res["bearings"]
    lines = [
        "# The bearings level's centroid-error model against the pixel level",
        "",
        f"Command: `{command}`  ",
        f"Machine: {res['machine']}  ",
        f"Poses: {res['poses']} ({res['poses'] - res['poses'] // 4} uniform over Q, {res['poses'] // 4} within "
        "a few cm of the goal); model: " + ", ".join(f"{k} {_figures(v)}" for k, v in res["model"].items()),
        "",
        "| figure | pixel level (renderer + pipeline) | bearings level (model) |",
        "|---|---|---|",
        f"| beacons measured | {p['beacons']} | {b['beacons']} |",
        f"| column error mean (px) | {_f(p['column_mean_px'])} | {_f(b['column_mean_px'])} |",
        f"| column error std (px) | {_f(p['column_std_px'])} | {_f(b['column_std_px'])} |",
        f"| white part, std (px) | {_f(p['white_std_px'])} | {_f(b['white_std_px'])} |",
    ]
    for rp, rb in zip(p["column_by_radius"], b["column_by_radius"], strict=True):
        lines.append(f"| column error std (px), image radius {rp['lo_px']:g}–{rp['hi_px']:g} px (n {rp['n']} / "
                     f"{rb['n']}) | {_f(rp['std_px'])} | {_f(rb['std_px'])} |")  # fmt: skip
    for rp, rb in zip(p["column_by_roll"], b["column_by_roll"], strict=True):
        lines.append(f"| column error mean / std (px), camera roll {rp['roll_rad']:g} rad | "
                     f"{_f(rp['mean_px'])} / {_f(rp['std_px'])} | "
                     f"{_f(rb['mean_px'])} / {_f(rb['std_px'])} |")  # fmt: skip
    for d in U_SHIFTS_PX:
        k = str(d)
        lines.append(f"| correlation after {d:g} px of column | {_f(p['corr_after_u_shift'][k], '.2f')} | "
                     f"{_f(b['corr_after_u_shift'][k], '.2f')} |")  # fmt: skip
    for d in R_SHIFTS_PX:
        k = str(d)
        lines.append(f"| correlation after {d:g} px of radius | {_f(p['corr_after_r_shift'][k], '.2f')} | "
                     f"{_f(b['corr_after_r_shift'][k], '.2f')} |")  # fmt: skip
    lines += [
        f"| bearing error rms (°), walking pitch/roll | {_f(p['bearing_rms_deg'], '.4f')} | "
        f"{_f(b['bearing_rms_deg'], '.4f')} |",
        f"| bearing error median / p95 (°) | {_f(p['bearing_median_deg'], '.4f')} / {_f(p['bearing_p95_deg'], '.4f')}"
        f" | {_f(b['bearing_median_deg'], '.4f')} / {_f(b['bearing_p95_deg'], '.4f')} |",
    ]
    for rp, rb in zip(p["column_by_beacon"], b["column_by_beacon"], strict=True):
        for j in range(3):
            lines.append(f"| beacon {j + 1}: column error mean / std (px), camera roll {rp['roll_rad']:g} rad | "
                         f"{_f(rp['mean_px'][j])} / {_f(rp['std_px'][j])} | "
                         f"{_f(rb['mean_px'][j])} / {_f(rb['std_px'][j])} |")  # fmt: skip
    gp, gb = p["at_goal"], b["at_goal"]
    if gp and gb:
        lines += [
            f"| standing near the goal, pose from 4 frames (n {gp['n']} / {gb['n']}): position error rms / median "
            f"(mm) | {_f(gp['position_rms_mm'], '.2f')} / {_f(gp['position_median_mm'], '.2f')} | "
            f"{_f(gb['position_rms_mm'], '.2f')} / {_f(gb['position_median_mm'], '.2f')} |",
            f"| … heading error rms (mrad) | {_f(gp['heading_rms_mrad'], '.2f')} | "
            f"{_f(gb['heading_rms_mrad'], '.2f')} |",
        ]
    for rp, rb in zip(p["bearing_by_distance"], b["bearing_by_distance"], strict=True):
        lines.append(f"| bearing rms (°) at {rp['lo_m']:g}–{rp['hi_m']:g} m (n {rp['n']} / {rb['n']}) | "
                     f"{_f(rp['rms_deg'], '.4f')} | {_f(rb['rms_deg'], '.4f')} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="rhex-servo bench bearing-noise", description=__doc__.split("\n")[0])
    ap.add_argument("--poses", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="directory for bearing_noise.json and report.md")
    ap.add_argument("--quiet", action="store_true", help="no progress on stderr")
    args = ap.parse_args(argv)
    if args.poses < 8:
        ap.error("--poses must be ≥ 8")
    cfg = load_config(None, ())
    levels = Levels(cfg, args.seed)
    poses = draw_poses(cfg, args.poses, args.seed)
    res: dict[str, Any] = measure(levels, poses, progress=not args.quiet, near=args.poses // 4)
    res.update(poses=args.poses, seed=args.seed, machine=machine(),
               model=asdict(levels.model))
    command = "rhex-servo bench bearing-noise " + " ".join(argv if argv is not None else sys.argv[1:])
    text = report(res, command.strip())
    print(text)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "bearing_noise.json").write_text(json.dumps(res, indent=1) + "\n")
        (args.out / "report.md").write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
