"""``rhex-servo twin [--start X Y T] [--level bearings|pixels] [--record RUN.mcap]``: one run of the lockstep twin.

The whole graph of ``up --sim`` — its processes' cores — in one process on a simulated clock
(``runtime/twin.py``, ``docs/twin.md``): in seconds, deterministic for a seed. Prints the same outcome JSON as
``up`` (plus ``sim_s``, ``frames``, ``commands``, ``can_frames``); ``--record`` writes the run as an MCAP flight
recording that ``rhex-servo replay`` and Foxglove read like a recording of the graph. Exit codes as ``up``: 0
reached, 4 not reached within ``--duration``, 5 the search gave up, 2 bad arguments.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict

from runtime.config import ConfigError, add_config_arguments, config_from_args


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--start", type=float, nargs=3, metavar=("X", "Y", "THETA"), default=None,
                   help="start pose (default [sim_robot] start)")  # fmt: skip
    p.add_argument("--level", choices=("bearings", "pixels"), default="bearings")
    p.add_argument("--seed", type=int, default=0, help="disturbances and the robot's noise")
    p.add_argument("--duration", type=float, default=120.0, help="simulated seconds at most")
    p.add_argument("--no-disturbances", action="store_true", help="noise, drops, jitter, slip and stride off")
    p.add_argument("--record", metavar="RUN.mcap", default=None, help="write the run as a flight recording")
    p.add_argument("--force", action="store_true", help="overwrite --record's file")
    add_config_arguments(p)


def run(args: argparse.Namespace) -> int:
    from runtime.recording import RecordingError
    from runtime.twin import Disturbances, record_twin, run_twin

    try:
        cfg = config_from_args(args)
    except ConfigError as e:
        print(f"rhex-servo twin: {e}", file=sys.stderr)
        return 2
    if not args.duration > 0:
        print(f"rhex-servo twin: --duration must be > 0, got {args.duration}", file=sys.stderr)
        return 2
    start = tuple(args.start) if args.start is not None else tuple(cfg.sim_robot.start)
    dist = Disturbances.none() if args.no_disturbances else Disturbances()
    try:
        if args.record:
            result = record_twin(cfg, start, args.record, level=args.level, seed=args.seed,  # type: ignore[arg-type]
                                 duration_s=args.duration, disturbances=dist, force=args.force)  # fmt: skip
        else:
            result = run_twin(cfg, start, level=args.level, seed=args.seed, duration_s=args.duration,  # type: ignore[arg-type]
                              disturbances=dist)  # fmt: skip
    except (RecordingError, ValueError) as e:
        print(f"rhex-servo twin: {e}", file=sys.stderr)
        return 2
    o = result.outcome
    out = {**asdict(o), "recording": args.record, "sim_s": round(result.sim_s, 3), "frames": result.frames,
           "commands": result.commands, "can_frames": result.can_frames}  # fmt: skip
    print(json.dumps(out, ensure_ascii=False))
    if o.stopped_by == "failed":
        return 5
    return 0 if o.reached else 4
