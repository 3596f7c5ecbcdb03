"""How fast the stack campaign runs the deployed loop: runs per minute on this machine, against the targets.

``rhex-servo bench campaign [--level bearings|pixels] [--runs N] [--jobs J] [--seed S] [--json FILE]`` runs a
stack campaign (``runtime.stack_campaign.run_stack``: every process's core in the lockstep twin, default
disturbances, starts uniform over Q) and prints the wall time, runs per minute, seconds per run per core, and
what that makes of the targets — bearings level 10⁴ runs in ≤ 10 min, pixel level 300 runs in ≤ 15 min, on 2
cores. The shortest-path reference is not part of the timing (``--no-shortest`` in the campaign: it is a
per-goal lattice built once, then a lookup per start). A figure, never an assertion: the machine line says
what it ran on and how loaded it was.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from runtime.figures import machine
from runtime.progress import Progress, add_quiet_argument
from runtime.stack_campaign import StackSpec, run_stack
from runtime.twin import LEVELS

TARGETS = {"bearings": (10_000, 600.0), "pixels": (300, 900.0)}
"""level → (runs, seconds on 2 cores) the campaign should manage."""


def measure(level: str, runs: int, jobs: int, seed: int, quiet: bool = False) -> dict[str, object]:
    spec = StackSpec(runs=runs, seed=seed, level=level)
    t0 = time.perf_counter()
    with Progress(f"stack {level}", quiet=quiet) as progress:
        rows = run_stack(spec, jobs=jobs, progress=progress, shortest=False)
    wall = time.perf_counter() - t0
    target_runs, target_s = TARGETS[level]
    per_run_core = wall * jobs / runs
    projected = target_runs * per_run_core / 2  # on the target's 2 cores
    reached = sum(1 for r in rows if r["result"] == "reached")
    return {
        "level": level,
        "runs": runs,
        "jobs": jobs,
        "seed": seed,
        "reached": reached,
        "wall_s": round(wall, 2),
        "runs_per_min": round(60.0 * runs / wall, 2),
        "s_per_run_per_core": round(per_run_core, 3),
        "target": f"{target_runs} runs in {target_s / 60:g} min on 2 cores",
        "projected_target_s": round(projected, 1),
        "target_met": projected <= target_s,
        "speedup_needed": round(projected / target_s, 2),
        "machine": machine(),
        "cpus": os.cpu_count(),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="rhex-servo bench campaign", description=__doc__.splitlines()[0])
    parser.add_argument("--level", choices=LEVELS, default="bearings")
    parser.add_argument("--runs", type=int, default=40, help="runs to time (default 40)")
    parser.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--json", type=Path, default=None, help="also write the figures to this file")
    add_quiet_argument(parser)
    args = parser.parse_args(argv)
    if args.runs < 1 or args.jobs < 1:
        print("rhex-servo bench campaign: --runs and --jobs must be ≥ 1", file=sys.stderr)
        return 2
    out = measure(args.level, args.runs, args.jobs, args.seed, args.quiet)
    print(f"stack campaign, {out['level']} level: {out['runs']} runs on {out['jobs']} jobs in {out['wall_s']} s "
          f"({out['runs_per_min']} runs/min, {out['s_per_run_per_core']} s a run per core; {out['reached']} reached)")
    print(f"target {out['target']}: at this speed {out['projected_target_s']} s — "
          + ("met" if out["target_met"] else f"not met ({out['speedup_needed']}x too slow)"))
    print(f"machine: {out['machine']}")
    if args.json:
        args.json.write_text(json.dumps(out, indent=2) + "\n")
    return 0
