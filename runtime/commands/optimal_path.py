"""``rhex-servo optimal-path X Y THETA [--goal X Y THETA]``: the shortest path that keeps the beacons in view.

Builds a :class:`control.shortest_path.ShortestPathField` for the configured landmark and visibility set Q
(the navigation function's: ``[camera]`` half field of view minus ``[supervisor] fov_margin_rad``,
``[supervisor] d_max_m``, as ``runtime.processes.supervisor.navigation_for`` builds it) and the goal
(``--goal`` or ``[supervisor] goal``), and prints one JSON object: start, goal, the path's planar length and
its length in the (m, m, rad) metric of eq. 56, the planar infimum over all visible paths, the straight
distances and the ratios, the number of poses. ``--path-out FILE.json`` writes the poses. Exit 0 on success,
1 if there is no visible path from the start (the reason is printed), 2 on a bad command line or config.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from control.camera_map import Landmark
from control.errors import ControlError
from control.navigation import ThreeBeaconNavigation
from control.shortest_path import OBJECTIVES, LatticeSpec, NoPathError, ShortestPathField
from runtime.config import ConfigError, RobotConfig, add_config_arguments, config_from_args


def configure(p: argparse.ArgumentParser) -> None:
    # three positionals, not nargs=3 with a tuple metavar: Python 3.11's help formatter fails on that
    p.add_argument("x", type=float, metavar="X", help="start x_m")
    p.add_argument("y", type=float, metavar="Y", help="start y_m")
    p.add_argument("theta", type=float, metavar="THETA", help="start theta_rad")
    p.add_argument("--goal", nargs=3, type=float, metavar=("X", "Y", "THETA"), default=None,
                   help="goal pose (default: [supervisor] goal)")
    p.add_argument("--objective", choices=OBJECTIVES, default="planar",
                   help="planar: shortest planar length (rotation free); metric: eq. 56 (m, m, rad) length")
    p.add_argument("--resolution", type=float, default=LatticeSpec.resolution_m, metavar="M",
                   help="lattice spacing in metres")
    p.add_argument("--heading-radius", type=int, default=LatticeSpec.heading_radius, metavar="K",
                   help="headings: directions of the integer vectors with a² + b² ≤ K²")
    p.add_argument("--no-refine", action="store_true", help="return the lattice path as found (no shortcutting)")
    p.add_argument("--no-polish", action="store_true", help="metric objective: skip the local optimisation")
    p.add_argument("--path-out", type=Path, default=None, metavar="FILE.json", help="write the poses as JSON")
    add_config_arguments(p)


def navigation_from_config(cfg: RobotConfig, goal: tuple[float, float, float]) -> ThreeBeaconNavigation:
    """φ's visibility set for a goal pose, with the deployed landmark, field of view and distance limit."""
    lm = Landmark(cfg.landmark.rho1_m, cfg.landmark.rho2_m, cfg.landmark.alpha_rad)
    return ThreeBeaconNavigation.from_goal_pose(
        lm,
        np.asarray(goal, dtype=float),
        fov_half_rad=cfg.camera.half_fov_rad - cfg.supervisor.fov_margin_rad,
        d_max_m=cfg.supervisor.d_max_m,
        k=cfg.supervisor.nav_k,
        kappa=cfg.supervisor.nav_kappa,
    )


def _fail(message: str, code: int) -> int:
    print(f"rhex-servo optimal-path: {message}", file=sys.stderr)
    return code


def run(args: argparse.Namespace) -> int:
    try:
        cfg = config_from_args(args)
    except ConfigError as e:
        return _fail(str(e), 2)
    start = (args.x, args.y, args.theta)
    goal = tuple(float(v) for v in (args.goal if args.goal is not None else cfg.supervisor.goal))
    if not all(math.isfinite(v) for v in (*start, *goal)):
        return _fail(f"start and goal must be finite, got {list(start)}, {list(goal)}", 2)
    try:
        nav = navigation_from_config(cfg, goal)  # type: ignore[arg-type]
        spec = LatticeSpec(resolution_m=args.resolution, heading_radius=args.heading_radius,
                           objective=args.objective, refine=not args.no_refine, polish=not args.no_polish)
        field = ShortestPathField.for_navigation(nav, spec, goal=np.asarray(goal))
    except ControlError as e:
        return _fail(str(e), 2)
    try:
        result = field.solve(np.asarray(start))
    except NoPathError as e:
        print(json.dumps({"start": list(start), "goal": list(goal), "error": e.reason}))
        return 1
    L = result.length
    out = {
        "start": list(start),
        "goal": list(goal),
        "objective": args.objective,
        "planar_length_m": round(L.planar_m, 6),
        "metric_length": round(L.metric, 6),
        "rotation_rad": round(L.rotation_rad, 6),
        "planar_infimum_m": round(L.planar_infimum_m, 6),
        "straight_distance_m": round(L.straight_m, 6),
        "straight_metric": round(L.straight_metric, 6),
        "ratio": round(L.ratio, 6),
        "infimum_ratio": round(L.infimum_ratio, 6),
        "metric_ratio": round(L.metric_ratio, 6),
        "poses": len(result.poses),
        "lattice": field.summary(),
    }
    if args.path_out is not None:
        args.path_out.parent.mkdir(parents=True, exist_ok=True)
        args.path_out.write_text(json.dumps({"start": list(start), "goal": list(goal), "objective": args.objective,
                                             "poses": np.round(result.poses, 6).tolist()}) + "\n")
        out["path_out"] = str(args.path_out)
    print(json.dumps(out))
    return 0
