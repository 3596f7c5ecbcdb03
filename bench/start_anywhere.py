"""``rhex-servo bench start-anywhere``: the deployed graph (``up --sim``) from starts nobody picked.

Draws ``--runs`` start poses at random (numpy ``default_rng(--seed)``, one pose at a time: x, y, θ uniform,
rejecting starts within ``--min-goal-distance-m`` of the goal's position), runs ``rhex-servo up --sim
--headless --start X Y T`` for each, one after the other (a run is the whole process graph: running two at once
on a small machine would measure the machine), and writes

* ``runs.jsonl`` — one line per run: the start, the exit code and the outcome ``up`` printed;
* ``summary.json`` — how many runs reached the goal, failed their search (exit 5, with the reason), did not
  reach it in ``--duration``, or failed otherwise; time to goal and time searching;
* ``report.md`` — the same as a table, with the command line and the machine;
* per run, ``shortest_planar_m`` and ``path_over_shortest``: the planar infimum of the shortest visible path
  from the start (the stack campaign's reference, ``runtime.stack_campaign.shortest_paths``, embedded
  defaults), so the graph's figures read as the campaign's;
* with ``--keep-logs``, ``logs/<run>/`` — every process's log of each run (to diagnose a miss).

Regions (``--region``): ``box`` — x ∈ [−2.5, 2.5] m, y ∈ [−4, −0.5] m, θ ∈ [−0.8, 0.8] rad in front of the
landmark (beacons on the x axis, the robot looking along +y); ``disc`` — within 4 m of the landmark's middle
beacon, in front of it (y ≤ −0.3 m), θ ∈ [−0.8, 0.8] rad; ``uniform-q`` — uniform over the visibility set Q
of the embedded defaults' navigation function, the draw of ``rhex-servo campaign stack --starts uniform-q``:
with the same seed the first N starts are the campaign's first N, so the graph and the twin pair by start.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from runtime.figures import machine, stats
from sim_backend.starts import draw_starts

REGIONS = ("box", "disc", "uniform-q")


def classify(code: int, outcome: dict[str, Any] | None) -> str:
    """reached | search_failed | not_reached | not_up | failed (the exit codes of ``up``)."""
    if not outcome:
        return "failed"
    return {0: "reached", 5: "search_failed", 4: "not_reached", 3: "not_up"}.get(code, "failed")


def run_one(start: tuple[float, float, float], duration_s: float, extra: list[str],
            run_dir: Path | None = None) -> dict[str, Any]:  # fmt: skip
    """One ``up --sim`` run; ``run_dir``: keep its processes' logs there (``up --run-dir``)."""
    argv = [sys.executable, "-m", "runtime.cli", "up", "--sim", "--headless", "--duration", f"{duration_s:g}",
            "--start", *(f"{v:g}" for v in start), *extra]
    if run_dir is not None:
        argv += ["--run-dir", str(run_dir)]
    t0 = time.monotonic()
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=duration_s + 180)
    outcome = None
    for line in reversed(proc.stdout.splitlines()):
        if line.startswith("{"):
            outcome = json.loads(line)
            break
    errors = [ln for ln in proc.stderr.splitlines() if '"level": "error"' in ln][-3:]
    return {
        "start": list(start),
        "exit_code": proc.returncode,
        "result": classify(proc.returncode, outcome),
        "wall_s": round(time.monotonic() - t0, 1),
        "outcome": outcome,
        "errors": errors,
    }


def spun_whole_run(outcome: dict[str, Any] | None) -> bool:
    """True if the robot did nothing but rotate in place (≥ 90 % of the run in emergency_rotate)."""
    if not outcome:
        return False
    modes: dict[str, float] = outcome.get("modes") or {}
    total = sum(modes.values())
    return total > 0 and modes.get("emergency_rotate", 0.0) >= 0.9 * total


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    n = len(rows)
    counts: dict[str, int] = {}
    for r in rows:
        counts[r["result"]] = counts.get(r["result"], 0) + 1
    reached = [r["outcome"] for r in rows if r["result"] == "reached"]
    t_goal = [o["duration_s"] for o in reached if o.get("duration_s") is not None]
    search = [r["outcome"]["search_s"] for r in rows if r["outcome"]]
    needed_search = sum(1 for r in rows if r["outcome"] and r["outcome"].get("tried"))
    no_pose = sum(1 for r in rows if any("no valid pose" in e for e in r["errors"]))

    return {
        "runs": n,
        "counts": counts,
        "reached_rate": round(counts.get("reached", 0) / n, 4) if n else None,
        "started_outside_q_or_searched": needed_search,
        "ended_no_valid_pose": no_pose,
        "spun_whole_run": sum(1 for r in rows if spun_whole_run(r["outcome"])),
        "time_to_goal_s": stats(t_goal),
        "search_s": stats(search),
        "final_position_error_m": stats([o["final_position_error_m"] for o in reached]),
        "final_heading_error_rad": stats([o["final_heading_error_rad"] for o in reached]),
        "path_over_shortest": stats([r["path_over_shortest"] for r in rows if r.get("path_over_shortest")]),
        "visibility_lost_runs": sum(1 for r in rows if r["outcome"] and r["outcome"].get("visibility_lost")),
        "runs_with_emergency_stop": sum(1 for r in rows if r["outcome"] and r["outcome"].get("emergencies")),
        "failures": [
            {"start": r["start"], "result": r["result"], "exit_code": r["exit_code"],
             "failure": (r["outcome"] or {}).get("failure"), "never_seen": (r["outcome"] or {}).get("never_seen"),
             "tried": (r["outcome"] or {}).get("tried"), "errors": r["errors"][-1:]}
            for r in rows if r["result"] != "reached"
        ],
    }


def report(args: argparse.Namespace, summary: dict[str, Any], rows: list[dict[str, Any]], where: str) -> str:
    lines = [
        f"# `up --sim` from {summary['runs']} random starts ({args.region}, seed {args.seed})",
        "",
        f"Command: `rhex-servo bench start-anywhere {' '.join(args.argv)}`  ",
        f"Machine: {where}",
        "",
        f"Reached: **{summary['counts'].get('reached', 0)} / {summary['runs']}**; counts {summary['counts']}; "
        f"ended with 'no valid pose': {summary['ended_no_valid_pose']}; spun the whole run: "
        f"{summary['spun_whole_run']}; runs that searched or recovered first: "
        f"{summary['started_outside_q_or_searched']}; lost the view: {summary['visibility_lost_runs']}; with an "
        f"emergency stop: {summary['runs_with_emergency_stop']}.",
        "",
        *(f"- {name}: mean {summary[key]['mean']}, median {summary[key]['median']}, p90 {summary[key]['p90']}, "
          f"max {summary[key]['max']}" for name, key in (("final position error (m)", "final_position_error_m"),
                                                          ("final heading error (rad)", "final_heading_error_rad"),
                                                          ("time to goal (s)", "time_to_goal_s"),
                                                          ("path / shortest visible", "path_over_shortest"))
          if summary[key]),
        "",
        "| start (x, y, θ) | result | time to goal s | search s | tried | final error cm | path m | path / shortest |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        o = r["outcome"] or {}
        err = o.get("final_position_error_m")
        lines.append(
            f"| {tuple(r['start'])} | {r['result']} | {o.get('duration_s')} | {o.get('search_s')} | "
            f"{' → '.join(o.get('tried') or []) or '—'} | {'' if err is None else round(100 * err, 1)} | "
            f"{o.get('path_length_m')} | {r.get('path_over_shortest')} |"
        )
    if summary["failures"]:
        lines += ["", "## Not reached", ""]
        for f in summary["failures"]:
            lines.append(f"- {tuple(f['start'])}: {f['result']} (exit {f['exit_code']}): {f['failure'] or f['errors']}")
    return "\n".join(lines) + "\n"


def inside_q(region: str) -> Callable[[tuple[float, float, float]], bool] | None:
    """Q's predicate for ``uniform-q`` (the stack campaign's, on the embedded defaults), else None."""
    if region != "uniform-q":
        return None
    from runtime.config import load_config
    from runtime.stack_campaign import q_predicate

    return q_predicate(load_config(None))


def add_shortest(rows: list[dict[str, Any]]) -> None:
    """Each row's ``shortest_planar_m`` and, for a run that reached, ``path_over_shortest`` (in place)."""
    from runtime.config import load_config
    from runtime.stack_campaign import path_ratio, shortest_paths

    starts = [(float(r["start"][0]), float(r["start"][1]), float(r["start"][2])) for r in rows]
    for row, best in zip(rows, shortest_paths(load_config(None), starts), strict=True):
        row["shortest_planar_m"] = best
        row["path_over_shortest"] = path_ratio((row["outcome"] or {}).get("path_length_m"), best,
                                               row["result"] == "reached")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="rhex-servo bench start-anywhere", description=__doc__.split("\n")[0])
    p.add_argument("--runs", type=int, default=24)
    p.add_argument("--seed", type=int, default=20261217)
    p.add_argument("--region", choices=REGIONS, default="box")
    p.add_argument("--duration", type=float, default=120.0, help="each run's --duration (s)")
    p.add_argument("--min-goal-distance-m", type=float, default=0.3)
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--force", action="store_true", help="overwrite DIR's outputs")
    p.add_argument("--keep-logs", action="store_true", help="keep every run's process logs in DIR/logs/<run>")
    p.add_argument("--report-only", action="store_true",
                   help="no runs: rewrite DIR's summary.json and report.md from its runs.jsonl")
    p.add_argument("up_args", nargs="*", help="more arguments for `up` (after --), e.g. --set k=v")
    args = p.parse_args(argv)
    args.argv = list(argv if argv is not None else sys.argv[1:])
    if args.runs < 1:
        p.error("--runs must be ≥ 1")
    out = Path(args.out)
    if args.report_only:
        if not (out / "runs.jsonl").is_file():
            p.error(f"{out / 'runs.jsonl'}: no such file")
        done = [json.loads(line) for line in (out / "runs.jsonl").read_text().splitlines() if line.strip()]
        add_shortest(done)
        before = json.loads((out / "summary.json").read_text()) if (out / "summary.json").is_file() else {}
        if "command" in before:  # the runs' own command line and machine, not this one's
            stored = before["command"].removeprefix("rhex-servo bench start-anywhere ").split()
            args = p.parse_args(stored)
            args.argv = stored
        return write_outputs(args, out, done, before.get("machine") or machine())
    if (out / "runs.jsonl").exists() and not args.force:
        p.error(f"{out / 'runs.jsonl'} exists (use --force to overwrite)")
    out.mkdir(parents=True, exist_ok=True)
    where = machine()
    goal = (0.0, -1.6, 0.0)
    starts = draw_starts(args.runs, args.seed, args.region, goal, args.min_goal_distance_m, inside_q(args.region))
    rows: list[dict[str, Any]] = []
    with (out / "runs.jsonl").open("w") as fh:
        for i, start in enumerate(starts, 1):
            logs = out / "logs" / f"{i:03d}" if args.keep_logs else None
            row = run_one(start, args.duration, args.up_args, logs)
            rows.append(row)
            fh.write(json.dumps(row, ensure_ascii=False) + "\n")
            fh.flush()
            o = row["outcome"] or {}
            print(f"[{i}/{len(starts)}] {start}: {row['result']} in {o.get('duration_s')} s "
                  f"(search {o.get('search_s')} s, {o.get('tried')}) {o.get('failure') or ''}", flush=True)
    add_shortest(rows)
    with (out / "runs.jsonl").open("w") as fh:
        fh.writelines(json.dumps(row, ensure_ascii=False) + "\n" for row in rows)
    return write_outputs(args, out, rows, where)


def write_outputs(args: argparse.Namespace, out: Path, rows: list[dict[str, Any]], where: str) -> int:
    summary = summarise(rows)
    summary["command"] = "rhex-servo bench start-anywhere " + " ".join(args.argv)
    summary["machine"] = where
    (out / "summary.json").write_text(json.dumps(summary, indent=2, ensure_ascii=False) + "\n")
    (out / "report.md").write_text(report(args, summary, rows, where))
    print(json.dumps({k: summary[k] for k in ("runs", "counts", "reached_rate", "ended_no_valid_pose",
                                                "spun_whole_run", "visibility_lost_runs")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
