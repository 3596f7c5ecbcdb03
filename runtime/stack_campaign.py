"""``rhex-servo campaign stack``: the deployed controller, through the lockstep twin, from starts nobody picked.

Each run is :func:`runtime.twin.run_twin` — the cores of every process of ``up --sim`` (vision or its
bearings-level camera, pose, the supervisor's core, the driver's core with its deadman, the motor stack, the
robot) on a simulated clock with the graph's latencies and default disturbances — from one start of the
chosen region (``sim_backend.starts``). Starts come from ``default_rng(seed)``; each run's disturbances from
``SeedSequence(seed).spawn(runs)``, so the results do not depend on ``--jobs`` or the executor
(``runtime.executors``: this process, a process pool, dask or Ray).

Outputs in ``--out``: ``runs.jsonl`` (one line per run: start, result, the outcome ``up`` would print, wall
time, for starts inside Q the planar infimum of the shortest visible path, ``shortest_planar_m``, with
``path_over_shortest`` = path length / that, and for the first :data:`TRAJECTORIES` runs the true ``path``),
``summary.json``, ``report.md`` and the plots ``trajectories.png``, ``ratios.png``, ``error_cdf.png``. The
fields are documented in docs/twin.md.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from runtime.config import RobotConfig, load_config
from runtime.executors import open_executor, ordered_map
from runtime.figures import machine, software, stats
from runtime.processes.supervisor import plan_for
from runtime.recording import git_state
from runtime.twin import LEVELS, Disturbances, run_twin
from sim_backend.starts import REGIONS, draw_starts, read_starts

RESULTS = ("reached", "search_failed", "not_reached")
PLAUSIBLE_RANGE_FACTOR = 3.0
"""A start of a file farther than this × ``[supervisor] d_max_m`` from the landmark is refused (a typo, or
units of another kind): from there the beacons are a few pixels wide and the search cannot find them."""
TRAJECTORIES = 12
"""The first this many runs keep their true path in ``runs.jsonl`` (every 10th truth sample, mm), for the plot."""


@dataclass(frozen=True)
class StackSpec:
    """What a stack campaign runs (everything needed to repeat it)."""

    runs: int
    seed: int
    level: str = "bearings"
    starts: str = "uniform-q"
    duration_s: float = 120.0
    overrides: tuple[str, ...] = ()
    config_path: str | None = None
    disturbances: Disturbances = field(default_factory=Disturbances)

    def __post_init__(self) -> None:
        if self.runs < 1:
            raise ValueError(f"runs must be ≥ 1, got {self.runs}")
        if self.level not in LEVELS:
            raise ValueError(f"level must be one of {LEVELS}, got {self.level!r}")
        if self.starts not in REGIONS and not Path(self.starts).is_file():
            raise ValueError(f"starts must be one of {', '.join(REGIONS)} or a file of starts, got {self.starts!r}")
        if not self.duration_s > 0:
            raise ValueError(f"duration_s must be > 0, got {self.duration_s}")

    def config(self) -> RobotConfig:
        return load_config(self.config_path, self.overrides)


def q_predicate(cfg: RobotConfig) -> Callable[[tuple[float, float, float]], bool]:
    """Whether a pose lies in Q of the navigation function for ``[supervisor] goal`` (the ``uniform-q`` draw)."""
    nav = plan_for(cfg, pose=tuple(float(v) for v in cfg.supervisor.goal)).nav
    return lambda q: bool(nav.inside([q])[0])


def path_ratio(path_m: float | None, shortest_m: float | None, reached: bool) -> float | None:
    """path / shortest visible path (4 decimals) for a run that reached the goal; None otherwise."""
    if not reached or path_m is None or shortest_m is None or shortest_m <= 0:
        return None
    return round(path_m / shortest_m, 4)


def plan_starts(spec: StackSpec, cfg: RobotConfig) -> list[tuple[float, float, float]]:
    """The campaign's start poses (the region's first ``runs`` draws, or the file's first ``runs`` lines)."""
    goal = tuple(float(v) for v in cfg.supervisor.goal)
    if spec.starts in REGIONS:
        return draw_starts(spec.runs, spec.seed, spec.starts, goal, inside_q=q_predicate(cfg))  # type: ignore[arg-type]
    starts = read_starts(spec.starts)
    if len(starts) < spec.runs:
        raise ValueError(f"{spec.starts}: {len(starts)} starts, {spec.runs} runs asked for")
    centre = plan_for(cfg, pose=goal).nav.landmark.beacons.mean(axis=0)
    reach = PLAUSIBLE_RANGE_FACTOR * cfg.supervisor.d_max_m
    for i, s in enumerate(starts[: spec.runs]):
        d = math.hypot(s[0] - centre[0], s[1] - centre[1])
        if d > reach:
            raise ValueError(
                f"{spec.starts}: start {i + 1} {tuple(s)} is {d:.1f} m from the landmark, beyond every region a robot "
                f"could find its beacons from ({PLAUSIBLE_RANGE_FACTOR:g} × [supervisor] d_max_m = {reach:g} m)"
            )
    return starts[: spec.runs]


def classify(outcome: dict[str, Any]) -> str:
    if outcome["reached"]:
        return "reached"
    if outcome["stopped_by"] == "failed":
        return "search_failed"
    return "not_reached"


def _one(args: tuple[StackSpec, RobotConfig, int, tuple[float, float, float], int]) -> dict[str, Any]:
    spec, cfg, index, start, seed = args
    t0 = time.perf_counter()
    run = run_twin(cfg, start, level=spec.level, seed=seed, duration_s=spec.duration_s,
                   disturbances=spec.disturbances, record_path=index < TRAJECTORIES)  # fmt: skip
    o = asdict(run.outcome)
    row: dict[str, Any] = {
        "index": index,
        "start": list(start),
        "seed": seed,
        "result": classify(o),
        "outcome": {k: o[k] for k in (
            "reached", "done", "stopped_by", "final_position_error_m", "final_heading_error_rad", "duration_s",
            "path_length_m", "arc_length_ratio", "switches", "emergencies", "holds", "visibility_lost",
            "visibility_lost_samples", "truth_samples", "search_s", "failure", "never_seen", "tried", "modes",
            "final_pose", "goal",
        )},
        "frames": run.frames,
        "frames_dropped": run.frames_dropped,
        "rejected": run.rejected,
        "wall_s": round(time.perf_counter() - t0, 3),
    }
    if run.path:
        row["path"] = [[round(x, 3), round(y, 3)] for x, y, _ in run.path[::10]]
    return row


def shortest_paths(cfg: RobotConfig, starts: list[tuple[float, float, float]]) -> list[float | None]:
    """The planar infimum of the visible path's length (``control.shortest_path``) from each start inside Q to
    the goal (m); None for a start outside Q, from where no visible path exists."""
    from control.shortest_path import LatticeSpec, NoPathError, ShortestPathField

    nav = plan_for(cfg, pose=tuple(float(v) for v in cfg.supervisor.goal)).nav
    field = ShortestPathField.for_navigation(nav, LatticeSpec(refine=False))
    out: list[float | None] = []
    for s in starts:
        try:
            out.append(round(float(field.length(s).planar_infimum_m), 4))
        except NoPathError:
            out.append(None)
    return out


def run_stack(spec: StackSpec, jobs: int = 1, progress: Callable[[int, int], None] | None = None,
              shortest: bool = True, executor: str | None = None) -> list[dict[str, Any]]:  # fmt: skip
    """Run the campaign; rows in start order whatever ``jobs`` or ``executor`` (``runtime.executors``).
    ``shortest``: add the shortest visible path."""
    cfg = spec.config()
    starts = plan_starts(spec, cfg)
    seeds = [int(s.generate_state(1)[0]) for s in np.random.SeedSequence(spec.seed).spawn(len(starts))]
    tasks = [(spec, cfg, i, s, seeds[i]) for i, s in enumerate(starts)]  # the configuration read once
    with open_executor(executor, jobs) as pool:
        rows = ordered_map(pool, _one, tasks, progress)
    rows.sort(key=lambda r: r["index"])
    if shortest:
        for row, best in zip(rows, shortest_paths(cfg, starts), strict=True):
            row["shortest_planar_m"] = best
            row["path_over_shortest"] = path_ratio(row["outcome"]["path_length_m"], best, row["outcome"]["reached"])
    return rows


def summarise(rows: list[dict[str, Any]], spec: StackSpec) -> dict[str, Any]:
    n = len(rows)
    counts = {r: sum(1 for x in rows if x["result"] == r) for r in RESULTS}
    reached = [x["outcome"] for x in rows if x["result"] == "reached"]
    goal = rows[0]["outcome"]["goal"] if rows else [0.0, 0.0, 0.0]
    by_distance: dict[str, dict[str, Any]] = {}
    for lo, hi in ((0.0, 1.0), (1.0, 2.0), (2.0, 3.0), (3.0, math.inf)):
        sel = [x for x in rows if lo <= math.hypot(x["start"][0] - goal[0], x["start"][1] - goal[1]) < hi]
        if sel:
            ok = [x["outcome"] for x in sel if x["result"] == "reached"]
            by_distance[f"{lo:g}-{hi:g} m"] = {
                "runs": len(sel),
                "reached": len(ok),
                "arc_length_ratio": stats([o["arc_length_ratio"] for o in ok]),
            }
    searched = [x for x in rows if x["outcome"]["tried"]]
    return {
        "runs": n,
        "level": spec.level,
        "starts": spec.starts,
        "seed": spec.seed,
        "duration_s": spec.duration_s,
        "disturbances": asdict(spec.disturbances),
        "overrides": list(spec.overrides),
        "counts": counts,
        "success_rate": round(counts["reached"] / n, 4) if n else None,
        "searched_first": len(searched),
        "searched_first_reached": sum(1 for x in searched if x["result"] == "reached"),
        "visibility_violations": sum(1 for x in rows if x["outcome"]["visibility_lost"]),
        "final_position_error_m": stats([o["final_position_error_m"] for o in reached]),
        "final_heading_error_rad": stats([o["final_heading_error_rad"] for o in reached]),
        "time_to_goal_s": stats([o["duration_s"] for o in reached]),
        "path_length_m": stats([o["path_length_m"] for o in reached]),
        "arc_length_ratio": stats([o["arc_length_ratio"] for o in reached]),
        "path_over_shortest": stats([x.get("path_over_shortest") for x in rows if x.get("path_over_shortest")]),
        "search_s": stats([x["outcome"]["search_s"] for x in searched]),
        "emergencies": stats([float(x["outcome"]["emergencies"]) for x in rows]),
        "by_start_distance": by_distance,
        "failures": [
            {"start": x["start"], "result": x["result"], "failure": x["outcome"]["failure"],
             "never_seen": x["outcome"]["never_seen"], "tried": x["outcome"]["tried"],
             "final_position_error_m": x["outcome"]["final_position_error_m"]}
            for x in rows if x["result"] != "reached"
        ],
        "wall_s_per_run": stats([x["wall_s"] for x in rows]),
    }


def report(summary: dict[str, Any], command: str, where: str) -> str:
    s = summary
    lines = [
        f"# Stack campaign: {s['runs']} runs, {s['level']} level, starts {s['starts']}, seed {s['seed']}",
        "",
        f"Command: `{command}`  ",
        f"Machine: {where}  ",
        f"Disturbances: {s['disturbances']}",
        "",
        f"- success: **{s['counts']['reached']} / {s['runs']}** ({100 * (s['success_rate'] or 0):.1f} %); "
        f"search failed {s['counts']['search_failed']}, not reached in {s['duration_s']:g} s "
        f"{s['counts']['not_reached']}",
        f"- started outside Q or searched first: {s['searched_first']}, of which reached "
        f"{s['searched_first_reached']}",
        f"- visibility violations (runs that lost a beacon after first servoing): {s['visibility_violations']}",
    ]
    for key, unit in (("final_position_error_m", "m"), ("final_heading_error_rad", "rad"),
                      ("time_to_goal_s", "s"), ("path_length_m", "m"), ("arc_length_ratio", ""),
                      ("path_over_shortest", ""), ("search_s", "s")):  # fmt: skip
        st = s[key]
        if st:
            lines.append(f"- {key}: mean {st['mean']} {unit}, median {st['median']}, p90 {st['p90']}, max {st['max']}")
    wall = s.get("wall_s_per_run")
    if wall:
        lines.append(f"- wall time per run (one core, {where}): mean {wall['mean']} s, median {wall['median']}, "
                     f"p90 {wall['p90']}, max {wall['max']}")  # fmt: skip
    lines += ["", "| start distance | runs | reached | arc ratio mean |", "|---|---|---|---|"]
    for k, v in s["by_start_distance"].items():
        ar = v["arc_length_ratio"]
        lines.append(f"| {k} | {v['runs']} | {v['reached']} | {ar['mean'] if ar else '—'} |")
    if s["failures"]:
        lines += ["", "## Not reached", ""]
        for f in s["failures"]:
            lines.append(f"- {tuple(f['start'])}: {f['result']}: {f['failure'] or 'ran out of time'}"
                         f" (never seen {f['never_seen']}, tried {f['tried']})")  # fmt: skip
    return "\n".join(lines) + "\n"


def write(rows: list[dict[str, Any]], spec: StackSpec, out: Path, command: str) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    where = machine()
    summary = summarise(rows, spec)
    summary["command"] = command
    summary["machine"] = where
    revision, dirty = git_state()
    summary["software"] = {"git_revision": revision, "git_dirty": dirty, **software()}  # to reproduce it exactly
    paths = [out / "runs.jsonl", out / "summary.json", out / "report.md"]
    with paths[0].open("w") as fh:
        for r in rows:
            fh.write(json.dumps(r, ensure_ascii=False) + "\n")
    paths[1].write_text(json.dumps(summary, indent=2, ensure_ascii=False) + "\n")
    paths[2].write_text(report(summary, command, where))
    return [*paths, *plots(rows, spec, out)]


def plots(rows: list[dict[str, Any]], spec: StackSpec, out: Path) -> list[Path]:
    """``trajectories.png`` (the kept paths over the beacons and every start), ``ratios.png`` (histograms of
    path / shortest visible path and of the arc ratio) and ``error_cdf.png`` (final position error)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cfg = spec.config()
    nav = plan_for(cfg, pose=tuple(float(v) for v in cfg.supervisor.goal)).nav
    beacons = nav.landmark.beacons
    goal = rows[0]["outcome"]["goal"] if rows else list(cfg.supervisor.goal)
    title = f"{spec.runs} runs, {spec.level} level, starts {spec.starts}, seed {spec.seed}"
    files: list[Path] = []

    fig, ax = plt.subplots(figsize=(6.5, 5.5))
    starts = np.array([r["start"] for r in rows], dtype=float)
    ok = np.array([r["result"] == "reached" for r in rows])
    ax.plot(starts[ok, 0], starts[ok, 1], ".", color="0.55", ms=3, label="starts (reached)")
    if (~ok).any():
        ax.plot(starts[~ok, 0], starts[~ok, 1], "rx", ms=6, label="starts (not reached)")
    for i, r in enumerate(x for x in rows if x.get("path")):
        p = np.asarray(r["path"], dtype=float)
        ax.plot(p[:, 0], p[:, 1], "-", color=f"C{i % 10}", lw=1.0)
        ax.plot(p[0, 0], p[0, 1], "^", color=f"C{i % 10}", ms=5)
    ax.plot(beacons[:, 0], beacons[:, 1], "ko", ms=8, label="beacons")
    ax.plot(goal[0], goal[1], "k*", ms=13, label="goal")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"true paths of the first {TRAJECTORIES} runs\n{title}", fontsize=9)
    ax.legend(loc="lower right", fontsize=7)
    files.append(_save(fig, out / "trajectories.png"))

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    pos = [r["path_over_shortest"] for r in rows if r.get("path_over_shortest")]
    arc = [r["outcome"]["arc_length_ratio"] for r in rows if r["result"] == "reached"]
    for ax, values, name in ((axes[0], pos, "path / shortest visible path"), (axes[1], arc, "arc ratio")):
        if values:
            ax.hist(values, bins=30, color="C0")
        ax.set_xlabel(name)
        ax.set_ylabel("runs")
    axes[0].axvline(1.25, color="r", lw=0.8, label="target 1.25")
    axes[0].legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    files.append(_save(fig, out / "ratios.png"))

    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    err = np.sort([100 * r["outcome"]["final_position_error_m"] for r in rows if r["result"] == "reached"])
    if len(err):
        ax.step(err, np.arange(1, len(err) + 1) / len(rows), where="post")
    ax.axvline(1.0, color="r", lw=0.8, label="1 cm")
    ax.set_xlabel("final position error (cm), reached runs")
    ax.set_ylabel("fraction of all runs")
    ax.set_ylim(0, 1.02)
    ax.legend(fontsize=7)
    ax.set_title(title, fontsize=9)
    files.append(_save(fig, out / "error_cdf.png"))
    return files


def _save(fig: Any, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
