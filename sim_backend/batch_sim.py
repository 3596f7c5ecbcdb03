"""Vectorised closed-loop simulation of the hybrid controller (§III-C) over many robots at once.

Integration scheme (stated, as the issue asks): the closed-loop paths of f₁ and f̄₂ = σf₂ do not depend on how
time is parametrised, so each robot integrates a normalised field — f₁/‖∇φ‖ (speed √ξ ≤ 1, slowing onto W^c as
the true flow does) and f̄₂/‖∇φ‖ (the same speed) — in a pseudo-time whose step is arc length in the metric
(m, m, rad) of q = (x, y, θ), with classical RK4 and a step Δs ≤ min(ds_max, ds_rel·‖q − q*‖) — constant far
away, geometric near the goal (the f̄₂ spiral around W^c turns at a rate ∝ 1/‖q − q*‖). Per-robot step-size
control rejects a step that raises φ under f₁ or drifts off the level set under f̄₂ (relative level_tol) and
retries with a third of the step; accepted steps grow the step by 1.5×. Only the sign of σ enters (f̄₂ phase
direction = sign σ at phase entry); the phase ends at ξ ≥ δ or when σ changes sign (docs/paper-corrections.md,
misprint 10). Events are detected at step resolution.

With noise (``SimConfig.actuation_noise`` > 0 or a ``sense`` function) the integrator is Euler: the
controller sees the estimated pose, the robot moves with B(q_true)·u·(1 + noise).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from control.fields import f1_parts, f2_parts, xi_parts
from control.hybrid import HybridParams, Mode, hybrid_transition
from control.navigation import NavigationFunction
from control.sigma import Sigma

FloatArray = NDArray[np.float64]
SenseFn = Callable[[FloatArray, np.random.Generator], FloatArray]


@dataclass(frozen=True)
class SimConfig:
    """Integration settings. Steps are in arc length of (x, y, θ) with θ in radians."""

    ds_max: float = 0.02
    ds_rel: float = 0.1
    max_steps: int = 30000
    ds_min: float = 1e-7  # smallest step the step-size control may take
    level_tol: float = 1e-3  # relative drift of φ allowed per f̄₂ step (the flow is φ-invariant, eq. 24)
    actuation_noise: float = 0.0  # relative std of each step's forward and turn input
    record: int = 0  # keep full trajectories of the first `record` robots

    def __post_init__(self) -> None:
        if not (self.ds_max > 0 and 0 < self.ds_rel < 1 and self.max_steps > 0 and self.actuation_noise >= 0):
            raise ValueError(f"invalid SimConfig {self}")


@dataclass
class Trajectory:
    """Recorded samples of one robot: pose, φ, mode, arc length."""

    q: list[FloatArray] = field(default_factory=list)
    phi: list[float] = field(default_factory=list)
    mode: list[int] = field(default_factory=list)
    s: list[float] = field(default_factory=list)


@dataclass
class BatchResult:
    q0: FloatArray
    qf: FloatArray
    mode: NDArray[np.int64]
    switches: NDArray[np.int64]  # number of f̄₂ phases = iterations of the map P (eq. 37)
    arc_length: FloatArray  # ∫‖q̇‖ in (m, m, rad) — eq. 56 numerator
    arc_length_xy: FloatArray  # planar path length (m)
    violations: NDArray[np.bool_]  # left the visibility set Q
    steps: NDArray[np.int64]
    phi_final: FloatArray
    trajectories: list[Trajectory]

    @property
    def reached(self) -> NDArray[np.bool_]:
        done: NDArray[np.bool_] = self.mode == Mode.DONE
        return done


def _direction(
    nav: NavigationFunction,
    q: FloatArray,
    mode: NDArray[np.int64],
    sgn: FloatArray,
    params: HybridParams,
    target: FloatArray,
) -> FloatArray:
    """Closed-loop direction f/‖∇φ‖: f₁ in F1, sign(σ)·f₂ in F2. Both have speed √ξ ≤ 1 (‖f₁‖ = ‖f₂‖ = ‖H∇φ‖),
    so f₁ settles onto W^c instead of stepping across it and f̄₂ resolves its slow spiral away from W^c.
    NaN rows outside Q."""
    finite: NDArray[np.bool_] = np.all(np.isfinite(q), axis=1)
    q = np.where(finite[:, None], q, nav.goal)  # rows already lost stay NaN below
    phi, g, ok = nav.evaluate(q)
    return _direction_from(phi, g, ok & finite, q[:, 2], mode, sgn, params, target)


def _direction_from(
    phi: FloatArray,
    g: FloatArray,
    ok: NDArray[np.bool_],
    th: FloatArray,
    mode: NDArray[np.int64],
    sgn: FloatArray,
    params: HybridParams,
    target: FloatArray,
) -> FloatArray:
    """:func:`_direction` from an already evaluated φ, ∇φ (the RK4 first stage reuses the step's evaluation)."""
    with np.errstate(invalid="ignore", divide="ignore"):  # rows outside Q carry NaN and are masked below
        gn = np.linalg.norm(g, axis=1, keepdims=True)
        d1 = np.stack(f1_parts(g[:, 0], g[:, 1], g[:, 2], th), axis=-1) / gn
        d2 = np.stack(f2_parts(g[:, 0], g[:, 1], g[:, 2], th), axis=-1) * sgn[:, None]
        if params.beta > 0:  # eq. 61: f̂₂ = σf₂ + β(φ* − φ)H∇φ = σf₂ + β(φ − φ*)f₁
            d2 = d2 + (params.beta * (phi - target))[:, None] * d1 * gn
        d: FloatArray = np.where((mode == Mode.F1)[:, None], d1, d2 / gn)
    d[~ok] = np.nan
    return d


def simulate_hybrid(
    nav: NavigationFunction,
    sigma: Sigma,
    params: HybridParams,
    q0: FloatArray,
    config: SimConfig | None = None,
    *,
    rng: np.random.Generator | None = None,
    sense: SenseFn | None = None,
    start_mode: Mode = Mode.F1,
) -> BatchResult:
    """Run the hybrid controller from every start pose in ``q0`` (N, 3) until Q_ε, failure or budget."""
    cfg = config or SimConfig()
    rng = rng or np.random.default_rng(0)
    q0 = np.atleast_2d(np.asarray(q0, dtype=float))
    n = len(q0)
    q = q0.copy()
    goal = nav.goal
    if start_mode not in (Mode.F1, Mode.F2):
        raise ValueError(f"start_mode must be F1 or F2, got {start_mode!r}")
    mode = np.full(n, start_mode, dtype=np.int64)
    sign0 = np.ones(n)
    phi_entry = np.ones(n)  # φ at the start of the current f̄₂ phase (the level regulated to, eq. 61)
    switches = np.zeros(n, dtype=np.int64)
    if start_mode == Mode.F2:  # §IV-A.4: the robot is initiated with f̄₂
        _, g0, ok0 = nav.evaluate(q0)
        s0 = np.sign(sigma(q0[ok0], g0[ok0]))
        sign0[ok0] = np.where(s0 == 0, 1.0, s0)
        phi_entry[ok0] = nav.evaluate(q0[ok0])[0]
        switches[:] = 1
    arc = np.zeros(n)
    arc_xy = np.zeros(n)
    steps = np.zeros(n, dtype=np.int64)
    phi_last = np.ones(n)
    violations = np.zeros(n, dtype=bool)
    h_state = np.full(n, cfg.ds_max)
    noisy = cfg.actuation_noise > 0 or sense is not None
    trajs = [Trajectory() for _ in range(min(cfg.record, n))]

    for _ in range(cfg.max_steps):
        idx = np.flatnonzero((mode == Mode.F1) | (mode == Mode.F2))
        if idx.size == 0:
            break
        q_true = q[idx]
        q_ctl = sense(q_true, rng) if sense is not None else q_true
        seen: NDArray[np.bool_] = np.all(np.isfinite(q_ctl), axis=1)  # a failed pose estimate: stands still this step
        q_ctl = np.where(seen[:, None], q_ctl, q_true)
        phi, g, ok = nav.evaluate(q_ctl)
        true_ok = nav.inside(q_true) if sense is not None else ok
        th = q_ctl[:, 2]
        xi = xi_parts(g[:, 0], g[:, 1], g[:, 2], th)
        sg = np.sign(sigma(q_ctl, g))
        m = mode[idx]
        flipped = (m == Mode.F2) & (sg != sign0[idx]) & (sg != 0)
        new = hybrid_transition(m, phi, np.nan_to_num(xi, nan=0.5), flipped, params)
        enter_f2 = (new == Mode.F2) & (m != Mode.F2)
        sign0[idx[enter_f2]] = np.where(sg[enter_f2] == 0, 1.0, sg[enter_f2])
        phi_entry[idx[enter_f2]] = phi[enter_f2]
        switches[idx[enter_f2]] += 1
        lost = ~true_ok | (~ok & (sense is None))
        violations[idx[~true_ok]] = True
        new[lost] = Mode.FAILED
        mode[idx] = new
        phi_last[idx] = phi

        for j, tr in zip(range(len(trajs)), trajs, strict=False):
            pos = np.searchsorted(idx, j)
            if pos < idx.size and idx[pos] == j:
                tr.q.append(q[j].copy())
                tr.phi.append(float(phi[pos]))
                tr.mode.append(int(new[pos]))
                tr.s.append(float(arc[j]))

        mv = ((new == Mode.F1) | (new == Mode.F2)) & seen
        if not mv.any():
            continue
        sel = idx[mv]
        qa = q[sel]
        qc = q_ctl[mv]
        md = new[mv]
        sgn = sign0[sel]
        tgt = phi_entry[sel] if params.phi_target == 0 else np.full(len(sel), params.phi_target)
        dist = np.linalg.norm(qa - goal, axis=1)
        cap = np.minimum(cfg.ds_max, cfg.ds_rel * dist)
        if noisy:
            hs = np.minimum(h_state[sel], cap)
            h = hs[:, None]
            d = _direction(nav, qc, md, sgn, params, tgt)
            # controller's input u = Bᵀ(q̂)d, applied through the true B(q) with multiplicative noise
            u1 = -np.sin(qc[:, 2]) * d[:, 0] + np.cos(qc[:, 2]) * d[:, 1]
            u2 = d[:, 2]
            if cfg.actuation_noise > 0:
                u1 = u1 * (1 + cfg.actuation_noise * rng.standard_normal(len(sel)))
                u2 = u2 * (1 + cfg.actuation_noise * rng.standard_normal(len(sel)))
            th_t = qa[:, 2]
            step = np.nan_to_num(np.stack([-np.sin(th_t) * u1, np.cos(th_t) * u1, u2], axis=-1) * h)
            # numerical step control only: a step that would leave Q is retried shorter (the noise is redrawn);
            # drift of φ is the noise's doing and is left to the controller (β regulation) to correct
            accept = nav.inside(qa + step) | (hs <= cfg.ds_min)
            h_state[sel] = np.where(accept, np.minimum(hs * 1.5, cfg.ds_max), np.maximum(hs / 3.0, cfg.ds_min))
            step = np.where(accept[:, None], step, 0.0)
        else:
            hs = np.minimum(h_state[sel], cap)
            h = hs[:, None]
            k1 = _direction_from(phi[mv], g[mv], ok[mv], qa[:, 2], md, sgn, params, tgt)
            k2 = _direction(nav, qa + 0.5 * h * k1, md, sgn, params, tgt)
            k3 = _direction(nav, qa + 0.5 * h * k2, md, sgn, params, tgt)
            k4 = _direction(nav, qa + h * k3, md, sgn, params, tgt)
            step = h * (k1 + 2 * k2 + 2 * k3 + k4) / 6.0
            # step-size control: f₁ must not raise φ, f̄₂ must stay on its level set; otherwise retry smaller
            phi_old = phi[mv]
            phi_new, _, ok_new = nav.evaluate(qa + np.nan_to_num(step))
            drift = np.abs(phi_new - phi_old)
            good_f1 = phi_new <= phi_old * (1 + 1e-9)
            if params.beta > 0:  # regulated f̂₂ moves φ towards φ*; only overshoot past φ* is an error
                lo = np.minimum(phi_old, tgt) * (1 - cfg.level_tol)
                hi = np.maximum(phi_old, tgt) * (1 + cfg.level_tol)
                good_f2 = (phi_new >= lo) & (phi_new <= hi)
            else:
                good_f2 = drift <= cfg.level_tol * np.maximum(phi_old, 1e-12)
            accept = ok_new & np.isfinite(step).all(axis=1) & np.where(md == Mode.F1, good_f1, good_f2)
            accept |= hs <= cfg.ds_min  # never stall: the smallest step is always taken
            h_state[sel] = np.where(accept, np.minimum(hs * 1.5, cfg.ds_max), np.maximum(hs / 3.0, cfg.ds_min))
            step = np.where(accept[:, None], np.nan_to_num(step), 0.0)
        q[sel] = qa + step
        arc[sel] += np.linalg.norm(step, axis=1)
        arc_xy[sel] += np.linalg.norm(step[:, :2], axis=1)
        steps[sel] += 1

    # robots still running when the budget ran out
    running = (mode == Mode.F1) | (mode == Mode.F2)
    if running.any():
        phi_end, _, _ = nav.evaluate(q[running])
        phi_last[running] = phi_end
    mode[running & (phi_last < params.epsilon)] = Mode.DONE
    mode[(mode == Mode.F1) | (mode == Mode.F2)] = Mode.FAILED
    return BatchResult(q0, q, mode, switches, arc, arc_xy, violations, steps, phi_last, trajs)
