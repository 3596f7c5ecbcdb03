"""``rhex-servo driver [--config FILE] [--set K=V] [--duration S] [--stdin]``: gait commands → CAN → status.

The process: ``drive/command`` → CAN → ``drive/status``.

``--stdin``: no zenoh — commands as JSON lines on stdin, status as JSON lines on stdout (bench tests of the
CAN link, docs/can.md).

The bus is ``[driver] can_interface/can_channel/can_port`` (on the robot: ``--set
driver.can_interface=socketcan --set driver.can_channel=can0``). See runtime/processes/driver_node.py and
docs/processes.md.
"""

from __future__ import annotations

import argparse

from drivers.can_bus import CanLinkError
from runtime.config import ConfigError
from runtime.node import EXIT_CONFIG, EXIT_ERROR, add_node_arguments, process_config, run_process
from runtime.processes import driver_node


def configure(parser: argparse.ArgumentParser) -> None:
    add_node_arguments(parser)
    parser.add_argument(
        "--stdin",
        action="store_true",
        help="without zenoh: JSON-lines commands {forward_mps, turn_radps, stop, seq, stamp_s?} on stdin, "
        "JSON-lines status on stdout",
    )


def run(args: argparse.Namespace) -> int:
    if not args.stdin:
        return run_process(driver_node.NAME, args, driver_node.main)
    loaded = process_config(driver_node.NAME, args)
    if isinstance(loaded, int):
        return loaded
    cfg, log = loaded
    try:
        return driver_node.run_stdin(cfg, args.duration, log)
    except ConfigError as e:
        log.error("bad configuration", error=str(e))
        return EXIT_CONFIG
    except CanLinkError as e:
        log.error("CAN bus", error=str(e))
        return EXIT_ERROR
