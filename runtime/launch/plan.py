"""Everything decided before the first process of a run starts: configuration, CAN bus, ports, argvs.

Pure apart from picking free ports and probing for vcan0 / network namespaces. The configuration is the
embedded defaults ← ``--config`` ← the run's own settings (a free zenoh port, the CAN bus, the start pose, the
goal) ← ``--set``, validated before anything starts. The CAN bus: socketcan ``vcan0`` if present;
udp_multicast if this process already lives in a private network namespace (a test run); otherwise
udp_multicast inside a private namespace (``runtime.netns``) made for the processes on the bus
(:data:`~runtime.launch.table.PROCESS_TABLE`'s ``on_bus``), which reach the router through a Unix socket.
"""

from __future__ import annotations

import argparse
import json
import socket
import sys
from dataclasses import dataclass
from pathlib import Path

from runtime import netns
from runtime.config import ConfigError, RobotConfig, load_config
from runtime.launch import table

# exit codes of ``rhex-servo up`` (runtime.launcher's docstring says when each is given)
EXIT_REACHED = 0
EXIT_FAILED = 1
EXIT_CONFIG = 2
EXIT_NOT_UP = 3
EXIT_NOT_REACHED = 4
EXIT_SEARCH_FAILED = 5

DEFAULT_DURATION_S = 120.0
DEFAULT_GRPC_PORT = 9876


class LaunchError(RuntimeError):
    """The graph cannot be started as asked; ``exit_code`` says which kind of failure it is."""

    def __init__(self, message: str, exit_code: int = EXIT_FAILED) -> None:
        super().__init__(message)
        self.exit_code = exit_code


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

    record = str(Path(args.record).resolve()) if args.record else None
    viewer_url = None
    telemetry_args: list[str] = []
    if record:
        telemetry_args += ["--record", record]
    if not args.headless:
        grpc_port = args.grpc_port or (DEFAULT_GRPC_PORT if tcp_port_free(DEFAULT_GRPC_PORT) else free_tcp_port())
        telemetry_args += ["--serve", "--grpc-port", str(grpc_port)]
        viewer_url = f"rerun+http://127.0.0.1:{grpc_port}/proxy"
    children: list[ChildSpec] = []
    for entry in table.entries(sim, telemetry=bool(record or not args.headless)):
        in_ns = entry.on_bus and can.own_netns
        extra = [*entry.args, *(entry.sim_args if sim else ()), *(telemetry_args if entry.name == "telemetry" else ())]
        ns = [a for o in netns_overrides for a in ("--set", o)] if in_ns else []
        children.append(ChildSpec(entry.name, cli_argv(entry.command, *extra, *common, *ns), in_ns))
    start = cfg.sim_robot.start if sim else None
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
        cfg.supervisor.goal,
        sim or args.goal is not None,
        start,
    )
