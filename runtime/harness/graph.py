"""The simulated process graph as separate OS processes, for fault-injection tests and the safety bench.

:class:`Graph` starts a zenoh router on a free ``tcp/127.0.0.1`` port (multicast scouting off) and the closed
loop — sim-robot, capture (``--source sim``), vision, pose, supervisor (adopting ``[supervisor] goal`` at start,
so a restarted supervisor resumes the run by itself), driver — each as its own ``rhex-servo <name>`` process
with its own ``NOTIFY_SOCKET`` (readiness is its ``READY=1``, never a sleep). A test can then

* ``kill`` (SIGKILL), ``pause`` (SIGSTOP), ``resume`` (SIGCONT), ``restart`` any process by PID, restart the
  router on its port, and ``set_goal`` through the supervisor's ``control/goal`` queryable;
* read ``sim/truth``, ``drive/status``, ``drive/command``, ``control/state`` and ``pose/estimate`` through an
  independent raw zenoh session (:class:`Recorder`: every message with its arrival time), and every CAN frame
  through a sniffer on the same bus (:class:`~runtime.harness.can_sniffer.BusSniffer`);
* inject faults that no signal can produce, through a thin wrapper around the real process
  (``python -m runtime.harness.graph inject FAULT -- <rhex-servo command ...>``): SIGUSR1 switches the fault on,
  SIGUSR2 off. Faults: ``enobufs`` — every CAN send of the process fails with ENOBUFS
  (:class:`~drivers.can_bus.CanTxBufferFullError`, what python-can raises on a full socketcan transmit queue);
  ``mute-status`` — the motor-stack twin stops transmitting MOTOR_STATUS (its heartbeat) but still obeys
  frames; ``occlude`` — the simulated camera paints an occluder over the chosen beacons (``--beacons 1,2,3``)
  in every rendered frame, as a person standing in front of them would. The wrapper replaces only
  ``runtime.processes.wiring.open_can_link`` / ``renderer_factory``; everything else is the shipped process.

CAN: ``netns.can_test_bus_config`` (vcan0, else udp_multicast inside the private namespace the test session
runs in, tests/conftest.py). Every process started here is stopped by its PID in :meth:`Graph.close` (a
paused one is continued first), also when the test fails; every wait is bounded.

Used by tests/integration/test_safety_chain.py, tests/integration/test_two_hosts.py and bench/safety.py.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import errno
import json
import math
import os
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from drivers import gait_protocol as gp
from drivers.can_bus import CanBusConfig, ReceivedFrame
from runtime import keys
from runtime.harness.can_sniffer import BusSniffer
from runtime.harness.children import Child, HarnessError, free_port, hermetic_config_text, start_process
from runtime.launch import table
from runtime.messages import (
    ControllerState,
    DriverStatus,
    Goal,
    GoalReply,
    MessageError,
    SimTruth,
    decode,
    encode,
)
from runtime.pubsub import wait_matched

ROBOT = "test"
START = (0.0, -2.8, 0.0)
GOAL = (0.0, -1.6, 0.0)
FAR_GOAL = (0.0, -2.6, 0.0)
""":meth:`Graph.keep_walking` sends the robot back and forth between GOAL and FAR_GOAL (backwards, facing the
landmark), so trials never run out of scene."""

_SIM_GRAPH = [e for e in table.entries(sim=True, telemetry=False) if e.name != "router"]  # the router: its own
PROCESSES = tuple(e.name for e in _SIM_GRAPH)
COMMANDS: dict[str, tuple[str, ...]] = {e.name: (e.command, *e.sim_args) for e in _SIM_GRAPH}
"""Each process's ``rhex-servo`` command line, from the launcher's process table (``--idle``: :class:`GraphSpec`)."""
FAULTS = ("enobufs", "mute-status", "occlude")
FAULT_ON, FAULT_OFF = signal.SIGUSR1, signal.SIGUSR2
READY_TIMEOUT_S = 60.0

STILL_MPS = 0.01
STILL_RADPS = 0.01
"""The body stands still when its true gait speeds are below these (the gait response decays exponentially,
τ = 0.15 s; from 0.3 m/s it takes ~0.5 s to fall below 0.01 m/s)."""


class GraphError(HarnessError):
    """A bounded wait ran out or a process misbehaved in the graph (an AssertionError, so pytest reports a
    failure)."""


def decoded(f: ReceivedFrame, arbitration_id: int) -> gp.Frame | None:
    """The frame decoded if it is a valid frame with this id, else None (error frames, other ids, bad data)."""
    if f.is_error_frame or f.arbitration_id != arbitration_id:
        return None
    try:
        return gp.decode(f.arbitration_id, f.data)
    except gp.ProtocolError:
        return None


def is_stop(reason: gp.StopReason | None = None) -> Callable[[ReceivedFrame], bool]:
    """Predicate: a valid STOP frame (with this reason, if given)."""

    def pred(f: ReceivedFrame) -> bool:
        frame = decoded(f, gp.STOP_ID)
        return isinstance(frame, gp.StopFrame) and (reason is None or frame.reason is reason)

    return pred


def is_gait_cmd(f: ReceivedFrame) -> bool:
    return not f.is_error_frame and f.arbitration_id == gp.GAIT_CMD_ID


def is_walk_cmd(f: ReceivedFrame) -> bool:
    """A GAIT_CMD asking the motor stack to walk (forward or turning)."""
    if not is_gait_cmd(f):
        return False
    frame = gp.decode(f.arbitration_id, f.data)
    return isinstance(frame, gp.GaitCommandFrame) and frame.mode is gp.GaitMode.WALK


def motor_state(f: ReceivedFrame) -> gp.MotorState | None:
    """The motor stack's state in a MOTOR_STATUS frame, else None."""
    frame = decoded(f, gp.MOTOR_STATUS_ID)
    return frame.state if isinstance(frame, gp.MotorStatusFrame) else None


def from_driver(f: ReceivedFrame) -> bool:
    return not f.is_error_frame and f.arbitration_id in (gp.STOP_ID, gp.GAIT_CMD_ID, gp.DRIVER_HEARTBEAT_ID)


def still(t: SimTruth) -> bool:
    return abs(t.forward_mps) < STILL_MPS and abs(t.turn_radps) < STILL_RADPS


def walking(t: SimTruth, min_mps: float = 0.05) -> bool:
    return abs(t.forward_mps) > min_mps or abs(t.turn_radps) > 0.1


def distance(t: SimTruth, goal: Sequence[float] = GOAL) -> float:
    return math.hypot(t.x_m - goal[0], t.y_m - goal[1])


# ------------------------------------------------------------------------------------------------ processes


# ------------------------------------------------------------------------------------------------ observer


def observer_config(endpoints: Sequence[str], connect_timeout_ms: int = 10000) -> Any:
    """A raw zenoh client configuration (multicast off, reconnecting after a router restart): an observer
    independent of the runtime's own session code."""
    import zenoh

    c = zenoh.Config()
    for k, v in {
        "mode": "client",
        "connect/endpoints": list(endpoints),
        "scouting/multicast/enabled": False,
        "connect/timeout_ms": connect_timeout_ms,
        "connect/exit_on_failure": False,
        "connect/retry": {"period_init_ms": 50, "period_max_ms": 250, "period_increase_factor": 2},
        "transport/link/tx/lease": 1000,
    }.items():
        c.insert_json5(k, json.dumps(v))
    return c


class Recorder:
    """Every message on one key, decoded by an independent zenoh session, with its ``time.monotonic()`` arrival."""

    def __init__(
        self,
        session: Any,
        stream: keys.Stream[Any],
        robot_id: str = ROBOT,
        maxlen: int = 50_000,
        process: str | None = None,
    ) -> None:
        """``process`` picks one process's key of a per-process stream (``health/{process}``)."""
        self.type = stream.message
        self.items: deque[tuple[float, Any]] = deque(maxlen=maxlen)
        self.rejected: list[MessageError] = []
        self._cond = threading.Condition()
        self._sub = session.declare_subscriber(stream.key(robot_id, process), self._on)

    def _on(self, sample: Any) -> None:
        now = time.monotonic()
        try:
            msg = decode(sample.payload.to_bytes(), self.type)
        except MessageError as e:
            with self._cond:
                self.rejected.append(e)
            return
        with self._cond:
            self.items.append((now, msg))
            self._cond.notify_all()

    def since(self, t: float = -math.inf) -> list[Any]:
        with self._cond:
            return [m for a, m in self.items if a > t]

    def timed(self, t: float = -math.inf) -> list[tuple[float, Any]]:
        with self._cond:
            return [(a, m) for a, m in self.items if a > t]

    def latest(self) -> Any | None:
        with self._cond:
            return self.items[-1][1] if self.items else None

    def wait_for(
        self, predicate: Callable[[Any], bool], timeout_s: float, after: float = -math.inf, what: str = "a message"
    ) -> tuple[float, Any]:
        """The first message arriving after ``after`` that satisfies ``predicate``; GraphError after the timeout."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                for arrival, msg in self.items:
                    if arrival > after and predicate(msg):
                        return arrival, msg
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    last = self.items[-1][1] if self.items else None
                    raise GraphError(f"timed out after {timeout_s} s waiting for {what}; last: {last}")
                self._cond.wait(min(remaining, 0.2))

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self._sub.undeclare()


# ------------------------------------------------------------------------------------------------ graph


@dataclasses.dataclass
class GraphSpec:
    """What to start. ``inject`` maps a process to a fault of :data:`FAULTS` (its wrapper, off until SIGUSR1)."""

    workdir: Path
    can: CanBusConfig
    start: tuple[float, float, float] = START
    goal: tuple[float, float, float] = GOAL
    robot_id: str = ROBOT
    extra_config: str = ""
    """Further TOML sections (not [driver], [sim_robot] or [supervisor]: use ``overrides`` for those)."""
    overrides: tuple[str, ...] = ()
    """``section.field=value`` settings given with --set to every process of the graph (and the router)."""
    inject: dict[str, str] = dataclasses.field(default_factory=dict)
    inject_args: dict[str, tuple[str, ...]] = dataclasses.field(default_factory=dict)
    sniff: bool = True
    supervisor_idle: bool = False
    """Start the supervisor with ``--idle`` (no goal until ``control/goal`` sets one), not on ``[supervisor] goal``."""
    prefix: tuple[str, ...] = ()
    """argv prefix of every child, e.g. ``("nsenter", "--net=/proc/PID/ns/net", "--")`` for another namespace."""
    router_overrides: tuple[str, ...] = ()
    """--set settings of the router only (extra listen endpoints, TLS to another router)."""
    observer_endpoints: tuple[str, ...] = ()
    """Where the test's observer session connects (default: the router's tcp/127.0.0.1 port)."""


def graph_config_text(spec: GraphSpec, port: int) -> str:
    """robot.toml of the graph: the hermetic test network, the test CAN bus, the start pose and the goal (the rest
    is the embedded defaults, as for ``rhex-servo up --sim``)."""
    bus_port = spec.can.options.get("port", 43113)
    extra = f"""
[driver]
can_interface = "{spec.can.interface}"
can_channel = "{spec.can.channel}"
can_port = {bus_port}

[sim_robot]
start = [{spec.start[0]}, {spec.start[1]}, {spec.start[2]}]

[supervisor]
goal = [{spec.goal[0]}, {spec.goal[1]}, {spec.goal[2]}]
{spec.extra_config}
"""
    return hermetic_config_text(port, spec.robot_id, extra)


class Graph:
    """The running graph (see the module docstring). Use as a context manager, or call :meth:`close`."""

    def __init__(self, spec: GraphSpec) -> None:
        self.spec = spec
        self.workdir = spec.workdir
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.port = free_port()
        self.config_path = self.workdir / "robot.toml"
        self.config_path.write_text(graph_config_text(spec, self.port))
        self.procs: dict[str, Child] = {}
        self.started: list[Child] = []
        self.paused: set[str] = set()
        self.router: Child | None = None
        self.session: Any = None
        self.sniffer: BusSniffer | None = None
        self.truth: Recorder
        self.status: Recorder
        self.commands: Recorder
        self.state: Recorder
        self.poses: Recorder
        self._recorders: list[Recorder] = []

    # -- starting and stopping

    def argv(self, name: str, *extra: str) -> tuple[list[str], str]:
        """(args, module) that start process ``name`` (through its fault wrapper if one is configured)."""
        args = [*COMMANDS[name], *extra, "--config", str(self.config_path), *self._sets()]
        fault = self.spec.inject.get(name)
        if fault is None:
            return args, "runtime.cli"
        return ["inject", fault, *self.spec.inject_args.get(name, ()), "--", *args], "runtime.harness.graph"

    def _sets(self) -> list[str]:
        return [a for o in self.spec.overrides for a in ("--set", o)]

    def _launch(self, name: str, *extra: str) -> Child:
        if name == "supervisor" and self.spec.supervisor_idle and "--idle" not in extra:
            extra = ("--idle", *extra)
        args, module = self.argv(name, *extra)
        child = start_process(name, args, self.workdir, module=module, prefix=self.spec.prefix)
        self.started.append(child)
        self.procs[name] = child
        return child

    def _wait_ready(self, child: Child, timeout_s: float = READY_TIMEOUT_S) -> None:
        try:
            child.notify.wait_for("READY=1", timeout_s)
        except TimeoutError:
            rc, err = child.proc.poll(), child.stderr()[-3000:]
            raise GraphError(f"{child.name} not ready within {timeout_s} s (exit code {rc}):\n{err}") from None

    def start_router(self) -> Child:
        sets = [*self._sets(), *(a for o in self.spec.router_overrides for a in ("--set", o))]
        args = ["router", "--config", str(self.config_path), *sets]
        self.router = start_process("router", args, self.workdir, prefix=self.spec.prefix)
        self.started.append(self.router)
        self._wait_ready(self.router, 20.0)
        return self.router

    def restart_router(self, down_s: float = 0.0, while_down: Callable[[], None] | None = None) -> float:
        """SIGKILL the router, wait ``down_s`` (running ``while_down`` first, if given), start a new one on the
        same port and wait for its READY=1; returns the monotonic time of the kill."""
        assert self.router is not None
        t_kill = time.monotonic()
        self.router.kill()
        if while_down is not None:
            while_down()
        time.sleep(max(0.0, t_kill + down_s - time.monotonic()))
        self.start_router()
        return t_kill

    def start(self, names: Sequence[str] = PROCESSES) -> Graph:
        """Router, observer, sniffer, then every process of ``names`` at once; waits for each READY=1."""
        try:
            if self.router is None:
                self.start_router()
            if self.session is None:
                self._open_observer()
            if self.spec.sniff and self.sniffer is None:
                self.sniffer = BusSniffer(self.spec.can)
            children = [self._launch(n) for n in names]
            for c in children:
                self._wait_ready(c)
        except BaseException:
            self.close()
            raise
        return self

    def _open_observer(self) -> None:
        import zenoh

        endpoints = self.spec.observer_endpoints or (f"tcp/127.0.0.1:{self.port}",)
        self.session = zenoh.open(observer_config(endpoints))
        self.truth = self._recorder(keys.SIM_TRUTH)
        self.status = self._recorder(keys.DRIVER_STATUS)
        self.commands = self._recorder(keys.GAIT_COMMAND)
        self.state = self._recorder(keys.CONTROL_STATE)
        self.poses = self._recorder(keys.POSE)

    def _recorder(self, stream: keys.Stream[Any]) -> Recorder:
        r = Recorder(self.session, stream, self.spec.robot_id)
        self._recorders.append(r)
        return r

    def pid(self, name: str) -> int:
        return self.procs[name].pid

    def kill(self, name: str) -> float:
        """SIGKILL ``name`` by PID and reap it; returns the monotonic time of the kill."""
        child = self.procs[name]
        self.paused.discard(name)
        t = time.monotonic()
        child.kill()
        return t

    def pause(self, name: str) -> float:
        """SIGSTOP (the process hangs, holding its sockets and liveliness); returns the time."""
        self.paused.add(name)
        t = time.monotonic()
        self.procs[name].signal(signal.SIGSTOP)
        return t

    def resume(self, name: str) -> float:
        """SIGCONT a paused process; returns the time."""
        t = time.monotonic()
        self.procs[name].signal(signal.SIGCONT)
        self.paused.discard(name)
        return t

    def fault(self, name: str, on: bool) -> float:
        """Switch the injected fault of ``name`` on (SIGUSR1) or off (SIGUSR2); returns the time."""
        if name not in self.spec.inject:
            raise GraphError(f"{name} runs without a fault wrapper (GraphSpec.inject)")
        t = time.monotonic()
        self.procs[name].signal(FAULT_ON if on else FAULT_OFF)
        return t

    def restart(self, name: str, *extra: str) -> float:
        """Kill ``name`` if it still runs, start it again and wait for READY=1; returns when it is ready."""
        old = self.procs.get(name)
        if old is not None and old.proc.poll() is None:
            if name in self.paused:
                self.resume(name)
            old.kill()
        child = self._launch(name, *extra)
        self._wait_ready(child)
        return time.monotonic()

    def terminate(self, name: str, timeout_s: float = 10.0) -> int | None:
        """SIGTERM by PID (SIGKILL after ``timeout_s``); the exit code."""
        if name in self.paused:
            self.resume(name)
        return self.procs[name].stop(timeout_s)

    def alive(self, name: str) -> bool:
        return self.procs[name].proc.poll() is None

    def exited(self) -> dict[str, int | None]:
        """Processes of the graph that exited unexpectedly (not killed by a test): name → exit code."""
        return {n: c.proc.poll() for n, c in self.procs.items() if c.proc.poll() is not None}

    def close(self) -> None:
        """Stop every process started (by PID: SIGCONT if paused, SIGTERM, SIGKILL after 5 s), router last."""
        for name in list(self.paused):
            with contextlib.suppress(Exception):
                self.procs[name].signal(signal.SIGCONT)
        self.paused.clear()
        for c in sorted(self.started, key=lambda c: table.stop_rank(c.name)):
            with contextlib.suppress(Exception):
                c.stop(timeout_s=5.0)
            with contextlib.suppress(Exception):
                c.notify.close()
        for r in self._recorders:
            r.close()
        if self.session is not None:
            with contextlib.suppress(Exception):
                self.session.close()
            self.session = None
        if self.sniffer is not None:
            self.sniffer.close()
            self.sniffer = None

    def __enter__(self) -> Graph:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- goals and waiting

    def set_goal(self, pose: tuple[float, float, float], timeout_s: float = 5.0) -> GoalReply:
        """Query ``control/goal`` with a pose goal (as ``rhex-servo goal`` does); the supervisor's reply."""
        now = time.monotonic_ns()
        request = Goal(source="goal", epoch_ns=now, seq=1, stamp_ns=now, kind="pose", pose=pose)
        key = keys.GOAL.key(self.spec.robot_id)
        deadline = time.monotonic() + timeout_s
        querier = self.session.declare_querier(key)  # only to learn when the supervisor's queryable is known
        try:
            while (remaining := deadline - time.monotonic()) > 0:
                try:
                    wait_matched(querier, remaining, "the supervisor's goal queryable")
                except TimeoutError:
                    break
                for reply in self.session.get(key, payload=encode(request), timeout=min(2.0, max(remaining, 0.1))):
                    if reply.ok is not None:
                        out = decode(reply.ok.payload.to_bytes(), GoalReply)
                        assert isinstance(out, GoalReply)
                        return out
                # Known but no reply: the supervisor went away (a restart under test) between the match and the
                # query; ask again, once its queryable is matched again, while time is left.
                time.sleep(0.1)
        finally:
            querier.undeclare()
        raise GraphError(f"no GoalReply from the supervisor within {timeout_s} s")

    def keep_walking(
        self,
        timeout_s: float = 60.0,
        min_distance_m: float = 0.4,
        min_speed_mps: float | None = None,
        steady_s: float = 0.0,
    ) -> SimTruth:
        """Until the robot walks under control (mode f1/f2, driver active) at least ``min_distance_m`` from its
        goal (and, if given, at a forward speed of at least ``min_speed_mps``, held within ±0.02 m/s for the
        last ``steady_s``: a settled gait, not one still accelerating); when it is done or closer, the goal is
        moved to the other end of the scene (:data:`GOAL` ↔ :data:`FAR_GOAL`), so a long series of trials
        always finds the robot walking. Returns the truth then."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            s: ControllerState | None = self.state.latest()
            t: SimTruth | None = self.truth.latest()
            d: DriverStatus | None = self.status.latest()
            if s is None or t is None or d is None:
                time.sleep(0.05)
                continue
            goal = s.goal or self.spec.goal
            if s.mode in ("done", "idle") or (s.mode in ("f1", "f2", "track") and distance(t, goal) < min_distance_m):
                other = FAR_GOAL if goal[1] > -2.1 else GOAL
                reply = self.set_goal(other)
                if not reply.accepted:
                    raise GraphError(f"goal {other} refused: {reply.reason}")

                def adopted(m: ControllerState, g: tuple[float, float, float] = other) -> bool:
                    return m.goal is not None and tuple(m.goal) == g

                self.state.wait_for(adopted, 3.0, what=f"the supervisor adopting the goal {other}")
                continue
            fast = min_speed_mps is None or abs(t.forward_mps) >= min_speed_mps
            if fast and steady_s > 0:
                recent = [abs(m.forward_mps) for m in self.truth.since(time.monotonic() - steady_s)]
                fast = len(recent) >= 3 and max(recent) - min(recent) < 0.02
            if s.mode in ("f1", "f2", "track") and d.state == "active" and walking(t) and fast:
                return t
            time.sleep(0.02)
        raise GraphError(
            f"the robot is not walking under control within {timeout_s} s: state {self.state.latest()}, "
            f"driver {self.status.latest()}, truth {self.truth.latest()}\n{self.describe()}"
        )

    def wait_walking(self, timeout_s: float, after: float = -math.inf) -> tuple[float, SimTruth]:
        return self.truth.wait_for(walking, timeout_s, after, "the robot walking (sim/truth)")

    def wait_still(self, timeout_s: float, after: float = -math.inf) -> tuple[float, SimTruth]:
        return self.truth.wait_for(still, timeout_s, after, "the robot standing still (sim/truth)")

    def wait_mode(self, modes: Sequence[str], timeout_s: float, after: float = -math.inf) -> tuple[float, Any]:
        return self.state.wait_for(lambda s: s.mode in modes, timeout_s, after, f"control/state mode in {modes}")

    def wait_bus(
        self, predicate: Callable[[ReceivedFrame], bool], timeout_s: float, start: int = 0, what: str = "a frame"
    ) -> ReceivedFrame:
        assert self.sniffer is not None
        f = self.sniffer.wait_for(predicate, timeout_s, start=start)
        if f is None:
            raise GraphError(f"no {what} on the CAN bus within {timeout_s} s")
        return f

    def bus_mark(self) -> int:
        assert self.sniffer is not None
        return self.sniffer.count()

    def bus_frames(self, start: int = 0) -> list[ReceivedFrame]:
        assert self.sniffer is not None
        return self.sniffer.snapshot(start)

    def bus_frames_since(self, t: float) -> list[ReceivedFrame]:
        """The frames that arrived after monotonic time ``t``."""
        assert self.sniffer is not None
        return [f for f in self.sniffer.snapshot() if f.received_s > t]

    def describe(self) -> str:
        """The tail of every process's log (for failure messages)."""
        parts = []
        for c in self.started[-12:]:
            tail = "\n".join(c.stderr().splitlines()[-8:])
            parts.append(f"--- {c.name} (pid {c.pid}, exit {c.proc.poll()}):\n{tail}")
        return "\n".join(parts)


# ------------------------------------------------------------------------------------------------ fault wrapper


class _Switch:
    """The injected fault's state, flipped by SIGUSR1/SIGUSR2 (a plain attribute: no lock in a signal handler)."""

    on = False
    changes = 0


def _install_switch(fault: str) -> None:
    def flip(signum: int, _frame: Any) -> None:
        _Switch.on = signum == FAULT_ON
        _Switch.changes += 1
        sys.stderr.write(json.dumps({"event": "fault injected" if _Switch.on else "fault cleared", "fault": fault,
                                     "mono_s": time.monotonic()}) + "\n")

    signal.signal(FAULT_ON, flip)
    signal.signal(FAULT_OFF, flip)


def _wrap_can(fault: str) -> None:
    from drivers.can_bus import CanLink, CanTxBufferFullError
    from runtime.processes import wiring

    original = wiring.open_can_link

    class FaultyLink(CanLink):
        """The real link; while the switch is on, sends fail with ENOBUFS or MOTOR_STATUS is not sent."""

        def send(self, arbitration_id: int, data: bytes, timeout_s: float | None = None) -> None:
            if _Switch.on:
                if fault == "enobufs":
                    raise CanTxBufferFullError(
                        f"{self.description}: send {arbitration_id:#05x}: [Errno {errno.ENOBUFS}] "
                        "No buffer space available (injected)",
                        errno.ENOBUFS,
                    )
                if fault == "mute-status" and arbitration_id == gp.MOTOR_STATUS_ID:
                    return
            super().send(arbitration_id, data, timeout_s)

    def open_faulty(cfg: Any, log: Any) -> CanLink:
        link = original(cfg, log)
        return FaultyLink(link.bus, link.description)

    wiring.open_can_link = open_faulty


def _wrap_renderer(beacons: tuple[int, ...]) -> None:
    import cv2
    import numpy as np

    from runtime.processes import wiring

    original = wiring.renderer_factory
    kernel = np.ones((9, 9), np.uint8)
    occluder_bgr = np.array([96, 96, 96], np.uint8)  # a grey coat: no beacon colour

    class OccludedRenderer:
        """The real renderer; while the switch is on, the chosen beacons' pixels (grown by 4 px) are covered."""

        def __init__(self, inner: Any) -> None:
            self.inner = inner
            self.camera = inner.camera

        def render(self, q: Any, disturbance: Any = None, seed: int = 0) -> Any:
            out = self.inner.render(q, disturbance, seed=seed)
            if not _Switch.on:
                return out
            mask = cv2.dilate(np.isin(out.labels, beacons).astype(np.uint8), kernel) > 0
            image = out.image.copy()
            image[mask] = occluder_bgr
            return dataclasses.replace(out, image=image)

    def factory(cfg: Any) -> Callable[[], Any]:
        build = original(cfg)
        return lambda: OccludedRenderer(build())

    wiring.renderer_factory = factory


def inject_main(argv: Sequence[str]) -> int:
    """``inject FAULT [--beacons 1,2,3] -- COMMAND ARGS...``: run ``rhex-servo COMMAND`` with the fault wrapper."""
    parser = argparse.ArgumentParser(prog="python -m runtime.harness.graph inject")
    parser.add_argument("fault", choices=FAULTS)
    parser.add_argument("--beacons", default="1,2,3", help="occlude: beacons to cover (1-based)")
    parser.add_argument("command", nargs=argparse.REMAINDER)
    args = parser.parse_args(argv)
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command:
        parser.error("give the rhex-servo command after --")
    _install_switch(args.fault)
    if args.fault == "occlude":
        _wrap_renderer(tuple(int(b) for b in args.beacons.split(",")))
    else:
        _wrap_can(args.fault)
    from runtime.cli import main as cli_main

    return cli_main(command)


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if args[:1] != ["inject"]:
        sys.stderr.write("usage: python -m runtime.harness.graph inject FAULT [--beacons 1,2,3] -- COMMAND ARGS...\n")
        return 2
    return inject_main(args[1:])


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main())
