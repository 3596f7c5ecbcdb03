"""Table I of §III-F: mean number of switches N for σ₁, σ₂ and σ₃ (k = 1, 2, 4, 6) on φ = ‖q‖² (eq. 53).

Each cell: ``runs`` start poses on the sphere ‖q₀‖ = 5 in (m, m, rad) ("5 meters away from the goal"), γ = 10⁻³,
the hybrid controller started on f₁ (so N counts the iterations of P, eq. 37, from ∂C_γ), stopping in
Q_ε = φ⁻¹[0, ε) with ε = 10⁻² ("1 cm") or 10⁻³ ("1 mm") — ε read as a level of φ
(docs/paper-corrections.md, misprint 9).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any

from sim_backend.campaign import CampaignSpec, run_campaign

ROWS: tuple[tuple[str, str, int], ...] = (
    ("σ₁", "sigma1", 0),
    ("σ₂", "sigma2", 0),
    ("σ₃, k = 1", "sigma3", 1),
    ("σ₃, k = 2", "sigma3", 2),
    ("σ₃, k = 4", "sigma3", 4),
    ("σ₃, k = 6", "sigma3", 6),
)
DELTAS = (0.2, 0.5, 1.0)
EPSILONS = (1e-2, 1e-3)
EPSILON_LABELS = {1e-2: "1 cm", 1e-3: "1 mm"}

# The paper's Table I (rows as ROWS, columns δ = 0.2, 0.5, 1 × ε = 1 cm, 1 mm).
PAPER_TABLE_I: dict[str, tuple[float, ...]] = {
    "σ₁": (27.9, 37.8, 9.9, 13.2, 2.9, 3.1),
    "σ₂": (29.3, 41.0, 9.8, 12.9, 2.7, 3.2),
    "σ₃, k = 1": (28.7, 38.5, 10.3, 12.5, 2.7, 3.0),
    "σ₃, k = 2": (28.2, 38.3, 9.7, 13.5, 1.3, 1.8),
    "σ₃, k = 4": (29.9, 37.8, 10.6, 13.4, 1.3, 1.5),
    "σ₃, k = 6": (30.2, 37.9, 9.2, 13.8, 1.4, 1.5),
}


@dataclass(frozen=True)
class Cell:
    row: str
    sigma: str
    order: int
    delta: float
    epsilon: float


def cells() -> list[Cell]:
    return [Cell(r, s, k, d, e) for r, s, k in ROWS for d in DELTAS for e in EPSILONS]


def run_cell(cell: Cell, runs: int, seed: int) -> dict[str, Any]:
    spec = CampaignSpec(
        problem="norm", runs=runs, seed=seed, sigma=cell.sigma, order=max(cell.order, 1), gamma=1e-3,
        delta=cell.delta, epsilon=cell.epsilon, start_mode="F1", sim={"max_steps": 60000},
    )
    res = run_campaign(spec).summary
    paper = PAPER_TABLE_I[cell.row][DELTAS.index(cell.delta) * 2 + EPSILONS.index(cell.epsilon)]
    return {
        "row": cell.row, "sigma": cell.sigma, "k": cell.order or None, "delta": cell.delta,
        "epsilon": cell.epsilon, "N": res["mean_switches"], "N_paper": paper,
        "success_rate": res["success_rate"], "runs": runs, "wall_s": res["wall_s"],
    }


def run_table1(
    runs: int = 50, seed: int = 0, jobs: int = 1, progress: Callable[[int, int], None] | None = None
) -> dict[str, Any]:
    """All cells; the same start poses (seed) in every cell so the comparison between cells is paired.
    ``progress(done, total)`` after each cell."""
    t0 = time.perf_counter()
    todo = cells()
    out: list[dict[str, Any]] = []
    with contextlib.ExitStack() as stack:
        pool = stack.enter_context(ProcessPoolExecutor(max_workers=jobs)) if jobs > 1 else None
        mapped = (pool.map if pool else map)(run_cell, todo, [runs] * len(todo), [seed] * len(todo))
        for cell in mapped:
            out.append(cell)
            if progress:
                progress(len(out), len(todo))
    return {"cells": out, "runs_per_cell": runs, "seed": seed, "gamma": 1e-3, "wall_s": time.perf_counter() - t0,
            "start": "‖q₀‖ = 5 on the sphere in (m, m, rad)", "epsilon_is": "a level of φ = ‖q‖²"}


def table_markdown(table: dict[str, Any]) -> str:
    head = "| | " + " | ".join(f"δ = {d}, ε = {EPSILON_LABELS[e]}" for d in DELTAS for e in EPSILONS) + " |"
    lines = [
        f"# Table I reproduced ({table['runs_per_cell']} runs per cell, γ = 10⁻³, seed {table['seed']})",
        "",
        "Each cell: **ours** / paper (mean number of switches N). ε is a level of φ = ‖q‖².",
        "",
        head,
        "|" + "---|" * (1 + len(DELTAS) * len(EPSILONS)),
    ]
    by = {(c["row"], c["delta"], c["epsilon"]): c for c in table["cells"]}
    for row, _, _ in ROWS:
        vals = []
        for d in DELTAS:
            for e in EPSILONS:
                c = by[(row, d, e)]
                fail = "" if c["success_rate"] == 1 else f" ({c['success_rate'] * 100:.0f} % reached)"
                vals.append(f"**{c['N']:.1f}** / {c['N_paper']}{fail}")
        lines.append(f"| {row} | " + " | ".join(vals) + " |")
    lines.append("")
    lines.append(f"Wall time {table['wall_s']:.1f} s.")
    return "\n".join(lines) + "\n"


def trend_checks(table: dict[str, Any]) -> dict[str, bool]:
    """The paper's trends: N falls as δ grows (every row, both ε); σ₃ with k ≥ 2 is best at δ = 1."""
    by = {(c["row"], c["delta"], c["epsilon"]): c["N"] for c in table["cells"]}
    falls = all(by[(r, 0.2, e)] > by[(r, 0.5, e)] > by[(r, 1.0, e)] for r, _, _ in ROWS for e in EPSILONS)
    best = all(
        max(by[(r, 1.0, e)] for r in ("σ₃, k = 2", "σ₃, k = 4", "σ₃, k = 6"))
        <= min(by[(r, 1.0, e)] for r in ("σ₁", "σ₂", "σ₃, k = 1"))
        for e in EPSILONS
    )
    return {"N_falls_as_delta_grows": bool(falls), "sigma3_k_ge_2_best_at_delta_1": bool(best)}


