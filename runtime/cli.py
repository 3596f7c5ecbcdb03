"""The ``rhex-servo`` console script: one subcommand per process and tool."""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

# name -> (module under runtime.commands, one-line help). Modules are imported lazily (see commands/__init__).
COMMANDS: dict[str, tuple[str, str]] = {
    "campaign": ("campaign", "Monte-Carlo closed-loop campaign of the hybrid controller (batch simulator)"),
    "table1": ("table1", "reproduce Table I (σ heuristics, norm-like navigation function)"),
    "bench": ("bench", "print timing figures (controller, campaign, vision, runtime hops)"),
    "router": ("router", "zenoh router: every other process connects to it"),
    "echo": ("echo", "print the messages (or liveliness tokens) under a key expression as JSON lines"),
    "calibrate": ("calibrate", "start-up calibrations: beacon colour table, camera intrinsics (checkerboard)"),
    "bearings": ("bearings", "beacon bearings ζ₁, ζ₂, ζ₃ from images, one JSON line per image"),
    "pose": ("pose", "pose process (bearings → pose estimate); with IMAGE: the pose seen in one image, as JSON"),
    "capture": ("capture", "camera source (v4l2, replay, sim, iidc) → camera frames"),
    "vision": ("vision", "camera frames → beacon bearings (vision pipeline)"),
    "driver": ("driver", "gait commands → CAN frames to the motor stack; deadman; driver status"),
    "sim-robot": ("sim_robot", "simulated RHex: motor-stack twin on the CAN bus, publishes the true pose"),
    "supervisor": ("supervisor", "hybrid controller and supervisory state machine: poses → gait commands"),
    "goal": ("goal", "set the supervisor's goal: a pose X Y THETA, or --snapshot of the bearings seen now"),
    "telemetry": ("telemetry", "log everything to Rerun: live viewer (gRPC) and/or an .rrd recording"),
    "up": ("up", "start the whole process graph (--sim: simulated robot) and print the outcome as JSON"),
    "optimal-path": ("optimal_path", "shortest path keeping the beacons in view (lattice search), as JSON"),
    "twin": ("twin", "one run of the lockstep twin (every process's core on a simulated clock); outcome as JSON"),
    "replay": ("replay", "re-run the supervisor's and pose's cores on a flight recording (.mcap), report divergences"),
    "config": ("config", "the configuration: defaults as TOML, the reference (docs/config.md), a checked config"),
}


def _build_parser(selected: str | None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rhex-servo",
        description="Visual servoing runtime for RHex-like unicycle robots (Lopes & Koditschek).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == selected:
            module = importlib.import_module(f"runtime.commands.{COMMANDS[name][0]}")
            module.configure(p)
            p.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args_list = list(sys.argv[1:] if argv is None else argv)
    selected = next((a for a in args_list if not a.startswith("-")), None)
    parser = _build_parser(selected if selected in COMMANDS else None)
    args = parser.parse_args(args_list)
    if not getattr(args, "command", None):
        parser.print_help()
        return 2
    return int(args._run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
