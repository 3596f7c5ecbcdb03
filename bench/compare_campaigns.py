"""Do two stack campaigns agree? Paired by start, figure by figure, with the noise of each figure.

``rhex-servo bench compare A_DIR B_DIR [--out FILE.md]`` reads the ``runs.jsonl`` of two ``campaign stack``
outputs (e.g. the bearings level and the pixel level from the same ``--seed`` and ``--starts``: the same start
poses, so the first N runs of each are paired) and prints, over the starts both ran: the success rate of each,
and for the final position error, the heading error, the time to goal, the path length and the path over the
shortest visible path, the mean of each with its standard error, the mean paired difference (B − A) with its
standard error, and whether |difference| ≤ 2 standard errors ("agree within the noise"). Runs that did not reach
the goal in either campaign are left out of the paired figures (and counted).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

FIGURES = (
    ("final_position_error_m", "final position error", "cm", 100.0),
    ("final_heading_error_rad", "final heading error", "mrad", 1000.0),
    ("duration_s", "time to goal", "s", 1.0),
    ("path_length_m", "path length", "m", 1.0),
    ("path_over_shortest", "path / shortest visible", "", 1.0),
)


def load(directory: Path) -> list[dict[str, Any]]:
    path = directory / "runs.jsonl"
    try:
        return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    except (OSError, ValueError) as e:
        raise SystemExit(f"rhex-servo bench compare: {path}: {e}") from None


def value(row: dict[str, Any], key: str) -> float | None:
    v = row.get(key) if key == "path_over_shortest" else (row.get("outcome") or {}).get(key)
    return float(v) if isinstance(v, int | float) and math.isfinite(v) else None


def _mean_se(v: np.ndarray) -> tuple[float, float]:
    return float(v.mean()), float(v.std(ddof=1) / math.sqrt(len(v))) if len(v) > 1 else math.nan


def compare(a: list[dict[str, Any]], b: list[dict[str, Any]], a_name: str, b_name: str) -> str:
    by_start_b = {tuple(r["start"]): r for r in b}
    pairs = [(r, by_start_b[tuple(r["start"])]) for r in a if tuple(r["start"]) in by_start_b]
    if not pairs:
        raise SystemExit("rhex-servo bench compare: the two campaigns share no start pose")
    n = len(pairs)
    ok_a = sum(1 for x, _ in pairs if x["result"] == "reached")
    ok_b = sum(1 for _, y in pairs if y["result"] == "reached")
    both = [(x, y) for x, y in pairs if x["result"] == "reached" and y["result"] == "reached"]
    lines = [
        f"# {b_name} against {a_name}: {n} shared starts",
        "",
        f"- reached: {a_name} **{ok_a} / {n}**, {b_name} **{ok_b} / {n}**; both: {len(both)}",
        "",
        f"| figure (runs both reached) | {a_name} mean ± s.e. | {b_name} mean ± s.e. | paired {b_name} − {a_name} "
        "± s.e. | agree within 2 s.e. |",
        "|---|---|---|---|---|",
    ]
    for key, label, unit, scale in FIGURES:
        pv = [(value(x, key), value(y, key)) for x, y in both]
        pv = [(p, q) for p, q in pv if p is not None and q is not None]
        if len(pv) < 2:
            continue
        va = np.array([p for p, _ in pv]) * scale
        vb = np.array([q for _, q in pv]) * scale
        ma, sa = _mean_se(va)
        mb, sb = _mean_se(vb)
        md, sd = _mean_se(vb - va)
        agree = abs(md) <= 2 * sd
        u = f" {unit}" if unit else ""
        lines.append(f"| {label}{' (' + unit + ')' if unit else ''} | {ma:.3f} ± {sa:.3f}{u} | {mb:.3f} ± {sb:.3f}{u} "
                     f"| {md:+.3f} ± {sd:.3f}{u} | {'yes' if agree else 'no'} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="rhex-servo bench compare", description=__doc__.splitlines()[0])
    parser.add_argument("a", type=Path, help="a campaign stack output directory (the reference)")
    parser.add_argument("b", type=Path, help="another, with the same starts")
    parser.add_argument("--names", nargs=2, default=None, metavar=("A", "B"), help="labels (default: directory names)")
    parser.add_argument("--out", type=Path, default=None, help="also write the table (Markdown) here")
    args = parser.parse_args(argv)
    a_name, b_name = args.names or (args.a.name, args.b.name)
    text = compare(load(args.a), load(args.b), a_name, b_name)
    sys.stdout.write(text)
    if args.out:
        args.out.write_text(text)
    return 0
