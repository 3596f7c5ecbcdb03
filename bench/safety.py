"""The safety chain's stop latency after the supervisor dies: ``python -m bench.safety [--trials N]``.

A closed-loop simulated run (runtime/harness/graph.py: router, sim-robot, capture --source sim, vision, pose,
supervisor, driver as separate processes; CAN on udp_multicast inside a private network namespace, or vcan0).
Each trial waits until the robot walks under control, then kills the supervisor (SIGKILL) or hangs it
(SIGSTOP), and measures on the CAN bus (a sniffer's ``time.monotonic()`` arrival stamps) and in the simulated
truth (its source stamps; CLOCK_MONOTONIC is shared by the processes of one host):

* last valid GaitCommand (the one the driver reports it took last, DriverStatus ``last_command_seq``, by its
  ``stamp_ns``) → STOP (DEADMAN) on the bus (the issue's figure; the last one *published* is reported too);
* last GAIT_CMD frame on the bus → STOP (DEADMAN) on the bus;
* STOP → the motor stack reports STOPPED (MOTOR_STATUS);
* last GaitCommand published → the body stands still (sim/truth |v| < 0.01 m/s and |ω| < 0.01 rad/s; the
  gait response decays with τ = 0.15 s, so this is dominated by the body, not by the software).

Then the supervisor is restarted (or continued) and the next trial waits for the loop to walk again; the goal
alternates between the two ends of the scene so the robot never runs out of room. Prints one table per fault
and a JSON line with every figure. Not a test: the deadman's figures are asserted (with generous bounds) in
tests/integration/test_safety_chain.py.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from drivers import gait_protocol as gp
from runtime.harness.graph import Graph, GraphError, GraphSpec, is_gait_cmd, is_stop, is_walk_cmd, motor_state
from runtime.progress import Progress, add_quiet_argument


@dataclass(frozen=True)
class DeadmanTrial:
    """One supervisor fault. Times in s; ``*_to_*`` are intervals on the shared monotonic clock."""

    fault: str  # "kill" (SIGKILL) or "hang" (SIGSTOP)
    fault_to_stop_s: float
    """the signal sent → STOP (DEADMAN) on the bus (kill: the driver saw the supervisor's liveliness vanish)"""
    command_to_stop_s: float
    """last valid GaitCommand (the last one the driver took, by its stamp) → STOP (DEADMAN) on the bus"""
    published_to_stop_s: float
    """last GaitCommand the supervisor published (seen by the observer) → STOP (DEADMAN)"""
    gait_frame_to_stop_s: float
    """last GAIT_CMD frame on the bus → STOP (DEADMAN)"""
    stop_to_motor_stopped_s: float
    """STOP on the bus → MOTOR_STATUS state STOPPED"""
    command_to_still_s: float
    """last valid GaitCommand → the body stands still (sim/truth)"""
    speed_at_fault_mps: float
    walk_frames_after_stop: int
    """walking GAIT_CMD frames on the bus between the STOP and the recovery (must be 0)"""
    driver_state: str
    """DriverStatus state reported after the fault (``deadman``)"""
    upstream_losses: int
    """times the driver saw the supervisor's liveliness vanish during the trial (kill: 1, hang: 0)"""
    recovery_s: float
    """SIGCONT / start of the new supervisor process → the robot walks under control again"""


def _upstream_losses(graph: Graph) -> int:
    latest = graph.status.latest()
    return 0 if latest is None else int(latest.counters.get("upstream_losses", 0))


def deadman_trial(graph: Graph, fault: str, timeout_s: float = 5.0) -> DeadmanTrial:
    """Kill or hang the supervisor while the robot walks; measure the stop; bring the supervisor back."""
    if fault not in ("kill", "hang"):
        raise ValueError(f"fault must be 'kill' or 'hang', got {fault!r}")
    walking = graph.keep_walking(min_speed_mps=0.08, steady_s=0.3)
    losses_before = _upstream_losses(graph)
    mark = graph.bus_mark()
    t_fault = graph.kill("supervisor") if fault == "kill" else graph.pause("supervisor")
    try:
        stop = graph.wait_bus(
            lambda f: f.received_s > t_fault and is_stop(gp.StopReason.DEADMAN)(f), timeout_s, mark,
            "STOP (DEADMAN) after the supervisor fault",
        )
        _, still = graph.wait_still(timeout_s, after=stop.received_s)
        _, status = graph.status.wait_for(lambda d: d.state == "deadman", timeout_s, t_fault, "DriverStatus deadman")
        motor = graph.wait_bus(
            lambda f: f.received_s > stop.received_s and motor_state(f) is gp.MotorState.STOPPED, timeout_s, mark,
            "MOTOR_STATUS STOPPED",
        )
        frames = graph.bus_frames_since(t_fault - 1.0)
        gait = [f.received_s for f in frames if is_gait_cmd(f) and f.received_s < stop.received_s]
        before = [m for m in graph.commands.since(t_fault - 2.0) if m.stamp_ns / 1e9 <= t_fault]
        if not gait or not before:
            raise GraphError("no GAIT_CMD frame / GaitCommand before the supervisor fault")
        # the last valid command: the one the driver reports it took last (DriverStatus last_command_seq) of
        # the dead supervisor's epoch; the newest one published if the observer missed it
        epoch = before[-1].epoch_ns
        taken = [m for m in before if m.epoch_ns == epoch and m.seq == status.last_command_seq]
        last_cmd = (taken[-1] if taken else max(before, key=lambda m: m.stamp_ns)).stamp_ns / 1e9
        last_published = max(m.stamp_ns for m in before) / 1e9
        losses = _upstream_losses(graph) - losses_before
    finally:
        t_back = time.monotonic()
        if fault == "hang":
            graph.resume("supervisor")
        else:
            graph.restart("supervisor")
    graph.keep_walking()
    walk_after = [f for f in graph.bus_frames(mark) if stop.received_s < f.received_s < t_back and is_walk_cmd(f)]
    return DeadmanTrial(
        fault=fault,
        fault_to_stop_s=stop.received_s - t_fault,
        command_to_stop_s=stop.received_s - last_cmd,
        published_to_stop_s=stop.received_s - last_published,
        gait_frame_to_stop_s=stop.received_s - max(gait),
        stop_to_motor_stopped_s=motor.received_s - stop.received_s,
        command_to_still_s=still.stamp_ns / 1e9 - last_cmd,
        speed_at_fault_mps=walking.forward_mps,
        walk_frames_after_stop=len(walk_after),
        driver_state=status.state,
        upstream_losses=losses,
        recovery_s=time.monotonic() - t_back,
    )


def summary(trials: list[DeadmanTrial]) -> dict[str, dict[str, float]]:
    """Median and max (ms) of each interval over the trials."""
    out: dict[str, dict[str, float]] = {}
    names = ("fault_to_stop_s", "command_to_stop_s", "published_to_stop_s", "gait_frame_to_stop_s",
             "stop_to_motor_stopped_s", "command_to_still_s", "recovery_s")
    for name in names:
        values = [getattr(t, name) for t in trials]
        out[name.removesuffix("_s") + "_ms"] = {
            "median": round(statistics.median(values) * 1e3, 1),
            "max": round(max(values) * 1e3, 1),
            "min": round(min(values) * 1e3, 1),
        }
    return out


def print_table(fault: str, trials: list[DeadmanTrial], deadman_s: float) -> None:
    s = summary(trials)
    label = {"kill": "supervisor SIGKILL", "hang": "supervisor SIGSTOP"}[fault]
    print(f"\n{label}: {len(trials)} trials, [driver] deadman_timeout_s = {deadman_s}")
    print(f"{'interval':<52} {'median':>9} {'max':>9} {'min':>9}")
    names = {
        "fault_to_stop_ms": "signal sent -> STOP (DEADMAN) on bus",
        "command_to_stop_ms": "last valid GaitCommand -> STOP (DEADMAN) on bus",
        "published_to_stop_ms": "last GaitCommand published -> STOP (DEADMAN)",
        "gait_frame_to_stop_ms": "last GAIT_CMD frame on bus -> STOP (DEADMAN)",
        "stop_to_motor_stopped_ms": "STOP -> MOTOR_STATUS STOPPED",
        "command_to_still_ms": "last valid GaitCommand -> body still (truth)",
        "recovery_ms": "SIGCONT / new process started -> walking again",
    }
    for key, text in names.items():
        v = s[key]
        print(f"{text:<52} {v['median']:>7.1f}ms {v['max']:>7.1f}ms {v['min']:>7.1f}ms")
    speeds = sorted(abs(round(t.speed_at_fault_mps, 1)) for t in trials)
    gaits = {v: speeds.count(v) for v in speeds}
    print(f"settled gait at the fault (m/s: trials): {gaits}; walking GAIT_CMD after the STOP: "
          f"{sum(t.walk_frames_after_stop for t in trials)}; driver states: {sorted({t.driver_state for t in trials})}"
          f"; supervisor liveliness lost (seen by the driver): {sum(t.upstream_losses for t in trials)}")
    for speed in sorted(gaits):
        still = [t.command_to_still_s for t in trials if abs(round(t.speed_at_fault_mps, 1)) == speed]
        print(f"  from {speed:.1f} m/s: last valid GaitCommand -> body still median "
              f"{statistics.median(still) * 1e3:.0f} ms, max {max(still) * 1e3:.0f} ms (n={len(still)})")


def run_bench(
    trials: int, faults: list[str], deadman_s: float | None, workdir: Path, quiet: bool = False
) -> dict[str, object]:
    from runtime import netns
    from runtime.launch.plan import free_udp_port

    can = netns.can_test_bus_config(port=free_udp_port())
    overrides = () if deadman_s is None else (f"driver.deadman_timeout_s={deadman_s}",)
    results: dict[str, object] = {"can_bus": can.describe(), "trials": trials}
    with Graph(GraphSpec(workdir=workdir, can=can, overrides=overrides)) as graph:
        from runtime.config import load_config

        deadman = load_config(graph.config_path, overrides).driver.deadman_timeout_s
        results["deadman_timeout_s"] = deadman
        for fault in faults:
            done: list[DeadmanTrial] = []
            with Progress(f"supervisor {fault}", unit="trial", quiet=quiet) as progress:
                for i in range(trials):
                    done.append(deadman_trial(graph, fault))
                    progress(i + 1, trials)
            print_table(fault, done, deadman)
            results[fault] = {"summary": summary(done), "trials": [asdict(t) for t in done]}
        exited = graph.exited()
        if exited:
            raise GraphError(f"processes exited during the bench: {exited}\n{graph.describe()}")
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="rhex-servo bench safety", description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=20, help="trials per fault (default 20)")
    parser.add_argument("--fault", choices=("kill", "hang", "both"), default="both")
    parser.add_argument("--deadman-timeout-s", type=float, default=None,
                        help="override [driver] deadman_timeout_s (default: the configuration's, 0.1 s)")
    parser.add_argument("--json", type=Path, default=None, help="also write every figure to this file")
    add_quiet_argument(parser)
    args = parser.parse_args(argv)
    from runtime import netns

    rc = netns.run_module_with_a_can_bus("bench.safety", sys.argv[1:] if argv is None else argv, "bench.safety")
    if rc is not None:
        return rc
    faults = ["kill", "hang"] if args.fault == "both" else [args.fault]
    with tempfile.TemporaryDirectory(prefix="rhx-safety-") as tmp:
        results = run_bench(args.trials, faults, args.deadman_timeout_s, Path(tmp), args.quiet)
    text = json.dumps(results)
    print(json.dumps({k: v if k not in faults else v["summary"] for k, v in results.items()}))  # type: ignore[index]
    if args.json is not None:
        args.json.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
