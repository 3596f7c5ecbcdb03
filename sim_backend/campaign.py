"""Monte-Carlo campaigns of the hybrid controller: the paper's three simulation problems, metrics eqs. 55–56.

A campaign draws start poses uniformly over the visibility set Q (rejection sampling in a box, keeping
φ(q₀) ≤ ``phi_start_max`` and ‖p₀ − p*‖ ≥ ``min_start_distance_m``), runs them as one vectorised batch (or
``jobs`` batches in parallel processes) and summarises:
- success rate (reached Q_ε = φ⁻¹[0, ε) within budget, never leaving Q),
- mean position error ‖p_f − p*‖ (eq. 55) over successful runs,
- mean arc-length ratio ∫‖q̇‖ / ‖q₀ − q*‖ (eq. 56) in the (m, m, rad) metric of q (and its planar twin),
- mean number of f̄₂ phases ("switches", iterations of P, eq. 37), visibility violations.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from typing import Any, TypedDict

import numpy as np
from numpy.typing import NDArray

from control.camera_map import LINEAR_LANDMARK, Landmark, camera_map, inverse_camera_map
from control.hybrid import HybridParams, Mode
from control.navigation import (
    NavigationFunction,
    NormNavigation,
    SingleBeaconNavigation,
    ThreeBeaconNavigation,
)
from control.sigma import (
    DivergenceSigma,
    ManifoldGradientSigma,
    ManifoldSigma,
    NormExactManifold,
    Sigma,
    XiAscentSigma,
    destabilising_sign,
)
from control.stable_manifold import stable_manifold_for_navigation
from sim_backend.batch_sim import BatchResult, SenseFn, SimConfig, simulate_hybrid

FloatArray = NDArray[np.float64]
PROBLEMS = ("norm", "single-beacon", "three-beacon")
SIGMAS = ("sigma1", "sigma2", "sigma3", "sigma3a", "sigma3-exact")

# Defaults per problem. Three- and single-beacon: the f̄₂ phase regulated (eq. 61, β, φ*) to a high target level —
# the paper's own §IV-B modification and its remark in §III-G that high levels give better trajectories. Measured
# (368 / 383 runs, seed 0): arc-length ratio 4.9 → 3.8 (three-beacon) and 7.6 → 4.6 (single-beacon).
PROBLEM_DEFAULTS: dict[str, dict[str, float]] = {
    "norm": {"epsilon": 1e-3, "beta": 0.0, "phi_target": 0.0},
    "single-beacon": {"epsilon": 1e-4, "beta": 1.0, "phi_target": 0.99},
    "three-beacon": {"epsilon": 1e-6, "beta": 1.0, "phi_target": 0.9},
}

# The paper's figures, for the side-by-side report (§III-G and Table II, simulation row).
PAPER_RESULTS: dict[str, dict[str, float]] = {
    "three-beacon": {"runs": 368, "mean_position_error_m": 0.053, "mean_arc_length_ratio": 2.9},
    "single-beacon": {"runs": 383, "mean_position_error_m": 0.043, "mean_arc_length_ratio": 4.1},
}


class SimOverrides(TypedDict, total=False):
    """Fields of :class:`~sim_backend.batch_sim.SimConfig` a campaign sets (the rest keep their defaults)."""

    ds_max: float
    ds_rel: float
    max_steps: int
    ds_min: float
    level_tol: float
    actuation_noise: float
    record: int


@dataclass(frozen=True)
class CampaignSpec:
    """Everything that defines a campaign; written into summary.json so a result says how it was made."""

    problem: str
    runs: int = 100
    seed: int = 0
    sigma: str = "sigma3"
    order: int = 2  # k of σ₃
    gamma: float = 1e-3
    delta: float = 1.0
    epsilon: float | None = None  # goal set φ < ε; None: the problem's default (PROBLEM_DEFAULTS)
    beta: float | None = None  # eq. 61 level regulation of the f̄₂ phase; None: the problem's default
    phi_target: float | None = None  # φ* of eq. 61 (0: the level at which each f̄₂ phase began)
    start_mode: str = "F2"  # §IV-A.4: the robot starts on f̄₂
    bearing_noise_rad: float = 0.0  # three-beacon only: Gaussian noise on ζ, pose through c⁻¹ (eq. 7)
    actuation_noise: float = 0.0  # relative std of forward and turn inputs per step
    phi_start_max: float = 0.98
    min_start_distance_m: float = 0.3
    nav: dict[str, float] = field(default_factory=dict)
    sim: SimOverrides = field(default_factory=lambda: SimOverrides())

    def __post_init__(self) -> None:
        if self.problem not in PROBLEMS:
            raise ValueError(f"problem must be one of {PROBLEMS}, got {self.problem!r}")
        for name, value in PROBLEM_DEFAULTS[self.problem].items():
            if getattr(self, name) is None:
                object.__setattr__(self, name, value)
        if self.sigma not in SIGMAS:
            raise ValueError(f"sigma must be one of {SIGMAS}, got {self.sigma!r}")
        if self.runs < 1:
            raise ValueError(f"runs must be ≥ 1, got {self.runs}")
        if self.bearing_noise_rad < 0 or self.actuation_noise < 0:
            raise ValueError("noise levels must be ≥ 0")
        if self.bearing_noise_rad > 0 and self.problem != "three-beacon":
            raise ValueError("bearing_noise_rad applies to the three-beacon problem only")
        if self.start_mode not in ("F1", "F2"):
            raise ValueError(f"start_mode must be F1 or F2, got {self.start_mode!r}")


def build_navigation(spec: CampaignSpec) -> NavigationFunction:
    """The navigation function of each problem with its defaults (overridable through ``spec.nav``)."""
    # the overrides are forwarded by field name; the navigation functions check their values
    kw: dict[str, Any] = dict(spec.nav)
    if spec.problem == "norm":
        return NormNavigation(**kw)
    if spec.problem == "single-beacon":
        goal = kw.pop("goal", (0.0, -1.5, 0.0))
        return SingleBeaconNavigation(goal=np.asarray(goal), **kw)
    lm = Landmark(kw.pop("rho1", LINEAR_LANDMARK.rho1), kw.pop("rho2", LINEAR_LANDMARK.rho2),
                  kw.pop("alpha", LINEAR_LANDMARK.alpha))
    goal = kw.pop("goal", (0.0, -1.6, 0.0))
    kw.setdefault("kappa", 1000.0)
    return ThreeBeaconNavigation.from_goal_pose(lm, np.asarray(goal), **kw)


def build_sigma(spec: CampaignSpec, nav: NavigationFunction) -> Sigma:
    """σ₁, σ₂, σ₃ of order k (from the Taylor expansion at the goal), or the exact W^s of the norm case."""
    if spec.sigma == "sigma1":
        return DivergenceSigma()
    if spec.sigma == "sigma2":
        return XiAscentSigma(nav)
    if spec.sigma == "sigma3-exact":
        if spec.problem != "norm":
            raise ValueError("sigma3-exact (the closed-form stable manifold) exists only for the norm problem")
        m = NormExactManifold()
        return ManifoldSigma(m, destabilising_sign(nav, m), name="sigma3-exact")
    manifold = stable_manifold_for_navigation(nav, spec.order)
    if spec.sigma == "sigma3a":
        return ManifoldGradientSigma(manifold, name=f"sigma3a-k{spec.order}")
    return ManifoldSigma(manifold, destabilising_sign(nav, manifold), name=f"sigma3-k{spec.order}")


def sample_starts(spec: CampaignSpec, nav: NavigationFunction, rng: np.random.Generator) -> FloatArray:
    """Start poses: uniform over Q (three/single beacon) or on the sphere ‖q₀‖ = 5 (norm, Table I)."""
    n = spec.runs
    if spec.problem == "norm":
        v = rng.standard_normal((n, 3))
        on_sphere: FloatArray = 5.0 * v / np.linalg.norm(v, axis=1, keepdims=True) + nav.goal
        return on_sphere
    if spec.problem == "single-beacon":
        lo, hi = np.array([-4.0, -4.0, -np.pi]), np.array([4.0, 4.0, np.pi])
    else:
        lo, hi = np.array([-3.5, -4.5, -1.0]), np.array([3.5, -0.1, 1.0])
    out: list[FloatArray] = []
    got = 0
    for _ in range(1000):
        q = rng.uniform(lo, hi, size=(max(4 * n, 1000), 3))
        phi, _, ok = nav.evaluate(q)
        far = np.hypot(q[:, 0] - nav.goal[0], q[:, 1] - nav.goal[1]) >= spec.min_start_distance_m
        keep = q[ok & (phi <= spec.phi_start_max) & far]
        out.append(keep)
        got += len(keep)
        if got >= n:
            break
    if got < n:
        raise RuntimeError(f"could not sample {n} start poses inside Q for {spec.problem}")
    return np.concatenate(out)[:n]


def _hybrid_params(spec: CampaignSpec) -> HybridParams:
    epsilon, beta, phi_target = spec.epsilon, spec.beta, spec.phi_target
    assert epsilon is not None and beta is not None and phi_target is not None  # __post_init__ set the defaults
    return HybridParams(gamma=spec.gamma, delta=spec.delta, epsilon=epsilon, beta=beta, phi_target=phi_target)


def bearing_noise_sensor(nav: ThreeBeaconNavigation, noise_rad: float) -> SenseFn:
    """Pose estimate as on the robot: bearings c(q) + N(0, noise²), then c⁻¹ (NaN where not invertible)."""

    def sense(q: FloatArray, rng: np.random.Generator) -> FloatArray:
        z = camera_map(q, nav.landmark) + noise_rad * rng.standard_normal((len(q), 3))
        out = np.full_like(q, np.nan)
        ordered = (z[:, 0] > z[:, 1]) & (z[:, 1] > z[:, 2])
        if ordered.any():
            out[ordered] = inverse_camera_map(z[ordered], nav.landmark, on_invalid="nan")
        return out

    return sense


def _run_chunk(spec: CampaignSpec, q0: FloatArray, seed: int) -> BatchResult:
    nav = build_navigation(spec)
    sigma = build_sigma(spec, nav)
    sim: SimOverrides = {**spec.sim}
    if spec.actuation_noise > 0:
        sim["actuation_noise"] = spec.actuation_noise
    cfg = SimConfig(**sim)
    sense = None
    if spec.bearing_noise_rad > 0 and isinstance(nav, ThreeBeaconNavigation):
        sense = bearing_noise_sensor(nav, spec.bearing_noise_rad)
    return simulate_hybrid(
        nav, sigma, _hybrid_params(spec), q0, cfg, rng=np.random.default_rng(seed), sense=sense,
        start_mode=Mode[spec.start_mode],
    )


@dataclass
class CampaignResult:
    spec: CampaignSpec
    summary: dict[str, Any]
    rows: list[dict[str, Any]]
    result: BatchResult
    nav: NavigationFunction


def _merge(results: list[BatchResult]) -> BatchResult:
    cat = {f: np.concatenate([getattr(r, f) for r in results]) for f in
           ("q0", "qf", "mode", "switches", "arc_length", "arc_length_xy", "violations", "steps", "phi_final")}
    return BatchResult(**cat, trajectories=[t for r in results for t in r.trajectories])


def run_campaign(
    spec: CampaignSpec,
    *,
    jobs: int = 1,
    chunk: int = 500,
    progress: Callable[[int, int], None] | None = None,
    record: int = 0,
) -> CampaignResult:
    """Run a campaign; ``progress(done, total)`` is called after each chunk; ``record`` keeps trajectories."""
    t0 = time.perf_counter()
    nav = build_navigation(spec)
    rng = np.random.default_rng(spec.seed)
    q0 = sample_starts(spec, nav, rng)
    chunks = [q0[i : i + chunk] for i in range(0, len(q0), chunk)]
    seeds = [int(s) for s in rng.integers(0, 2**31, len(chunks))]
    results: list[BatchResult] = []
    done = 0
    if record:
        first = replace(spec, sim={**spec.sim, "record": record})
        chunk_specs = [first] + [spec] * (len(chunks) - 1)
    else:
        chunk_specs = [spec] * len(chunks)
    if jobs > 1 and len(chunks) > 1:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = [pool.submit(_run_chunk, s, c, sd) for s, c, sd in zip(chunk_specs, chunks, seeds, strict=True)]
            for f, c in zip(futures, chunks, strict=True):
                results.append(f.result())
                done += len(c)
                if progress:
                    progress(done, len(q0))
    else:
        for s, c, sd in zip(chunk_specs, chunks, seeds, strict=True):
            results.append(_run_chunk(s, c, sd))
            done += len(c)
            if progress:
                progress(done, len(q0))
    res = _merge(results)
    wall = time.perf_counter() - t0
    summary, rows = summarise(spec, nav, res, wall)
    return CampaignResult(spec, summary, rows, res, nav)


def summarise(
    spec: CampaignSpec, nav: NavigationFunction, res: BatchResult, wall_s: float
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    goal = nav.goal
    reached = res.reached & ~res.violations
    d0 = np.linalg.norm(res.q0 - goal, axis=1)
    d0_xy = np.hypot(res.q0[:, 0] - goal[0], res.q0[:, 1] - goal[1])
    err = np.hypot(res.qf[:, 0] - goal[0], res.qf[:, 1] - goal[1])
    ratio = res.arc_length / d0
    ratio_xy = res.arc_length_xy / np.maximum(d0_xy, 1e-12)

    def mean(a: FloatArray) -> float | None:
        return float(np.mean(a[reached])) if reached.any() else None

    summary: dict[str, Any] = {
        "problem": spec.problem,
        "runs": len(res.q0),
        "success_rate": float(reached.mean()),
        "mean_position_error_m": mean(err),
        "mean_arc_length_ratio": mean(ratio),
        "mean_arc_length_ratio_xy": mean(ratio_xy),
        "mean_switches": float(res.switches.mean()),
        "visibility_violations": int(res.violations.sum()),
        "failed_runs": int((~reached).sum()),
        "wall_s": round(wall_s, 3),
        "runs_per_s": round(len(res.q0) / wall_s, 1) if wall_s > 0 else None,
        "parameters": asdict(spec),
        "goal": goal.tolist(),
        "paper": PAPER_RESULTS.get(spec.problem),
    }
    rows = [
        {
            "run": i,
            "x0_m": res.q0[i, 0], "y0_m": res.q0[i, 1], "theta0_rad": res.q0[i, 2],
            "xf_m": res.qf[i, 0], "yf_m": res.qf[i, 1], "thetaf_rad": res.qf[i, 2],
            "reached": bool(reached[i]), "mode": Mode(int(res.mode[i])).name,
            "position_error_m": err[i], "arc_length": res.arc_length[i], "arc_length_ratio": ratio[i],
            "arc_length_ratio_xy": ratio_xy[i], "switches": int(res.switches[i]),
            "visibility_violation": bool(res.violations[i]), "steps": int(res.steps[i]),
            "phi_final": res.phi_final[i],
        }
        for i in range(len(res.q0))
    ]
    return summary, rows
