"""``rhex-servo table1 --out DIR``: Table I (σ heuristics on the norm-like navigation function) beside the paper's."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from runtime.progress import Progress, add_quiet_argument
from sim_backend.table1 import run_table1, table_markdown, trend_checks


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--runs", type=int, default=50, help="runs per cell (the paper: 50)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--jobs", type=int, default=2)
    add_quiet_argument(p)


def run(args: argparse.Namespace) -> int:
    with Progress("Table I", unit="cell", quiet=args.quiet) as progress:
        table = run_table1(runs=args.runs, seed=args.seed, jobs=max(1, args.jobs), progress=progress)
    table["trends"] = trend_checks(table)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "table1.json").write_text(json.dumps(table, indent=2) + "\n")
    md = table_markdown(table) + "\nTrends: " + json.dumps(table["trends"]) + "\n"
    (args.out / "table1.md").write_text(md)
    print(md)
    return 0
