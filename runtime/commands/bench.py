"""``rhex-servo bench TOPIC [args…]``: timing figures printed by the bench/ modules (never asserted in tests)."""

from __future__ import annotations

import argparse
import importlib

TOPICS = {
    "fuzz": "bench.fuzz",
    "control": "bench.control",
    "stable-manifold": "bench.stable_manifold",
    "vision": "bench.vision",
    "runtime": "bench.runtime_latency",
    "start-anywhere": "bench.start_anywhere",
    "safety": "bench.safety",
    "campaign": "bench.campaign_speed",
    "soak": "bench.soak",
    "compare": "bench.compare_campaigns",
    "bearing-noise": "bench.bearing_noise",
    "planner": "bench.planner",
}


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("topic", choices=sorted(TOPICS))
    p.add_argument("args", nargs=argparse.REMAINDER, help="arguments passed to the benchmark")


def run(args: argparse.Namespace) -> int:
    module = importlib.import_module(TOPICS[args.topic])
    return int(module.main(args.args) or 0)
