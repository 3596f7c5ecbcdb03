"""``rhex-servo capture [--source NAME] [--config FILE] [--set K=V] [--duration S]``: camera → ``camera/frame``.

The source is ``[capture] source`` (v4l2, replay, sim, iidc); ``--source`` overrides it. See
runtime/processes/capture.py and docs/processes.md.
"""

from __future__ import annotations

import argparse
import functools

from drivers.camera_sources import SIMULATED, SOURCES
from runtime.node import add_node_arguments, run_process
from runtime.processes import capture


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--source",
        default=None,
        metavar="NAME",
        help=f"camera source, overriding [capture] source ({', '.join(sorted({*SOURCES, *SIMULATED}))})",
    )
    add_node_arguments(parser)


def run(args: argparse.Namespace) -> int:
    return run_process(capture.NAME, args, functools.partial(capture.main, source=args.source))
