"""The driver process: ``drive/command`` (GaitCommand) → drivers.gait_driver on the CAN bus → DriverStatus.

Composes :class:`~drivers.gait_driver.GaitDriverLoop` (deadman, rate limiting, DRIVER_HEARTBEAT, motor-stack
heartbeat and bus faults; docs/can.md) on the bus of ``[driver] can_*`` with a zenoh subscription:

* commands pass the node's Receiver first (malformed, wrong type/version, non-finite, stale — older than
  ``deadman_timeout_s`` —, duplicated or out of order: rejected and counted per reason in Health as
  ``drive/command.<reason>``), then the driver core's own checks (counted in DriverStatus ``counters`` as
  ``commands_rejected.<reason>``); freshness runs from the command's own stamp (same host);
* DriverStatus is published at ``[driver] status_rate_hz`` and on every state change: state (lower-case
  DriverState name: idle, active, stopped, deadman, fault), driver faults plus the motor stack's as
  ``motor.<FAULT>``, what was last put on the bus, command and heartbeat ages, flattened counters;
* on exit (signal, ``--duration``) the loop puts STOP (SHUTDOWN) on the bus.

The CAN loop runs in its own thread; the main thread feeds it commands and reports the node's health
(unhealthy if the loop thread died or stopped reporting).
"""

from __future__ import annotations

import json
import logging
import signal
import sys
import threading
import time
from collections.abc import Iterable, Mapping
from typing import Any

from drivers.can_bus import CanLinkError
from drivers.gait_driver import DriverSnapshot, FrameKind, GaitCommandInput, GaitDriverCore, GaitDriverLoop
from runtime import keys
from runtime.config import RobotConfig
from runtime.logs import StructLogger
from runtime.messages import GaitCommand
from runtime.node import EXIT_ERROR, EXIT_OK, Node
from runtime.processes import wiring

NAME = "driver"
UPSTREAM = "supervisor"


def command_input(msg: GaitCommand) -> GaitCommandInput:
    """A received GaitCommand as the driver core's input (its stamp on the shared monotonic clock, s)."""
    return GaitCommandInput(
        forward_mps=msg.forward_mps,
        turn_radps=msg.turn_radps,
        stop=msg.stop,
        seq=msg.seq,
        stamp_s=msg.stamp_ns / 1e9,
        replayed=msg.replayed,
        frame_stamp_s=None if msg.frame_stamp_ns is None else msg.frame_stamp_ns / 1e9,
    )


def flatten_counters(counters: Mapping[str, Any], prefix: str = "") -> dict[str, int]:
    """Nested counter tables → ``{"a.b": n}`` with integer values only (the Health/DriverStatus format)."""
    out: dict[str, int] = {}
    for k, v in counters.items():
        name = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten_counters(v, f"{name}."))
        elif isinstance(v, int) and not isinstance(v, bool) and v >= 0:
            out[name[:64]] = v
    return out


def status_fields(status: DriverSnapshot) -> dict[str, Any]:
    """The DriverStatus message payload for one driver-core snapshot (pure)."""
    sent = status.last_sent
    return {
        "state": status.state.lower(),
        "faults": tuple(status.faults) + tuple(f"motor.{f}" for f in status.motor_faults),
        "last_command_seq": status.last_command_seq,
        "last_sent_forward_mps": sent.forward_mps if sent else 0.0,
        "last_sent_turn_radps": sent.turn_radps if sent else 0.0,
        "last_sent_stop": sent is None or sent.kind is FrameKind.STOP,
        "command_age_s": None if status.command_age_s is None else max(0.0, status.command_age_s),
        "heartbeat_age_s": None if status.heartbeat_age_s is None else max(0.0, status.heartbeat_age_s),
        "counters": flatten_counters(status.counters),
        "sends": tuple(
            (s.command_seq, round(s.frame_stamp_s * 1e9), round(s.sent_s * 1e9))
            for s in status.recent_sends
            if s.frame_stamp_s is not None and s.command_seq >= 0
        ),
    }


def main(node: Node) -> int:
    """Drive the CAN link from the command stream until stopped."""
    cfg = node.config
    core_config = wiring.gait_driver_config(cfg)
    try:
        link = wiring.open_can_link(node.config, node.log)
    except CanLinkError as e:
        node.fail(str(e), EXIT_ERROR)
        return EXIT_ERROR
    status_pub = node.publisher(keys.DRIVER_STATUS)

    def publish(status: DriverSnapshot) -> None:
        status_pub.publish(**status_fields(status))

    loop = GaitDriverLoop(GaitDriverCore(core_config, time.monotonic()), link, publish, cfg.driver.status_rate_hz)
    stop = threading.Event()
    failure: list[BaseException] = []

    def run_loop() -> None:
        try:
            loop.run(stop)
        except BaseException as e:  # reported by the main thread, which then stops the node
            failure.append(e)

    def on_alive(process: str, alive: bool) -> None:
        if process != UPSTREAM:
            return
        node.log.info("upstream alive" if alive else "upstream gone", process=process)
        if not alive:  # killed or exited: stop now; a hung supervisor keeps its token, the deadman stops it
            loop.upstream_lost()

    node.watch_alive(on_alive)
    commands = node.subscribe(keys.GAIT_COMMAND, max_age_s=cfg.driver.deadman_timeout_s)
    worker = threading.Thread(target=run_loop, name="can-driver", daemon=True)
    worker.start()
    node.ready(f"driver on {link.description}")
    stale_after_s = 3.0 / cfg.driver.status_rate_hz + 0.5
    try:
        while node.running:
            msg: GaitCommand | None = commands.recv(timeout_s=0.05)
            if msg is not None:
                if msg.replayed and not core_config.accept_replayed:
                    node.log.every(
                        5.0, "replayed", logging.WARNING, "replayed command refused",
                        detail=f"{link.description} is not the simulated backend: a replay never drives a robot",
                    )  # fmt: skip
                loop.submit(command_input(msg))
            status = loop.latest_status()
            alive = worker.is_alive() and status is not None and time.monotonic() - status.stamp_s < stale_after_s
            if failure:
                node.fail(f"CAN loop failed: {type(failure[0]).__name__}: {failure[0]}", EXIT_ERROR)
                break
            node.heartbeat(healthy=alive, status=status.state if status else "starting")
    finally:
        stop.set()
        worker.join(timeout=2.0)
        link.close()
    return EXIT_OK


# ------------------------------------------------------------------------------- --stdin: no zenoh


def parse_command_line(line: str, now: float) -> GaitCommandInput:
    """JSON ``{forward_mps, turn_radps, stop, seq, stamp_s?}`` → GaitCommandInput (``stamp_s`` defaults to now,
    on this host's monotonic clock). The core validates types and values; here only the shape is checked."""
    obj = json.loads(line)
    if not isinstance(obj, dict):
        raise ValueError("command must be a JSON object")
    return GaitCommandInput(
        forward_mps=obj.get("forward_mps", 0.0),
        turn_radps=obj.get("turn_radps", 0.0),
        stop=obj.get("stop", False),
        seq=obj["seq"],
        stamp_s=obj.get("stamp_s", now),
    )


def feed_lines(loop: GaitDriverLoop, lines: Iterable[str]) -> None:
    """Submit each JSON line as a command; a malformed one is reported on stderr and skipped."""
    for raw in lines:
        line = raw.strip()
        if not line:
            continue
        try:
            loop.submit(parse_command_line(line, time.monotonic()))
        except (ValueError, KeyError, TypeError) as e:
            print(json.dumps({"malformed_command": str(e)}), file=sys.stderr, flush=True)


def run_stdin(cfg: RobotConfig, duration_s: float | None, log: StructLogger) -> int:
    """``rhex-servo driver --stdin``: the same loop and core on the ``[driver]`` bus, commands as JSON lines on
    stdin, a DriverSnapshot as a JSON line on stdout at ``status_rate_hz`` and on each state change; STOP
    (SHUTDOWN) on exit (SIGINT/SIGTERM, ``--duration``)."""
    link = wiring.open_can_link(cfg, log)  # ConfigError / CanLinkError: reported by the caller
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())

    def sink(status: DriverSnapshot) -> None:
        print(json.dumps(status.to_dict()), flush=True)

    core = GaitDriverCore(wiring.gait_driver_config(cfg), time.monotonic())
    loop = GaitDriverLoop(core, link, sink, cfg.driver.status_rate_hz)
    threading.Thread(target=feed_lines, args=(loop, sys.stdin), name="stdin", daemon=True).start()
    try:
        loop.run(stop, duration_s)
    finally:
        link.close()
    return EXIT_OK
