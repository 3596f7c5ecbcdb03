"""How long the short controller's planner takes: the field built for a goal, and one path query per start.

``rhex-servo bench planner [--runs N] [--seed S] [--set SECTION.FIELD=VALUE …] [--json FILE]`` builds the
supervisor's path field for ``[supervisor] goal`` exactly as the supervisor core does (``control.goal.plan_goal``
with the configuration's settings; the process builds it in the background) and asks it for the path from
each of N starts drawn uniformly over Q (the stack campaign's ``uniform-q`` starts for that seed). A query runs
inside the supervisor's step when it first enters TRACK (and on each replan), so its time is the step's.

Printed: CPU time (``time.thread_time``: what the computation costs, not counting time spent waiting for a core
on a loaded machine) of the build and of each query — median, p90, max — the share of starts with a path, and
the machine line. A figure, never an assertion.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from runtime.config import ConfigError, load_config
from runtime.figures import machine
from runtime.processes.supervisor import plan_for
from runtime.stack_campaign import StackSpec, plan_starts


def measure(overrides: list[str], runs: int, seed: int) -> dict[str, object]:
    cfg = load_config(None, overrides)
    t0 = time.thread_time()
    plan = plan_for(cfg, pose=tuple(float(v) for v in cfg.supervisor.goal))
    build_s = time.thread_time() - t0
    starts = plan_starts(StackSpec(runs=runs, seed=seed, starts="uniform-q"), cfg)
    query_s: list[float] = []
    found = 0
    for s in starts:
        t0 = time.thread_time()
        path = plan.path_from(s)
        query_s.append(time.thread_time() - t0)
        found += path is not None
    ms = np.asarray(query_s) * 1e3
    return {
        "overrides": overrides,
        "runs": runs,
        "seed": seed,
        "build_cpu_s": round(build_s, 3),
        "query_cpu_ms": {"median": round(statistics.median(ms), 1), "p90": round(float(np.percentile(ms, 90)), 1),
                         "max": round(float(ms.max()), 1)},
        "with_path": found,
        "machine": machine(),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="rhex-servo bench planner", description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=40, help="starts uniform over Q (default 40)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                        help="configuration override, as for every process (repeatable)")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = parser.parse_args(argv)
    if args.runs < 1:
        parser.error(f"--runs must be ≥ 1, got {args.runs}")
    try:
        out = measure(args.overrides, args.runs, args.seed)
    except ConfigError as e:
        print(f"rhex-servo bench planner: {e}", file=sys.stderr)
        return 2
    q = out["query_cpu_ms"]
    assert isinstance(q, dict)
    print(f"planner {' '.join(args.overrides) or '(defaults)'}: field build {out['build_cpu_s']} s CPU; "
          f"{out['with_path']} / {args.runs} starts with a path; query CPU median {q['median']} ms, "
          f"p90 {q['p90']} ms, max {q['max']} ms")
    print(f"machine: {out['machine']}")
    if args.json is not None:
        args.json.write_text(json.dumps(out, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
