"""Campaign outputs: summary.json, runs.csv, report.md and PNG figures in the spirit of Figs. 6–7."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np

from control.hybrid import Mode
from control.navigation import NavigationFunction, SingleBeaconNavigation, ThreeBeaconNavigation
from sim_backend.campaign import CampaignResult


def _fmt(v: Any, unit: str = "", scale: float = 1.0, nd: int = 2) -> str:
    return "—" if v is None else f"{v * scale:.{nd}f}{unit}"


def write_campaign(result: CampaignResult, out: Path) -> list[Path]:
    """Write every output of a campaign into ``out``; returns the files written."""
    out.mkdir(parents=True, exist_ok=True)
    files = []
    p = out / "summary.json"
    p.write_text(json.dumps(result.summary, indent=2, default=float) + "\n")
    files.append(p)
    p = out / "runs.csv"
    with p.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(result.rows[0]))
        w.writeheader()
        w.writerows(result.rows)
    files.append(p)
    files += write_figures(result, out)
    p = out / "report.md"
    p.write_text(report_markdown(result, [f.name for f in files if f.suffix == ".png"]))
    files.append(p)
    return files


def report_markdown(result: CampaignResult, figures: list[str]) -> str:
    s = result.summary
    paper = s.get("paper") or {}
    spec = s["parameters"]
    lines = [
        f"# Campaign: {s['problem']}",
        "",
        f"{s['runs']} runs, seed {spec['seed']}, σ = {spec['sigma']} (k = {spec['order']}), γ = {spec['gamma']}, "
        f"δ = {spec['delta']}, ε = {spec['epsilon']} (a level of φ), start on {spec['start_mode']}; "
        f"wall {s['wall_s']} s ({s['runs_per_s']} runs/s).",
        "",
        "| metric | ours | paper |",
        "|---|---|---|",
        f"| runs | {s['runs']} | {paper.get('runs', '—')} |",
        f"| success rate | {s['success_rate'] * 100:.1f} % | 100 % (implied) |",
        f"| mean position error (eq. 55) | {_fmt(s['mean_position_error_m'], ' cm', 100)} | "
        f"{_fmt(paper.get('mean_position_error_m'), ' cm', 100)} |",
        f"| mean arc-length ratio (eq. 56, (m, m, rad)) | {_fmt(s['mean_arc_length_ratio'])} | "
        f"{_fmt(paper.get('mean_arc_length_ratio'))} |",
        f"| mean arc-length ratio, planar path | {_fmt(s['mean_arc_length_ratio_xy'])} | — |",
        f"| mean switches (f̄₂ phases) | {s['mean_switches']:.2f} | — |",
        f"| visibility violations | {s['visibility_violations']} | 0 |",
        "",
        "Integration: RK4 in arc length with step-size control (see `sim_backend/batch_sim.py`). Means over",
        "successful runs. The paper does not state its start distribution, ε or κ; ours are in summary.json.",
        "",
    ]
    lines += [f"![{f}]({f})" for f in figures]
    return "\n".join(lines) + "\n"


def _obstacle_mask(nav: NavigationFunction, xs: np.ndarray, ys: np.ndarray, theta: float) -> np.ndarray:
    X, Y = np.meshgrid(xs, ys)
    q = np.stack([X.ravel(), Y.ravel(), np.full(X.size, theta)], axis=1)
    return ~nav.inside(q).reshape(X.shape)


def write_figures(result: CampaignResult, out: Path, max_traj: int = 6) -> list[Path]:
    """Top view with the visibility obstacles (at the goal heading) shaded, and states/energy over arc length."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    nav = result.nav
    res = result.result
    trajs = [t for t in res.trajectories if len(t.q) > 1][:max_traj]
    files: list[Path] = []
    fig, ax = plt.subplots(figsize=(6.5, 5.5))
    if isinstance(nav, (ThreeBeaconNavigation, SingleBeaconNavigation)):
        if isinstance(nav, ThreeBeaconNavigation):
            b = nav.landmark.beacons
            xs, ys = np.linspace(-4, 4, 240), np.linspace(-5, 0.5, 200)
        else:
            b = np.zeros((1, 2))
            xs, ys = np.linspace(-4.5, 4.5, 240), np.linspace(-4.5, 4.5, 240)
        mask = _obstacle_mask(nav, xs, ys, float(nav.goal[2]))
        ax.contourf(xs, ys, mask.astype(float), levels=[0.5, 1.5], colors=["0.85"])
        ax.plot(b[:, 0], b[:, 1], "ko", ms=9, label="beacons")
    else:
        ax.plot([], [])
    ax.plot(res.q0[:, 0], res.q0[:, 1], ".", color="0.5", ms=2, label="starts")
    for i, t in enumerate(trajs):
        q = np.array(t.q)
        m = np.array(t.mode)
        for mode, style in ((Mode.F1, "-"), (Mode.F2, "--")):
            qq = np.where((m == mode)[:, None], q, np.nan)
            ax.plot(qq[:, 0], qq[:, 1], style, color=f"C{i}", lw=1.2)
        ax.plot(q[0, 0], q[0, 1], "^", color=f"C{i}")
    ax.plot(*nav.goal[:2], "k*", ms=14, label="goal")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{result.spec.problem}: top view (solid f₁, dashed f̄₂; grey: outside Q at θ = θ*)")
    ax.legend(loc="lower right", fontsize=8)
    p = out / "top_view.png"
    fig.tight_layout()
    fig.savefig(p, dpi=110)
    plt.close(fig)
    files.append(p)

    if trajs:
        fig, axes = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
        t = trajs[0]
        q = np.array(t.q)
        s = np.array(t.s)
        for j, name in enumerate(("x (m)", "y (m)", "θ (rad)")):
            axes[0].plot(s, q[:, j], label=name)
        axes[0].legend(fontsize=8)
        axes[0].set_ylabel("state")
        axes[1].semilogy(s, np.maximum(np.array(t.phi), 1e-12), "k")
        modes = np.array(t.mode)
        for k in np.flatnonzero(np.diff(modes) != 0):
            axes[1].axvline(s[k + 1], color="r", lw=0.8)
        axes[1].set_ylabel("φ (energy)")
        axes[1].set_xlabel("arc length s in (m, m, rad) — switches in red")
        fig.suptitle("states and energy of run 0")
        p = out / "states_energy.png"
        fig.tight_layout()
        fig.savefig(p, dpi=110)
        plt.close(fig)
        files.append(p)
    return files
