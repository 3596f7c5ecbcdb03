"""``rhex-servo up``: start the whole process graph as separate OS processes, supervise it, report the outcome.

One child per box of the architecture (``rhex-servo <name>`` each): router, capture (in simulation the
simulated camera, ``--source sim``, rendering the view from the twin's truth), sim-robot (simulation only),
vision, pose, supervisor, driver, telemetry (with ``--record`` or a live viewer). The launcher

1. builds the run's configuration — embedded defaults ← ``--config`` ← the run's own settings (a free zenoh
   port, the CAN bus, the start pose, the goal) ← ``--set`` — and validates it before anything starts;
2. picks the CAN bus: socketcan ``vcan0`` if present; udp_multicast if this
   process already lives in a private network namespace (a test run); otherwise udp_multicast inside a
   private namespace (``runtime.netns``) that it creates for the two processes on the bus, the driver and
   the simulated motor stack. That pair runs under a small group process (``python -m runtime.launcher
   group``) inside ``unshare --net`` (root) or ``unshare -rn`` (user namespaces), and reaches the zenoh
   router through a Unix socket, which crosses network namespaces; everything else stays on the host's
   loopback, so a live Rerun viewer can connect to telemetry;
3. starts the router, then the rest, waits until every process holds its liveliness token, sets the goal at
   once through the ``control/goal`` queryable (no valid pose is needed: from a start where the landmark is
   not usable the supervisor searches for it), and watches ``sim/truth`` and ``control/state`` until the
   supervisor reports DONE (plus a settling time) or FAILED (its search gave up), ``--duration`` runs out, a
   signal arrives, no pose estimate of any kind arrives within ``FIRST_POSE_TIMEOUT_S`` (the camera path is
   dead), or a child dies — a dying child is reported with the tail of its log and ends the run with exit
   code 1; nothing is ever restarted;
4. stops every child by PID (SIGTERM, then SIGKILL), supervisor first, router last, also on SIGINT, and
   prints the outcome as one JSON object on stdout (:class:`Outcome`).

Exit codes: 0 goal reached (or stopped by SIGINT/SIGTERM), 1 a child died or the launcher failed, 2 bad
arguments or configuration (including a refused goal), 3 the graph did not come up (or no pose estimate at
all), 4 goal not reached within ``--duration``, 5 the landmark could not be brought into view: the
supervisor's search failed (the outcome's ``failure``, ``never_seen``, ``search_s`` and ``tried`` say why).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from runtime import keys, netns
from runtime.config import ConfigError, RobotConfig, load_config
from runtime.logs import StructLogger, configure_logging
from runtime.messages import ControllerState, Goal, GoalReply, PoseEstimate, SimTruth

EXIT_REACHED = 0
EXIT_FAILED = 1
EXIT_CONFIG = 2
EXIT_NOT_UP = 3
EXIT_NOT_REACHED = 4
EXIT_SEARCH_FAILED = 5

STOP_TIMEOUT_S = 5.0
UP_TIMEOUT_S = 60.0
FIRST_POSE_TIMEOUT_S = 30.0
"""Without any PoseEstimate (valid or not) this long after the goal, the camera → vision → pose path is dead."""
SETTLE_S = 1.0
DEFAULT_DURATION_S = 120.0
DEFAULT_GRPC_PORT = 9876
LOG_TAIL_LINES = 15

class LaunchError(RuntimeError):
    """The graph cannot be started as asked; ``exit_code`` says which kind of failure it is."""

    def __init__(self, message: str, exit_code: int = EXIT_FAILED) -> None:
        super().__init__(message)
        self.exit_code = exit_code


# ---------------------------------------------------------------------------------------------------------
# planning (pure)


@dataclass(frozen=True)
class CanPlan:
    """Which CAN bus the run uses and whether the bus pair needs a namespace of its own."""

    interface: str
    channel: str
    port: int
    own_netns: bool
    reason: str

    def overrides(self) -> list[str]:
        return [
            f"driver.can_interface={self.interface}",
            f"driver.can_channel={self.channel}",
            f"driver.can_port={self.port}",
        ]


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def tcp_port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def plan_can_bus(sim: bool) -> CanPlan:
    """The bus of this run (see the module docstring). Without ``--sim`` the configuration's bus is used."""
    if not sim:
        return CanPlan("", "", 0, False, "from the configuration ([driver] can_interface/can_channel)")
    if netns.vcan_available():
        return CanPlan("socketcan", netns.VCAN_NAME, 0, False, f"{netns.VCAN_NAME} is present")
    if netns.in_private_netns():
        return CanPlan(
            "udp_multicast",
            netns.TEST_MULTICAST_GROUP,
            free_udp_port(),
            False,
            "udp_multicast: already inside a private network namespace",
        )
    support = netns.probe_private_netns()
    if not support.available:
        raise LaunchError(
            f"no CAN bus for the simulation: no {netns.VCAN_NAME} (modprobe vcan) and no private network "
            f"namespace: {support.reason}",
            EXIT_CONFIG,
        )
    return CanPlan(
        "udp_multicast",
        netns.TEST_MULTICAST_GROUP,
        netns.DEFAULT_TEST_PORT,
        True,
        f"udp_multicast inside a private network namespace ({' '.join(netns.unshare_prefix())})",
    )


def command_name(module: str) -> str:
    """The ``rhex-servo`` subcommand implemented by ``runtime.commands.<module>``."""
    from runtime.cli import COMMANDS

    for name, (mod, _help) in COMMANDS.items():
        if mod == module:
            return name
    raise LaunchError(f"no rhex-servo command for runtime.commands.{module} (is it registered in runtime/cli.py?)")


@dataclass(frozen=True)
class ChildSpec:
    """One process of the graph: its liveliness name, its argv and whether it runs in the bus namespace."""

    name: str
    argv: tuple[str, ...]
    in_netns: bool = False


@dataclass(frozen=True)
class RunPlan:
    """Everything decided before the first process starts."""

    cfg: RobotConfig
    overrides: tuple[str, ...]
    netns_overrides: tuple[str, ...]
    children: tuple[ChildSpec, ...]
    can: CanPlan
    port: int
    socket_path: str | None
    record: str | None
    viewer_url: str | None
    goal: tuple[float, float, float]
    set_goal: bool
    """Whether up sets the goal: always in simulation; on a robot only when --goal is given."""
    start: tuple[float, float, float] | None


def cli_argv(command: str, *args: str) -> tuple[str, ...]:
    return (sys.executable, "-m", "runtime.cli", command, *args)


def plan_run(args: argparse.Namespace, run_dir: Path) -> RunPlan:
    """Build and validate the run's configuration and child list. Raises LaunchError (config errors: exit 2)."""
    sim = bool(args.sim)
    can = plan_can_bus(sim)
    port = args.port or free_tcp_port()
    socket_path = str(run_dir / "zenoh.sock") if can.own_netns else None
    listen = [f"tcp/127.0.0.1:{port}"] + ([f"unixsock-stream/{socket_path}"] if socket_path else [])
    run_overrides = [
        f"zenoh.connect={json.dumps([f'tcp/127.0.0.1:{port}'])}",
        f"router.listen={json.dumps(listen)}",
        "zenoh.connect_timeout_s=20.0",
    ]
    if sim:
        run_overrides += can.overrides()
    if args.start is not None:
        run_overrides.append(f"sim_robot.start={json.dumps(list(args.start))}")
    if args.goal is not None:
        run_overrides.append(f"supervisor.goal={json.dumps(list(args.goal))}")
    overrides = (*run_overrides, *args.overrides)
    try:
        cfg = load_config(args.config, overrides)
    except ConfigError as e:
        raise LaunchError(str(e), EXIT_CONFIG) from None
    netns_overrides = (f"zenoh.connect={json.dumps([f'unixsock-stream/{socket_path}'])}",) if socket_path else ()

    common: list[str] = []
    if args.config:
        common += ["--config", str(Path(args.config).resolve())]
    for o in overrides:
        common += ["--set", o]
    if args.log_level:
        common += ["--log-level", args.log_level]

    def child(module: str, name: str, *extra: str, in_ns: bool = False) -> ChildSpec:
        ns = [a for o in netns_overrides for a in ("--set", o)] if in_ns else []
        return ChildSpec(name, cli_argv(command_name(module), *extra, *common, *ns), in_ns)

    children = [child("router", "router")]
    if sim:  # the twin on the bus, and the simulated camera rendering the view from its truth
        children.append(child("sim_robot", "sim_robot", in_ns=can.own_netns))
        children.append(child("capture", "capture", "--source", "sim"))
    else:
        children.append(child("capture", "capture"))
    children += [
        child("driver", "driver", in_ns=can.own_netns),
        child("vision", "vision"),
        child("pose", "pose"),
        child("supervisor", "supervisor", "--idle"),
    ]
    record = str(Path(args.record).resolve()) if args.record else None
    viewer_url = None
    if record or not args.headless:
        tel = []
        if record:
            tel += ["--record", record]
        if not args.headless:
            grpc_port = args.grpc_port or (DEFAULT_GRPC_PORT if tcp_port_free(DEFAULT_GRPC_PORT) else free_tcp_port())
            tel += ["--serve", "--grpc-port", str(grpc_port)]
            viewer_url = f"rerun+http://127.0.0.1:{grpc_port}/proxy"
        children.append(child("telemetry", "telemetry", *tel))
    start = tuple(cfg.sim_robot.start) if sim else None
    return RunPlan(
        cfg,
        tuple(overrides),
        netns_overrides,
        tuple(children),
        can,
        port,
        socket_path,
        record,
        viewer_url,
        tuple(cfg.supervisor.goal),  # type: ignore[arg-type]
        sim or args.goal is not None,
        start,  # type: ignore[arg-type]
    )


# ---------------------------------------------------------------------------------------------------------
# the outcome (pure)


def wrap_angle(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


@dataclass
class Outcome:
    """What ``up`` prints. Errors are from the simulated truth (``sim/truth``) against the goal pose.

    ``reached``: the supervisor reported DONE and the true final pose is within ``tolerance_m`` and
    ``tolerance_rad`` of the goal (on a real robot, without truth: the supervisor reported DONE).
    ``duration_s``: from the goal being accepted to DONE (or to the end).
    ``switches``: f̄₂ ↔ f₁ switches of the state machine. ``visibility_lost``: some truth sample had a beacon
    outside the camera's field of view (counted only after the supervisor first saw the landmark in Q, so a
    start outside the view does not count). ``start``: the first true pose (the robot where it was put down),
    also when the run fails. ``search_s``: time the supervisor spent searching or recovering; ``failure``,
    ``never_seen`` (beacons 1–3 never seen) and ``tried`` (the search situations acted on): why a search gave up.
    """

    reached: bool = False
    final_position_error_m: float | None = None
    final_heading_error_rad: float | None = None
    duration_s: float | None = None
    switches: int = 0
    visibility_lost: bool = False
    done: bool = False
    stopped_by: str = ""
    start: list[float] | None = None
    goal: list[float] | None = None
    final_pose: list[float] | None = None
    tolerance_m: float = 0.0
    tolerance_rad: float = 0.0
    path_length_m: float = 0.0
    arc_length_ratio: float | None = None
    visibility_lost_samples: int = 0
    truth_samples: int = 0
    modes: dict[str, float] = field(default_factory=dict)
    emergencies: int = 0
    holds: int = 0
    search_s: float = 0.0
    failure: str | None = None
    never_seen: list[int] = field(default_factory=list)
    tried: list[str] = field(default_factory=list)
    failed_process: str | None = None
    exit_codes: dict[str, int | None] = field(default_factory=dict)
    can_bus: str = ""
    recording: str | None = None
    viewer_url: str | None = None
    logs: str | None = None


class OutcomeTracker:
    """Accumulates truth and controller-state messages into an :class:`Outcome`."""

    def __init__(
        self, goal: Sequence[float], tolerance_m: float, tolerance_rad: float, truth_required: bool = True
    ) -> None:
        self.goal = tuple(float(v) for v in goal)
        self.truth_required = truth_required
        self.tolerance_m = tolerance_m
        self.tolerance_rad = tolerance_rad
        self.first: SimTruth | None = None
        self.last: SimTruth | None = None
        self.path_length_m = 0.0
        self.samples = 0
        self.invisible = 0
        self.switches = 0
        self.mode = ""
        self.mode_since_ns: int | None = None
        self.mode_time: dict[str, float] = {}
        self.emergencies = 0
        self.holds = 0
        self.goal_set_ns: int | None = None
        self.done_ns: int | None = None
        self.failed_ns: int | None = None
        self.in_view = False  # the supervisor has servoed (f1/f2) at least once: visibility counts from then
        self.search_s = 0.0
        self.failure: str | None = None
        self.never_seen: list[int] = [1, 2, 3]
        self.tried: list[str] = []

    def set_goal(self, goal: Sequence[float], now_ns: int) -> None:
        self.goal = tuple(float(v) for v in goal)
        self.goal_set_ns = now_ns

    def add_truth(self, t: SimTruth) -> None:
        if self.last is not None:
            self.path_length_m += math.hypot(t.x_m - self.last.x_m, t.y_m - self.last.y_m)
        if self.first is None:
            self.first = t
        self.last = t
        self.samples += 1
        if self.in_view and not all(t.visible):
            self.invisible += 1

    def add_state(self, s: ControllerState) -> None:
        self.switches = max(self.switches, s.switches)
        after_goal = self.goal_set_ns is not None and s.stamp_ns >= self.goal_set_ns
        if after_goal:
            self.search_s, self.never_seen, self.tried = s.search_s, list(s.never_seen), list(s.tried)
            if s.mode in ("f1", "f2", "track"):
                self.in_view = True
            if s.mode == "failed" and self.failed_ns is None:
                self.failed_ns, self.failure = s.stamp_ns, s.failure or s.reason
        if s.mode != self.mode:
            if self.mode_since_ns is not None and self.mode:
                self.mode_time[self.mode] = self.mode_time.get(self.mode, 0.0) + (s.stamp_ns - self.mode_since_ns) / 1e9
            if s.mode.startswith("emergency") and not self.mode.startswith("emergency"):
                self.emergencies += 1
            if s.mode == "hold" and self.goal_set_ns is not None:
                self.holds += 1
            self.mode, self.mode_since_ns = s.mode, s.stamp_ns
        if (
            s.mode == "done"
            and self.done_ns is None
            and self.goal_set_ns is not None
            and s.stamp_ns >= self.goal_set_ns
        ):
            self.done_ns = s.stamp_ns

    def errors(self) -> tuple[float | None, float | None]:
        if self.last is None:
            return None, None
        gx, gy, gt = self.goal
        return math.hypot(self.last.x_m - gx, self.last.y_m - gy), abs(wrap_angle(self.last.theta_rad - gt))

    def outcome(self, now_ns: int) -> Outcome:
        pos, head = self.errors()
        done = self.done_ns is not None
        end = self.done_ns if done else now_ns
        modes = dict(self.mode_time)
        if self.mode and self.mode_since_ns is not None:
            modes[self.mode] = modes.get(self.mode, 0.0) + max(0.0, (now_ns - self.mode_since_ns) / 1e9)
        ratio = None
        if self.first is not None:
            d0 = math.hypot(self.first.x_m - self.goal[0], self.first.y_m - self.goal[1])
            ratio = self.path_length_m / d0 if d0 > 1e-9 else None
        if self.samples == 0 and not self.truth_required:
            reached = done  # a real robot: no truth to judge by, the supervisor's verdict is all there is
        else:
            reached = bool(
                done and pos is not None and head is not None and pos <= self.tolerance_m and head <= self.tolerance_rad
            )
        return Outcome(
            reached=reached,
            final_position_error_m=None if pos is None else round(pos, 4),
            final_heading_error_rad=None if head is None else round(head, 4),
            duration_s=None if self.goal_set_ns is None else round((end - self.goal_set_ns) / 1e9, 3),
            switches=self.switches,
            visibility_lost=self.invisible > 0,
            done=done,
            start=None if self.first is None else [self.first.x_m, self.first.y_m, self.first.theta_rad],
            goal=list(self.goal),
            final_pose=None if self.last is None else [self.last.x_m, self.last.y_m, self.last.theta_rad],
            tolerance_m=self.tolerance_m,
            tolerance_rad=self.tolerance_rad,
            path_length_m=round(self.path_length_m, 4),
            arc_length_ratio=None if ratio is None else round(ratio, 3),
            visibility_lost_samples=self.invisible,
            truth_samples=self.samples,
            modes={k: round(v, 3) for k, v in modes.items()},
            emergencies=self.emergencies,
            holds=self.holds,
            search_s=round(self.search_s, 3),
            failure=self.failure,
            never_seen=self.never_seen,
            tried=self.tried,
        )


# ---------------------------------------------------------------------------------------------------------
# children


def parent_death_prefix() -> list[str]:
    """``setpriv --pdeathsig TERM --`` (util-linux) if available: the child gets SIGTERM if the launcher dies.

    So even a launcher killed with SIGKILL leaves no process behind. Without setpriv the launcher still stops
    its children on every other way out (exit, error, SIGINT, SIGTERM)."""
    return ["setpriv", "--pdeathsig", "TERM", "--"] if shutil.which("setpriv") else []


class Child:
    """A started child process: its own session (so a terminal's SIGINT reaches only the launcher), log file,
    and SIGTERM when its parent dies (:func:`parent_death_prefix`)."""

    def __init__(self, name: str, argv: Sequence[str], log_path: Path, env: dict[str, str]) -> None:
        self.name = name
        self.argv = list(argv)
        self.log_path = log_path
        with open(log_path, "wb") as log:
            self.proc = subprocess.Popen(
                [*parent_death_prefix(), *self.argv],
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                env=env,
                start_new_session=True,
            )

    @property
    def pid(self) -> int:
        return self.proc.pid

    def poll(self) -> int | None:
        return self.proc.poll()

    def stop(self, timeout_s: float = STOP_TIMEOUT_S) -> int | None:
        """SIGTERM by PID, then SIGKILL after ``timeout_s``; the exit code (negative: killed by a signal)."""
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(self.proc.pid, signal.SIGKILL)
                with contextlib.suppress(subprocess.TimeoutExpired):
                    self.proc.wait(timeout=timeout_s)
        return self.proc.returncode

    def tail(self, lines: int = LOG_TAIL_LINES) -> list[str]:
        return log_tail(self.log_path, lines)


def log_tail(path: Path, lines: int = LOG_TAIL_LINES) -> list[str]:
    """The last ``lines`` lines of a log file (empty if it cannot be read)."""
    try:
        return path.read_text(errors="replace").splitlines()[-lines:]
    except OSError:
        return []


def child_env(extra: dict[str, str] | None = None) -> dict[str, str]:
    """The children's environment: ours, without systemd's notify variables (they are not units)."""
    env = {k: v for k, v in os.environ.items() if k not in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID")}
    env.update({"PYTHONUNBUFFERED": "1", "RUST_LOG": env.get("RUST_LOG", "warn")})
    env.update(extra or {})
    return env


# -- the group of processes on the bus, inside the private network namespace


GROUP_EXIT_FILE = "bus-group-exit.json"


def group_argv(run_dir: Path, specs: Iterable[ChildSpec]) -> list[str]:
    """The argv that starts the bus processes inside a fresh private network namespace."""
    spec_path = run_dir / "bus-group.json"
    spec_path.write_text(
        json.dumps({"run_dir": str(run_dir), "children": [{"name": s.name, "argv": list(s.argv)} for s in specs]})
    )
    return netns.private_netns_argv([sys.executable, "-m", "runtime.launcher", "group", str(spec_path)])


def group_main(spec_path: str) -> int:
    """Inside the namespace: start the bus processes, stop all when one exits or on SIGTERM/SIGINT.

    Writes ``bus-group-exit.json`` ({"name", "exit_code"} of the first child that exited by itself) for the
    launcher; exits 0 when stopped by a signal, 1 when a child exited first.
    """
    configure_logging("bus-group")
    log = StructLogger("rhex.bus-group")
    spec = json.loads(Path(spec_path).read_text())
    run_dir = Path(spec["run_dir"])
    stop = {"signal": None}

    def on_signal(signum: int, _frame: Any) -> None:
        stop["signal"] = signum

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    if not netns.in_private_netns():
        log.error("not inside a private network namespace", interfaces=netns.interface_names())
        return EXIT_FAILED
    children = [Child(c["name"], c["argv"], run_dir / f"{c['name']}.log", child_env()) for c in spec["children"]]
    log.info("started", children={c.name: c.pid for c in children}, interfaces=netns.interface_names())
    first: Child | None = None
    while stop["signal"] is None and first is None:
        for c in children:
            if c.poll() is not None:
                first = c
                break
        time.sleep(0.02)
    if first is not None:
        code = first.poll()
        (run_dir / GROUP_EXIT_FILE).write_text(json.dumps({"name": first.name, "exit_code": code}))
        log.error("child exited", name=first.name, exit_code=code)
    for c in reversed(children):  # the driver before the twin, so its STOP (SHUTDOWN) still has a listener
        c.stop()
    log.info("stopped", exit_codes={c.name: c.poll() for c in children})
    return EXIT_FAILED if first is not None else EXIT_REACHED


# ---------------------------------------------------------------------------------------------------------
# the launcher


class Launcher:
    """Starts, watches and stops the children of one run (see the module docstring)."""

    STOP_ORDER = ("supervisor", "bus-group", "driver", "sim_robot", "capture", "vision", "pose", "telemetry", "router")

    def __init__(self, plan: RunPlan, run_dir: Path, log: StructLogger) -> None:
        self.plan = plan
        self.run_dir = run_dir
        self.log = log
        self.children: dict[str, Child] = {}
        self.expected = [c.name for c in plan.children]
        self.failed: tuple[str, int | None] | None = None

    # -- starting

    def start(self, spec_names: Iterable[str]) -> None:
        names = set(spec_names)
        specs = [c for c in self.plan.children if c.name in names]
        host = [c for c in specs if not c.in_netns]
        bus = [c for c in specs if c.in_netns]
        for c in host:
            self.children[c.name] = Child(c.name, c.argv, self.run_dir / f"{c.name}.log", child_env())
            self.log.info("started", name=c.name, child_pid=self.children[c.name].pid)
        if bus:
            argv = group_argv(self.run_dir, bus)
            env = child_env(netns.private_netns_env())
            self.children["bus-group"] = Child("bus-group", argv, self.run_dir / "bus-group.log", env)
            self.log.info(
                "started",
                name="bus-group",
                child_pid=self.children["bus-group"].pid,
                members=[c.name for c in bus],
                namespace=" ".join(netns.unshare_prefix()),
            )

    def wait_router(self, timeout_s: float) -> None:
        """Until the router accepts TCP connections on its port (or exits, or the timeout, or a signal)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not SIGNALLED:
            self.check()
            with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
                s.settimeout(0.2)
                if s.connect_ex(("127.0.0.1", self.plan.port)) == 0:
                    return
            time.sleep(0.05)
        if SIGNALLED:
            return
        raise LaunchError(
            f"the router did not listen on 127.0.0.1:{self.plan.port} within {timeout_s:g} s", EXIT_NOT_UP
        )

    # -- watching

    def check(self) -> None:
        """Raise LaunchError naming the first child that has exited (with the tail of its log)."""
        for name, c in self.children.items():
            code = c.poll()
            if code is None:
                continue
            who, tail = name, c.tail()
            if name == "bus-group":
                with contextlib.suppress(OSError, ValueError):
                    info = json.loads((self.run_dir / GROUP_EXIT_FILE).read_text())
                    who, code = info["name"], info["exit_code"]
                    tail = log_tail(self.run_dir / f"{who}.log")
            self.failed = (who, code)
            self.log.error("child exited", name=who, exit_code=code, log=str(self.run_dir / f"{who}.log"), tail=tail)
            raise LaunchError(f"{who} exited with code {code} (log: {self.run_dir / f'{who}.log'})", EXIT_FAILED)

    # -- stopping

    def stop_all(self) -> dict[str, int | None]:
        order = sorted(
            self.children, key=lambda n: self.STOP_ORDER.index(n) if n in self.STOP_ORDER else len(self.STOP_ORDER)
        )
        codes: dict[str, int | None] = {}
        for name in order:
            codes[name] = self.children[name].stop()
        self.log.info("stopped", exit_codes=codes)
        return codes


def _set_goal(node: Any, goal: Sequence[float], log: StructLogger, timeout_s: float = 10.0) -> GoalReply | None:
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

    launcher = Launcher(plan, run_dir, log)
    tracker = OutcomeTracker(plan.goal, args.tolerance_m, args.tolerance_rad, truth_required=bool(args.sim))
    code = EXIT_FAILED
    stopped_by = ""
    end_ns: int | None = None
    node: Node | None = None
    try:
        launcher.start(["router"])
        launcher.wait_router(20.0)
        node = Node("up", plan.cfg, liveliness=False, health=False, handle_signals=False)
        node.__enter__()
        alive: set[str] = set()
        node.watch_alive(lambda p, a: alive.add(p) if a else alive.discard(p))
        truth = node.subscribe(keys.SIM_TRUTH, delivery="fifo", capacity=4096, max_age_s=None)
        states = node.subscribe(keys.CONTROL_STATE, delivery="fifo", capacity=1024, max_age_s=None)
        poses = node.subscribe(keys.POSE, max_age_s=None)
        launcher.start(n for n in launcher.expected if n != "router")
        deadline = time.monotonic() + UP_TIMEOUT_S
        wanted = set(launcher.expected)
        while not SIGNALLED and not wanted <= alive:
            launcher.check()
            if time.monotonic() > deadline:
                raise LaunchError(f"not up within {UP_TIMEOUT_S:g} s: missing {sorted(wanted - alive)}", EXIT_NOT_UP)
            node.wait(0.05)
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
            launcher.check()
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
                    "supervisor reports the goal neighbourhood", after_s=(tracker.done_ns - tracker.goal_set_ns) / 1e9
                )
            if settle_until is not None and now >= settle_until and not args.keep_running:
                stopped_by = "done"
                break
            if now >= end:
                stopped_by = "duration"
                break
            node.wait(0.05)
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


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "group":
        sys.exit(group_main(sys.argv[2]))
    sys.stderr.write("usage: python -m runtime.launcher group SPEC.json (started by `rhex-servo up`)\n")
    sys.exit(EXIT_CONFIG)
