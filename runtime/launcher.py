"""``rhex-servo up``: start the whole process graph as separate OS processes, supervise it, report the outcome.

One child per box of the architecture (``rhex-servo <name>`` each): router, capture (in simulation the
simulated camera, ``--source sim``, rendering the view from the twin's truth), sim-robot (simulation only),
vision, pose, supervisor, driver, telemetry (with ``--record`` or a live viewer). The launcher

1. builds the run's configuration and picks the CAN bus (:mod:`runtime.launch.plan`): socketcan ``vcan0`` if
   present; udp_multicast if this process already lives in a private network namespace (a test run);
   otherwise udp_multicast inside a private namespace that it creates for the processes on the bus, the
   driver and the simulated motor stack. That pair runs under a small group process
   (:mod:`runtime.launch.children`) inside ``unshare --net`` (root) or ``unshare -rn`` (user namespaces), and
   reaches the zenoh router through a Unix socket, which crosses network namespaces; everything else stays
   on the host's loopback, so a live Rerun viewer can connect to telemetry;
2. (this module) starts the router and waits for its ``READY=1`` (sd_notify), then the rest of
   :data:`~runtime.launch.table.PROCESS_TABLE`, waits until every process holds its liveliness token, sets the goal at
   once through the ``control/goal`` queryable (no valid pose is needed: from a start where the landmark is
   not usable the supervisor searches for it), and watches ``sim/truth`` and ``control/state`` until the
   supervisor reports DONE (plus a settling time) or FAILED (its search gave up), ``--duration`` runs out, a
   signal arrives, no pose estimate of any kind arrives within ``FIRST_POSE_TIMEOUT_S`` (the camera path is
   dead), or a child dies — a dying child is reported with the tail of its log and ends the run with exit
   code 1; nothing is ever restarted. The loop sleeps on one selector (:mod:`runtime.launch.events`): a
   child's exit, a signal, a liveliness change or a message wakes it, else the next deadline; it never polls;
3. stops every child by PID (SIGTERM, then SIGKILL), supervisor first, router last, also on SIGINT, and
   prints the outcome as one JSON object on stdout (:class:`~runtime.launch.outcome.Outcome`).

Exit codes: 0 goal reached (or stopped by SIGINT/SIGTERM), 1 a child died or the launcher failed, 2 bad
arguments or configuration (including a refused goal), 3 the graph did not come up (or no pose estimate at
all), 4 goal not reached within ``--duration``, 5 the landmark could not be brought into view: the
supervisor's search failed (the outcome's ``failure``, ``never_seen``, ``search_s`` and ``tried`` say why).
"""

from __future__ import annotations

import argparse
import json
import shutil
import signal
import sys
import tempfile
import time
from collections.abc import Iterable, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

from runtime import keys, netns
from runtime.launch import table
from runtime.launch.children import GROUP_EXIT_FILE, Child, child_env, group_argv, log_tail
from runtime.launch.events import Wakeups
from runtime.launch.outcome import SETTLE_S, Outcome, OutcomeTracker
from runtime.launch.plan import (
    EXIT_CONFIG,
    EXIT_FAILED,
    EXIT_NOT_REACHED,
    EXIT_NOT_UP,
    EXIT_REACHED,
    EXIT_SEARCH_FAILED,
    LaunchError,
    RunPlan,
    plan_run,
)
from runtime.logs import StructLogger, configure_logging
from runtime.messages import Goal, GoalReply, PoseEstimate

if TYPE_CHECKING:  # runtime.node (zenoh) is imported when a run starts, not when the CLI loads
    from runtime.node import Node

UP_TIMEOUT_S = 60.0
ROUTER_READY_TIMEOUT_S = 20.0
FIRST_POSE_TIMEOUT_S = 30.0
"""Without any PoseEstimate (valid or not) this long after the goal, the camera → vision → pose path is dead."""


class Launcher:
    """Starts, watches and stops the children of one run (see the module docstring)."""

    def __init__(self, plan: RunPlan, run_dir: Path, log: StructLogger, wakeups: Wakeups) -> None:
        self.plan = plan
        self.run_dir = run_dir
        self.log = log
        self.wakeups = wakeups
        self.children: dict[str, Child] = {}
        self.expected = [c.name for c in plan.children]
        self.failed: tuple[str, int | None] | None = None
        self.notifications: list[str] = []

    # -- starting

    def start(self, spec_names: Iterable[str]) -> None:
        names = set(spec_names)
        specs = [c for c in self.plan.children if c.name in names]
        host = [c for c in specs if not c.in_netns]
        bus = [c for c in specs if c.in_netns]
        for c in host:
            env = child_env({"NOTIFY_SOCKET": self.wakeups.notify_socket} if c.name == "router" else None)
            self._started(Child(c.name, c.argv, self.run_dir / f"{c.name}.log", env))
        if bus:
            argv = group_argv(self.run_dir, bus)
            env = child_env(netns.private_netns_env())
            group = Child(table.BUS_GROUP, argv, self.run_dir / f"{table.BUS_GROUP}.log", env)
            self._started(group, members=[c.name for c in bus], namespace=" ".join(netns.unshare_prefix()))

    def _started(self, child: Child, **fields: Any) -> None:
        self.children[child.name] = child
        self.wakeups.watch_exit(child.name, child.proc)
        self.log.info("started", name=child.name, child_pid=child.pid, **fields)

    # -- watching

    def wait(self, timeout_s: float) -> None:
        """Sleep until an event or ``timeout_s``; LaunchError if a child exited meanwhile."""
        woken = self.wakeups.wait(timeout_s)
        self.notifications += woken.notifications
        if woken.exited:
            self.check()

    def wait_ready(self, name: str, timeout_s: float) -> None:
        """Until ``name`` sends ``READY=1`` on the run's notification socket (or exits, a signal, the timeout)."""
        deadline = time.monotonic() + timeout_s
        while "READY=1" not in self.notifications and not SIGNALLED:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise LaunchError(f"{name} was not ready within {timeout_s:g} s", EXIT_NOT_UP)
            self.wait(remaining)

    def check(self) -> None:
        """Raise LaunchError naming the first child that has exited (with the tail of its log)."""
        for name, c in self.children.items():
            code = c.poll()
            if code is None:
                continue
            who, tail = name, c.tail()
            if name == table.BUS_GROUP:
                try:
                    info = json.loads((self.run_dir / GROUP_EXIT_FILE).read_text())
                    who, code = info["name"], info["exit_code"]
                    tail = log_tail(self.run_dir / f"{who}.log")
                except (OSError, ValueError, KeyError):
                    pass  # the group itself failed: its own log says why
            self.failed = (who, code)
            self.log.error("child exited", name=who, exit_code=code, log=str(self.run_dir / f"{who}.log"), tail=tail)
            raise LaunchError(f"{who} exited with code {code} (log: {self.run_dir / f'{who}.log'})", EXIT_FAILED)

    # -- stopping

    def stop_all(self) -> dict[str, int | None]:
        codes: dict[str, int | None] = {}
        for name in table.stop_order(list(self.children)):
            codes[name] = self.children[name].stop()
        self.log.info("stopped", exit_codes=codes)
        return codes


def _set_goal(node: Node, goal: Sequence[float], log: StructLogger, timeout_s: float = 10.0) -> GoalReply | None:
    """Ask the supervisor to adopt ``goal``; retried until it answers (its queryable may still be declaring).

    None if a signal arrived meanwhile; LaunchError if the goal is refused or nobody answers."""
    from runtime.node import NodeError

    deadline = time.monotonic() + timeout_s
    request = node.make(Goal, kind="pose", pose=tuple(float(v) for v in goal))
    while True:
        try:  # planning a goal takes the short controller about a second: wait for the answer, not 1 s
            replies = node.query(keys.GOAL, request, timeout_s=max(1.0, deadline - time.monotonic()))
        except NodeError as e:
            if "Timeout" not in str(e):
                raise LaunchError(f"goal {list(goal)}: {e}", EXIT_CONFIG) from None
            replies = []  # no answer in time: as if nobody answered (retried until the deadline)
        if replies:
            reply = replies[0]
            assert isinstance(reply, GoalReply)
            log.info("goal", accepted=reply.accepted, reason=reply.reason, pose=reply.pose, zeta_goal=reply.zeta_goal)
            if not reply.accepted:
                raise LaunchError(f"goal {list(goal)} refused: {reply.reason}", EXIT_CONFIG)
            return reply
        if SIGNALLED:
            return None
        if time.monotonic() > deadline:
            raise LaunchError(f"no supervisor answered on {node.key(keys.GOAL)} within {timeout_s:g} s", EXIT_NOT_UP)


def run_graph(args: argparse.Namespace, plan: RunPlan, run_dir: Path, log: StructLogger) -> tuple[int, Outcome]:
    """Start the graph, set the goal, watch it, stop it; returns (exit code, outcome)."""
    from runtime.node import Node

    wakeups = Wakeups()
    wakeups.wake_on_signals()
    launcher = Launcher(plan, run_dir, log, wakeups)
    tracker = OutcomeTracker(plan.goal, args.tolerance_m, args.tolerance_rad, truth_required=bool(args.sim))
    code = EXIT_FAILED
    stopped_by = ""
    end_ns: int | None = None
    node: Node | None = None
    try:
        launcher.start(["router"])
        launcher.wait_ready("router", ROUTER_READY_TIMEOUT_S)
        node = Node("up", plan.cfg, liveliness=False, health=False, handle_signals=False)
        node.__enter__()
        alive: set[str] = set()

        def on_alive(process: str, is_alive: bool) -> None:
            (alive.add if is_alive else alive.discard)(process)
            wakeups.wake()

        node.watch_alive(on_alive)
        wake = wakeups.wake
        truth = node.subscribe(keys.SIM_TRUTH, delivery="fifo", capacity=4096, max_age_s=None, on_arrival=wake)
        states = node.subscribe(keys.CONTROL_STATE, delivery="fifo", capacity=1024, max_age_s=None, on_arrival=wake)
        poses = node.subscribe(keys.POSE, max_age_s=None, on_arrival=wake)
        launcher.start(n for n in launcher.expected if n != "router")
        deadline = time.monotonic() + UP_TIMEOUT_S
        wanted = set(launcher.expected)
        while not SIGNALLED and not wanted <= alive:
            if time.monotonic() > deadline:
                raise LaunchError(f"not up within {UP_TIMEOUT_S:g} s: missing {sorted(wanted - alive)}", EXIT_NOT_UP)
            launcher.wait(deadline - time.monotonic())
        if not SIGNALLED:
            log.info("graph up", processes=sorted(alive), can_bus=plan.can.reason, viewer=plan.viewer_url)
        if plan.viewer_url and not SIGNALLED:
            log.info("live viewer", url=plan.viewer_url, connect=f"rerun {plan.viewer_url}")
        # The goal goes out at once: the supervisor accepts it before any valid pose and searches for the
        # landmark if the start does not show it (the truth samples from here on include the start pose).
        reply = None if SIGNALLED or not plan.set_goal else _set_goal(node, plan.goal, log)
        if reply is not None:
            tracker.set_goal(reply.pose or plan.goal, time.monotonic_ns())
        end = time.monotonic() + args.duration
        pose_deadline: float | None = time.monotonic() + FIRST_POSE_TIMEOUT_S
        settle_until: float | None = None
        while not SIGNALLED:
            for t in truth.drain():
                tracker.add_truth(t)
            for s in states.drain():
                tracker.add_state(s)
            now = time.monotonic()
            if pose_deadline is not None:
                p: PoseEstimate | None = poses.latest()
                if p is not None:
                    log.info("first pose estimate", valid=p.valid, status=p.status)
                    pose_deadline = None
                elif now > pose_deadline:
                    raise LaunchError(
                        f"no pose estimate at all (valid or not) within {FIRST_POSE_TIMEOUT_S:g} s: "
                        "the camera → vision → pose path is not producing",
                        EXIT_NOT_UP,
                    )
            if tracker.failed_ns is not None:
                stopped_by = "failed"
                log.error(
                    "the landmark could not be brought into view",
                    failure=tracker.failure,
                    never_seen=tracker.never_seen,
                    search_s=tracker.search_s,
                    tried=tracker.tried,
                )
                break
            if tracker.done_ns is not None and settle_until is None:
                settle_until = now + SETTLE_S
                log.info(
                    "supervisor reports the goal neighbourhood",
                    after_s=(tracker.done_ns - (tracker.goal_set_ns or tracker.done_ns)) / 1e9,
                )
            if settle_until is not None and now >= settle_until and not args.keep_running:
                stopped_by = "done"
                break
            if now >= end:
                stopped_by = "duration"
                break
            due = [end] + ([pose_deadline] if pose_deadline is not None else [])
            if settle_until is not None and not args.keep_running:
                due.append(settle_until)
            launcher.wait(min(due) - time.monotonic())
        if not stopped_by:
            stopped_by = f"signal {signal.Signals(SIGNALLED[0]).name}" if SIGNALLED else "signal"
        for t in truth.drain():
            tracker.add_truth(t)
        for s in states.drain():
            tracker.add_state(s)
        end_ns = time.monotonic_ns()
    except LaunchError as e:
        code = e.exit_code
        stopped_by = f"error: {e}"
        log.error("run failed", error=str(e), exit_code=code)
    except KeyboardInterrupt:
        stopped_by = "signal (twice)"
    finally:
        if node is not None:
            node.__exit__(None, None, None)
        exit_codes = launcher.stop_all()
        wakeups.close()
    outcome = tracker.outcome(end_ns or time.monotonic_ns())
    outcome.stopped_by = stopped_by
    outcome.exit_codes = exit_codes
    outcome.failed_process = launcher.failed[0] if launcher.failed else None
    outcome.can_bus = plan.can.reason
    outcome.recording = plan.record
    outcome.viewer_url = plan.viewer_url
    if stopped_by == "failed":
        code = EXIT_SEARCH_FAILED
    elif stopped_by in ("done", "duration"):
        code = EXIT_REACHED if outcome.reached or not plan.set_goal else EXIT_NOT_REACHED
    elif not stopped_by.startswith("error"):
        code = EXIT_REACHED  # stopped by a signal: the operator's decision, not a failure
    return code, outcome


SIGNALLED: list[int] = []
"""Signals received by the launcher (set by the handler, polled by the loops: the handler takes no lock)."""


def _on_signal(signum: int, _frame: Any) -> None:
    if SIGNALLED:
        raise KeyboardInterrupt  # a second signal: stop waiting, go straight to stopping the children
    SIGNALLED.append(signum)


def main(args: argparse.Namespace) -> int:
    """``rhex-servo up``: see the module docstring."""
    configure_logging("up", args.log_level or "info")
    SIGNALLED.clear()
    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    log = StructLogger("rhex.up")
    if not args.duration > 0:
        log.error("bad arguments", error=f"--duration: expected seconds > 0, got {args.duration}")
        return EXIT_CONFIG
    keep = bool(args.run_dir)
    run_dir = Path(args.run_dir).resolve() if args.run_dir else Path(tempfile.mkdtemp(prefix="rhex-up-"))
    run_dir.mkdir(parents=True, exist_ok=True)
    try:
        plan = plan_run(args, run_dir)
    except LaunchError as e:
        log.error("cannot start", error=str(e))
        if not keep:
            shutil.rmtree(run_dir, ignore_errors=True)
        return e.exit_code
    log.info(
        "starting",
        processes=[c.name for c in plan.children],
        bus_namespace=[c.name for c in plan.children if c.in_netns],
        can_bus=plan.can.reason,
        zenoh=f"tcp/127.0.0.1:{plan.port}",
        start=plan.start,
        goal=plan.goal,
        run_dir=str(run_dir),
    )
    code, outcome = run_graph(args, plan, run_dir, log)
    keep = keep or code not in (EXIT_REACHED, EXIT_NOT_REACHED, EXIT_SEARCH_FAILED)
    outcome.logs = str(run_dir) if keep else None
    sys.stdout.write(json.dumps(asdict(outcome), ensure_ascii=False) + "\n")
    sys.stdout.flush()
    if not keep:
        shutil.rmtree(run_dir, ignore_errors=True)
    return code

