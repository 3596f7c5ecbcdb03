"""A soak: the deployed graph (``rhex-servo up --sim``) driven through back-to-back random goals for a long time.

``rhex-servo bench soak --minutes 60 [--out DIR] [--seed S]`` starts ``up --sim --headless --keep-running
--record DIR/soak.mcap`` (every process its own OS process, as deployed in simulation), connects an observer to
its router and, goal after goal, sets a pose drawn uniformly over the visibility set Q (the supervisor plans
it, searches if it must, walks there and reports DONE), until the time is up. Every ``--sample-s`` it reads
each process's resident memory (``/proc/PID/status`` VmRSS). At the end it stops the graph with SIGINT, reads
the recording back and reports:

* per process: RSS at the start and the end, its maximum, and the slope of a least-squares line through the
  samples after the first ``--warmup-min`` minutes (MiB per hour: growth a long mission would notice);
* goals set, accepted, reached (DONE within ``--goal-timeout-s``), and the time per goal;
* commands: GaitCommands seen by the observer and the gaps in their sequence numbers (lost on the way to the
  observer), the driver's own counts (accepted, refused by reason — ``stale`` are the late ones —, deadman
  trips) from its last DriverStatus;
* the recording: messages per key in the MCAP file against those the observer received in the same time (a
  complete recording has every message of every key but the camera frames, which are kept 1 in 30);
* restarts: ``up`` restarts nothing — a process that dies ends the run, which the report then says.

A figure, never an assertion. The machine line says what it ran on.
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from runtime import keys
from runtime.config import load_config
from runtime.figures import machine, stats
from runtime.launch import table
from runtime.launch.plan import free_tcp_port
from runtime.messages import ControllerState, DriverStatus, GaitCommand, Goal, GoalReply
from runtime.progress import Progress, add_quiet_argument
from runtime.recording import read_recording
from sim_backend.starts import draw_starts

COMMAND_TO_NAME = {e.command: e.name for e in table.PROCESS_TABLE}


@dataclass
class Memory:
    """RSS samples (s since the start, MiB) of one process."""

    samples: list[tuple[float, float]] = field(default_factory=list)

    def summary(self, warmup_s: float) -> dict[str, float | list[list[float]] | None]:
        late = [(t, m) for t, m in self.samples if t >= warmup_s]
        slope = None
        if len(late) >= 3 and late[-1][0] - late[0][0] > 60.0:
            t = np.array([s[0] for s in late]) / 3600.0
            m = np.array([s[1] for s in late])
            slope = float(np.polyfit(t, m, 1)[0])
        return {
            "start_mib": round(self.samples[0][1], 1) if self.samples else None,
            "end_mib": round(self.samples[-1][1], 1) if self.samples else None,
            "max_mib": round(max(m for _, m in self.samples), 1) if self.samples else None,
            "slope_mib_per_h": None if slope is None else round(slope, 2),
            "samples": len(self.samples),
            "curve": [[round(t, 1), round(m, 1)] for t, m in self.samples[:: max(1, len(self.samples) // 60)]],
        }


def descendants(root: int) -> list[int]:
    """PIDs of every process below ``root`` (from /proc's parent links)."""
    children: dict[int, list[int]] = collections.defaultdict(list)
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        children[ppid].append(int(entry))
    out, todo = [], [root]
    while todo:
        pid = todo.pop()
        for c in children.get(pid, []):
            out.append(c)
            todo.append(c)
    return out


def process_name(pid: int) -> str | None:
    """The graph process a PID runs (``python -m runtime.cli <command>``), or None."""
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return None
    words = [a.decode(errors="replace") for a in argv]
    if "runtime.cli" not in words:
        return None
    i = words.index("runtime.cli")
    return COMMAND_TO_NAME.get(words[i + 1]) if i + 1 < len(words) else None


def rss_mib(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


class Observer:
    """A zenoh node on the run's router: counts what it hears, sets goals, waits for DONE."""

    def __init__(self, port: int) -> None:
        from runtime.node import Node

        cfg = load_config(None, [f'zenoh.connect=["tcp/127.0.0.1:{port}"]', "zenoh.connect_timeout_s=30.0"])
        self.node = Node("soak", cfg, liveliness=False, health=False, handle_signals=False)
        self.node.__enter__()
        self.received: collections.Counter[str] = collections.Counter()
        self.command_gaps = 0
        self._last_command: dict[int, int] = {}
        self.states = self.node.subscribe(keys.CONTROL_STATE, delivery="fifo", capacity=4096, max_age_s=None)
        self.commands = self.node.subscribe(keys.GAIT_COMMAND, delivery="fifo", capacity=4096, max_age_s=None)
        self.status = self.node.subscribe(keys.DRIVER_STATUS, delivery="fifo", capacity=1024, max_age_s=None)
        self.counted = [self.node.subscribe(s, delivery="fifo", capacity=4096, max_age_s=None)
                        for s in (keys.BEARINGS, keys.POSE, keys.SIM_TRUTH)]  # fmt: skip
        self.last_state: ControllerState | None = None
        self.last_status: DriverStatus | None = None

    def drain(self) -> None:
        for s in self.states.drain():
            self.received[keys.CONTROL_STATE.suffix] += 1
            self.last_state = s
        for c in self.commands.drain():
            self.received[keys.GAIT_COMMAND.suffix] += 1
            self._command(c)
        for d in self.status.drain():
            self.received[keys.DRIVER_STATUS.suffix] += 1
            self.last_status = d
        for sub in self.counted:
            self.received[sub.label] += len(sub.drain())

    def _command(self, c: GaitCommand) -> None:
        last = self._last_command.get(c.epoch_ns)
        if last is not None and c.seq > last + 1:
            self.command_gaps += c.seq - last - 1
        self._last_command[c.epoch_ns] = c.seq

    def set_goal(self, pose: tuple[float, float, float]) -> GoalReply | None:
        request = self.node.make(Goal, kind="pose", pose=pose)
        replies = self.node.query(keys.GOAL, request, timeout_s=10.0)
        reply = replies[0] if replies else None
        return reply if isinstance(reply, GoalReply) else None

    def wait_done(self, goal: tuple[float, float, float], timeout_s: float, up: subprocess.Popen[bytes]) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and up.poll() is None:
            self.drain()
            s = self.last_state
            if s is not None and s.mode == "done" and s.goal is not None and tuple(s.goal) == goal:
                return True
            if s is not None and s.mode == "failed" and s.goal is not None and tuple(s.goal) == goal:
                return False
            self.node.wait(0.1)
        return False

    def close(self) -> None:
        self.node.__exit__(None, None, None)


def goals(n: int, seed: int, start: tuple[float, float, float]) -> list[tuple[float, float, float]]:
    """``n`` goal poses uniform over Q, each at least 0.5 m from the one before."""
    from runtime.processes.supervisor import plan_for

    cfg = load_config()
    nav = plan_for(cfg, pose=tuple(float(v) for v in cfg.supervisor.goal)).nav
    pool = draw_starts(4 * n, seed, "uniform-q", start, inside_q=lambda q: bool(nav.inside([q])[0]))
    out: list[tuple[float, float, float]] = []
    prev = start
    for g in pool:
        if math.hypot(g[0] - prev[0], g[1] - prev[1]) >= 0.5:
            out.append(g)
            prev = g
        if len(out) == n:
            break
    return out


def run_soak(args: argparse.Namespace) -> dict[str, Any]:
    out_dir: Path = args.out
    out_dir.mkdir(parents=True, exist_ok=True)
    mcap = out_dir / "soak.mcap"
    if mcap.exists() and not args.force:
        raise SystemExit(f"rhex-servo bench soak: {mcap} exists (use --force to overwrite)")
    mcap.unlink(missing_ok=True)
    port = free_tcp_port()
    total_s = args.minutes * 60.0
    cmd = [sys.executable, "-m", "runtime.cli", "up", "--sim", "--headless", "--keep-running", "--port", str(port),
           "--record", str(mcap), "--duration", str(total_s + 600.0), "--run-dir", str(out_dir / "logs")]  # fmt: skip
    up_out = open(out_dir / "up.json", "wb")  # closed below, after up exits
    up_err = open(out_dir / "up.log", "wb")
    up = subprocess.Popen(cmd, stdout=up_out, stderr=up_err, stdin=subprocess.DEVNULL)
    memory: dict[str, Memory] = collections.defaultdict(Memory)
    t0 = time.monotonic()
    observer: Observer | None = None
    results: list[dict[str, Any]] = []
    try:
        observer = Observer(port)
        start = load_config().sim_robot.start
        todo = goals(int(args.minutes * 6) + 10, args.seed, start)  # a goal takes ~20-60 s
        next_sample = t0
        with Progress("soak", unit="s", quiet=args.quiet) as progress:
            for goal in todo:
                now = time.monotonic()
                if now - t0 >= total_s or up.poll() is not None:
                    break
                reply = observer.set_goal(goal)
                t_goal = time.monotonic()
                accepted = bool(reply and reply.accepted)
                deadline = min(t_goal + args.goal_timeout_s, t0 + total_s)
                done = False
                while accepted and time.monotonic() < deadline and up.poll() is None:
                    if time.monotonic() >= next_sample:
                        for pid in descendants(up.pid):
                            name, rss = process_name(pid), rss_mib(pid)
                            if name is not None and rss is not None:
                                memory[name].samples.append((time.monotonic() - t0, rss))
                        next_sample += args.sample_s
                    done = observer.wait_done(goal, min(args.sample_s, deadline - time.monotonic()), up)
                    if done:
                        break
                    progress(min(int(time.monotonic() - t0), int(total_s)), int(total_s))
                results.append({"goal": goal, "accepted": accepted, "reason": reply.reason if reply else "no reply",
                                "reached": done, "s": round(time.monotonic() - t_goal, 2)})  # fmt: skip
                progress(min(int(time.monotonic() - t0), int(total_s)), int(total_s))
    finally:
        died = up.poll()
        if up.poll() is None:
            up.send_signal(signal.SIGINT)
            try:
                up.wait(timeout=60)
            except subprocess.TimeoutExpired:
                up.kill()
                up.wait()
        if observer is not None:
            observer.drain()
        up_out.close()
        up_err.close()
    wall = time.monotonic() - t0
    assert observer is not None
    status = observer.last_status
    recording = read_recording(mcap)
    recorded = recording.counts()
    observer.close()
    reached = [r for r in results if r["reached"]]
    counters = status.counters if status else {}
    driver_counts = {k: v for k, v in counters.items() if k.startswith(("commands_", "deadman", "upstream"))}
    by_suffix = {k.split("/", 2)[2] if k.startswith(keys.ROOT + "/") else k: n for k, n in recorded.items()}
    return {
        "command": "rhex-servo bench soak " + " ".join(sys.argv[3:] if sys.argv[1:3] == ["bench", "soak"] else []),
        "machine": machine(),
        "minutes": args.minutes,
        "wall_s": round(wall, 1),
        "up_exit_code": up.returncode,
        "died_during_run": died is not None,
        "restarts": 0,
        "memory": {name: m.summary(args.warmup_min * 60.0) for name, m in sorted(memory.items())},
        "goals": {
            "set": len(results),
            "accepted": sum(1 for r in results if r["accepted"]),
            "reached": len(reached),
            "seconds_per_goal": stats([r["s"] for r in reached]),
            "not_reached": [r for r in results if not r["reached"]][:20],
        },
        "commands": {
            "seen_by_observer": observer.received[keys.GAIT_COMMAND.suffix],
            "seq_gaps_at_observer": observer.command_gaps,
            "driver_counters": driver_counts,
        },
        "recording": {
            "file": str(mcap),
            "recorded": by_suffix,
            "observed": dict(observer.received),
        },
    }


def print_report(r: dict[str, Any]) -> None:
    print(f"soak: {r['minutes']} min of `up --sim`, {r['wall_s']} s wall; machine: {r['machine']}")
    g = r["goals"]
    t = g["seconds_per_goal"] or {}
    print(f"goals: {g['set']} set, {g['accepted']} accepted, {g['reached']} reached "
          f"(time per goal mean {t.get('mean')} s, p90 {t.get('p90')} s)")  # fmt: skip
    print(f"{'process':<12} {'start MiB':>10} {'end MiB':>9} {'max MiB':>9} {'slope MiB/h':>12}")
    for name, m in r["memory"].items():
        print(f"{name:<12} {m['start_mib']!s:>10} {m['end_mib']!s:>9} {m['max_mib']!s:>9} {m['slope_mib_per_h']!s:>12}")
    c = r["commands"]
    print(f"commands: {c['seen_by_observer']} seen, {c['seq_gaps_at_observer']} missing at the observer; "
          f"driver: {c['driver_counters']}")  # fmt: skip
    rec = r["recording"]
    for key, n in sorted(rec["observed"].items()):
        print(f"recording {key}: {rec['recorded'].get(key, 0)} recorded / {n} observed")
    print(f"up exit code {r['up_exit_code']}; a process died during the run: {r['died_during_run']}; "
          f"restarts: {r['restarts']} (up restarts nothing)")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="rhex-servo bench soak", description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=60.0)
    parser.add_argument("--out", type=Path, default=Path("soak"), help="directory for soak.mcap, logs, soak.json")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--sample-s", type=float, default=10.0, help="seconds between memory samples")
    parser.add_argument("--warmup-min", type=float, default=5.0, help="memory slope from this minute on")
    parser.add_argument("--goal-timeout-s", type=float, default=150.0)
    parser.add_argument("--force", action="store_true", help="overwrite the recording in --out")
    add_quiet_argument(parser)
    args = parser.parse_args(argv)
    if not args.minutes > 0 or not args.sample_s > 0:
        print("rhex-servo bench soak: --minutes and --sample-s must be > 0", file=sys.stderr)
        return 2
    def on_term(_signum: int, _frame: Any) -> None:
        raise KeyboardInterrupt  # so that the graph is stopped (SIGINT to up) on the way out

    signal.signal(signal.SIGTERM, on_term)
    result = run_soak(args)
    (args.out / "soak.json").write_text(json.dumps(result, indent=2) + "\n")
    print_report(result)
    return 0
