"""``rhex-servo campaign PROBLEM --runs N --seed S --out DIR [--jobs J]``.

PROBLEM ``norm``, ``single-beacon``, ``three-beacon``: the idealised hybrid controller in the batch simulator
(noise-free bearings, continuous speeds unless asked). PROBLEM ``stack``: the deployed controller through the
lockstep twin of the whole graph (``runtime/twin.py``, ``runtime/stack_campaign.py``) with ``--level``,
``--starts``, ``--duration``, ``--no-disturbances`` and ``--set`` for the robot's configuration.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from runtime.config import ConfigError, add_config_arguments
from runtime.progress import Progress, add_quiet_argument
from sim_backend.campaign import PROBLEMS, SIGMAS, CampaignSpec, build_navigation, run_campaign
from sim_backend.reporting import write_campaign


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("problem", choices=(*PROBLEMS, "stack"))
    p.add_argument("--runs", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--jobs", type=int, default=1, help="parallel worker processes")
    add_quiet_argument(p)
    p.add_argument("--sigma", choices=SIGMAS, default="sigma3")
    p.add_argument("--order", type=int, default=2, help="k of σ₃ (Taylor order of the W^s approximation)")
    p.add_argument("--gamma", type=float, default=1e-3, help="f₁ → f̄₂ when ξ ≤ γ")
    p.add_argument("--delta", type=float, default=1.0, help="f̄₂ → f₁ when ξ ≥ δ (or σ crosses zero)")
    p.add_argument("--epsilon", type=float, default=None, help="goal set φ < ε (default per problem)")
    p.add_argument("--start-mode", choices=("F1", "F2"), default="F2")
    p.add_argument("--beta", type=float, default=None,
                   help="β of eq. 61: regulate the f̄₂ phase towards a target level φ*")
    p.add_argument("--phi-target", type=float, default=None,
                   help="φ* of eq. 61 (0: the level at which each f̄₂ phase began; default per problem)")
    p.add_argument("--bearing-noise-deg", type=float, default=0.0, help="sensing noise on each ζ (three-beacon)")
    p.add_argument("--actuation-noise", type=float, default=0.0, help="relative std of the inputs per step")
    p.add_argument("--record", type=int, default=6, help="trajectories kept for the figures")
    p.add_argument("--nav", action="append", default=[], metavar="KEY=VALUE",
                   help="navigation-function parameter, e.g. subtended_weight=10, k=2, kappa=1000, fov_half_rad=0.5")
    g = p.add_argument_group("stack (the deployed loop through the lockstep twin)")
    g.add_argument("--level", choices=("bearings", "pixels"), default="bearings",
                   help="camera model: bearings (projection + measured noise) or pixels (render + vision)")
    g.add_argument("--starts", default="uniform-q",
                   help="uniform-q (uniform over Q), box, disc (sim_backend/starts.py), or a file of 'x y theta' lines")
    g.add_argument("--duration", type=float, default=120.0, help="each run's bound in simulated seconds")
    g.add_argument("--no-disturbances", action="store_true", help="noise, drops, jitter, slip and stride off")
    g.add_argument("--executor", default="local", metavar="NAME",
                   help="local (default; --jobs worker processes), dask-local, dask://HOST:PORT, ray, ray://HOST:PORT "
                        "(dask and ray: pip install 'rhex-servo[cluster]')")
    g.add_argument("--force", action="store_true", help="overwrite the outputs in --out")
    g.add_argument("--no-shortest", action="store_true",
                   help="skip the shortest-visible-path column (a lattice search of a few seconds)")
    add_config_arguments(p)


def _nav_overrides(items: list[str]) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"--nav expects KEY=VALUE, got {item!r}")
        try:
            out[key.strip()] = float(value)
        except ValueError as e:
            raise ValueError(f"--nav {key}: expected a number, got {value!r}") from e
    return out



def run_stack_command(args: argparse.Namespace) -> int:
    from runtime.executors import ExecutorError
    from runtime.stack_campaign import StackSpec, run_stack, write
    from runtime.twin import Disturbances

    if (args.out / "runs.jsonl").exists() and not args.force:
        print(f"rhex-servo campaign stack: {args.out / 'runs.jsonl'} exists (use --force to overwrite)",
              file=sys.stderr)  # fmt: skip
        return 2
    try:
        spec = StackSpec(
            runs=args.runs, seed=args.seed, level=args.level, starts=args.starts, duration_s=args.duration,
            overrides=tuple(args.overrides), config_path=args.config,
            disturbances=Disturbances.none() if args.no_disturbances else Disturbances(),
        )
        spec.config()  # fail early, naming the bad key
    except (ValueError, ConfigError) as e:
        print(f"rhex-servo campaign stack: {e}", file=sys.stderr)
        return 2
    try:
        with Progress(f"stack {args.level}", quiet=args.quiet) as progress:
            rows = run_stack(spec, jobs=max(1, args.jobs), progress=progress, shortest=not args.no_shortest,
                             executor=args.executor)  # fmt: skip
    except ExecutorError as e:
        print(f"rhex-servo campaign stack: {e}", file=sys.stderr)
        return 2
    command = "rhex-servo campaign " + " ".join(sys.argv[2:] if sys.argv[1:2] == ["campaign"] else sys.argv[1:])
    files = write(rows, spec, args.out, command)
    summary = json.loads(files[1].read_text())
    print(json.dumps({k: summary[k] for k in ("runs", "counts", "success_rate", "visibility_violations")}))
    print("wrote " + ", ".join(str(f) for f in files), file=sys.stderr)
    return 0


def run(args: argparse.Namespace) -> int:
    if args.problem == "stack":
        return run_stack_command(args)
    try:
        spec = CampaignSpec(
            problem=args.problem, runs=args.runs, seed=args.seed, sigma=args.sigma, order=args.order,
            gamma=args.gamma, delta=args.delta, epsilon=args.epsilon, start_mode=args.start_mode,
            nav=_nav_overrides(args.nav), bearing_noise_rad=float(np.radians(args.bearing_noise_deg)),
            actuation_noise=args.actuation_noise, beta=args.beta, phi_target=args.phi_target,
        )
        build_navigation(spec)  # fail early, naming the bad parameter
    except (ValueError, TypeError) as e:
        print(f"rhex-servo campaign: {e}", file=sys.stderr)
        return 2
    with Progress(args.problem, quiet=args.quiet) as progress:
        result = run_campaign(spec, jobs=max(1, args.jobs), progress=progress, record=args.record)
    files = write_campaign(result, args.out)
    s = result.summary
    print(json.dumps({k: s[k] for k in ("runs", "success_rate", "mean_position_error_m", "mean_arc_length_ratio",
                                        "mean_switches", "visibility_violations", "wall_s")}))
    print("wrote " + ", ".join(str(f) for f in files), file=sys.stderr)
    return 0 if s["visibility_violations"] == 0 else 1
