"""``rhex-servo up [--sim]``: start the whole process graph, supervise it, print the outcome as JSON.

``--sim`` runs the simulated robot (sim-robot renders the camera and listens on the CAN bus where RHex's
motor stack would); without it the graph drives real hardware (capture from ``[capture]``, the CAN bus of
``[driver]``). See runtime/launcher.py (the supervision loop), runtime/launch/ (process table, plan,
children, events, outcome) and docs/operations.md.
"""

from __future__ import annotations

import argparse

from runtime import launcher
from runtime.config import add_config_arguments
from runtime.launch import plan


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--sim", action="store_true", help="simulated robot (sim-robot) instead of camera + motor stack"
    )
    parser.add_argument(
        "--record",
        metavar="FILE.rrd|FILE.mcap",
        default=None,
        help="record everything: .rrd a Rerun recording, .mcap a flight recording for replay (docs/recording.md)",
    )
    parser.add_argument("--headless", action="store_true", help="no live viewer (telemetry runs only with --record)")
    parser.add_argument(
        "--duration",
        type=float,
        default=plan.DEFAULT_DURATION_S,
        metavar="S",
        help=f"give up after S seconds from the goal being set (default {plan.DEFAULT_DURATION_S:g})",
    )
    parser.add_argument(
        "--keep-running",
        action="store_true",
        help="do not end the run at the goal: run until --duration or a signal (demos, benchmarks)",
    )
    parser.add_argument("--start", type=float, nargs=3, metavar=("X", "Y", "THETA"), help="simulated start pose")
    parser.add_argument("--goal", type=float, nargs=3, metavar=("X", "Y", "THETA"), help="goal pose (m, m, rad)")
    parser.add_argument(
        "--tolerance-m", type=float, default=0.10, metavar="M", help="goal neighbourhood for 'reached' (true position)"
    )
    parser.add_argument(
        "--tolerance-rad", type=float, default=0.15, metavar="RAD", help="goal neighbourhood for 'reached' (heading)"
    )
    parser.add_argument("--port", type=int, default=None, help="zenoh router port on 127.0.0.1 (default: a free one)")
    parser.add_argument("--grpc-port", type=int, default=None, help="live viewer port (default 9876 or a free one)")
    parser.add_argument("--run-dir", default=None, metavar="DIR", help="keep the children's logs here")
    add_config_arguments(parser)  # --config, --set: given to every process of the graph
    parser.add_argument("--log-level", choices=("debug", "info", "warning", "error"), default=None)


def run(args: argparse.Namespace) -> int:
    return launcher.main(args)
