"""Controller and campaign timing: µs per controller step (φ, ∇φ, σ, u), one robot and per robot in a batch.

Run: ``rhex-servo bench control`` (or ``python -m bench.control``). Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from control.camera_map import LINEAR_LANDMARK
from control.fields import xi_parts
from control.hybrid import Mode, hybrid_inputs
from control.navigation import ThreeBeaconNavigation
from control.sigma import ManifoldSigma, destabilising_sign
from control.stable_manifold import stable_manifold_for_navigation
from sim_backend.campaign import CampaignSpec, run_campaign


def controller_step_us(n: int, repeats: int) -> tuple[float, float]:
    """(median, p99) µs per call of one full controller step for a batch of n robots."""
    nav = ThreeBeaconNavigation.from_goal_pose(LINEAR_LANDMARK, [0.0, -1.6, 0.0], kappa=1000.0)
    manifold = stable_manifold_for_navigation(nav, 2)
    sigma = ManifoldSigma(manifold, destabilising_sign(nav, manifold))
    rng = np.random.default_rng(0)
    m = 4 * n + 100
    q = np.stack([rng.uniform(-0.5, 0.5, m), rng.uniform(-2.5, -1.2, m), rng.uniform(-0.2, 0.2, m)], axis=1)
    q = q[nav.inside(q)][:n]
    mode = np.full(n, Mode.F2)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        phi, g, ok = nav.evaluate(q)
        xi = xi_parts(g[:, 0], g[:, 1], g[:, 2], q[:, 2])
        s = sigma(q, g)
        u = hybrid_inputs(g, q[:, 2], np.sign(s), mode)
        times.append(time.perf_counter() - t)
    assert np.isfinite(u).all() and np.isfinite(xi).all() and ok.all() and np.isfinite(phi).all()
    a = np.array(times) * 1e6
    return float(np.median(a)), float(np.percentile(a, 99))


def core_step_us(steps: int) -> tuple[float, float, dict[str, int]]:
    """(median, p99) µs of one step of the supervisor's core as deployed (``SupervisorCore.step`` with the
    default configuration: the short controller, the state machine, the command and state fields), over a
    simulated approach: a unicycle at 30 Hz obeying the core's commands with exact poses and bearings; and how
    many steps each mode took."""
    from collections import Counter
    from types import SimpleNamespace

    from control.camera_map import camera_map
    from runtime.config import default_config
    from runtime.processes.supervisor import core_for

    cfg = default_config()
    core = core_for(cfg, paths="now")
    landmark = core.settings.goal.landmark
    q = np.array([0.4, -2.6, 0.15])
    dt_ns = int(1e9 / 30)
    now = 10**12
    core.request_goal(SimpleNamespace(kind="pose", pose=(0.0, -1.6, 0.0)), now)
    times, modes = [], Counter[str]()
    for k in range(steps):
        now += dt_ns
        z = camera_map(q, landmark)
        core.add_bearings(SimpleNamespace(seq=k, stamp_ns=now, status="OK", zeta=tuple(float(v) for v in z),
                                          seen_zeta=tuple(float(v) for v in z), frame_stamp_ns=now))  # fmt: skip
        pose = SimpleNamespace(seq=k, valid=True, status="OK", x_m=float(q[0]), y_m=float(q[1]),
                               theta_rad=float(q[2]), frame_stamp_ns=now, replayed=False)  # fmt: skip
        t = time.perf_counter()
        step = core.step(pose, now)
        times.append(time.perf_counter() - t)
        modes[step.state["mode"]] += 1
        v, w = step.command["forward_mps"], step.command["turn_radps"]
        q = q + (dt_ns / 1e9) * np.array([-np.sin(q[2]) * v, np.cos(q[2]) * v, w])
        if step.state["mode"] == "done":
            break
    a = np.array(times) * 1e6
    return float(np.median(a)), float(np.percentile(a, 99)), dict(modes)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="rhex-servo bench control")
    p.add_argument("--campaign-runs", type=int, default=10_000)
    p.add_argument("--jobs", type=int, default=2)
    args = p.parse_args(argv)
    med, p99, modes = core_step_us(3000)
    print(f"supervisor core step as deployed (state machine, short controller, fields), 1 robot: median {med:8.1f} µs"
          f"   p99 {p99:8.1f} µs   ({sum(modes.values())} steps: {modes})")
    med, p99 = controller_step_us(1, 2000)
    print(f"controller step (φ, ∇φ, ξ, σ₃, u), 1 robot:        median {med:8.1f} µs   p99 {p99:8.1f} µs")
    med, p99 = controller_step_us(10_000, 50)
    print(f"controller step, batch of 10⁴, per robot:         median {med / 1e4:8.3f} µs   p99 {p99 / 1e4:8.3f} µs")
    spec = CampaignSpec(problem="three-beacon", runs=args.campaign_runs, seed=1)
    t = time.perf_counter()
    res = run_campaign(spec, jobs=args.jobs, chunk=max(1, args.campaign_runs // (4 * args.jobs)))
    wall = time.perf_counter() - t
    s = res.summary
    print(f"three-beacon campaign: {s['runs']} runs in {wall:.1f} s = {s['runs'] / wall:.0f} runs/s "
          f"({args.jobs} jobs); success {s['success_rate'] * 100:.1f} %")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
