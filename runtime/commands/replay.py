"""``rhex-servo replay RUN.mcap [--process supervisor|pose|vision] [--from T] [--to T]``: see runtime/replay.py.

Prints one JSON object: per process, how many outputs were compared, whether all are identical, and the first
divergence (time since the recording started, key, field, recorded and replayed value). Exit code 0 when every
replayed process is identical, 1 when one diverges (or nothing could be compared), 2 for a file that cannot be
replayed (truncated, foreign, another version, no configuration).
"""

from __future__ import annotations

import argparse
import json
import math
import sys

from runtime.recording import RecordingError, read_recording
from runtime.replay import PROCESSES, replay


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("recording", metavar="RUN.mcap", help="a flight recording (`up --record RUN.mcap`)")
    p.add_argument("--process", action="append", choices=PROCESSES, default=None,
                   help="replay only this process (repeatable; default: all replayable)")  # fmt: skip
    p.add_argument("--from", dest="t_from", type=float, default=-math.inf, metavar="T",
                   help="compare from T seconds after the recording started")  # fmt: skip
    p.add_argument("--to", dest="t_to", type=float, default=math.inf, metavar="T", help="… up to T seconds")


def run(args: argparse.Namespace) -> int:
    try:
        results = replay(read_recording(args.recording), args.process or PROCESSES, (args.t_from, args.t_to))
    except RecordingError as e:
        print(f"rhex-servo replay: {e}", file=sys.stderr)
        return 2
    print(json.dumps({"recording": args.recording, "results": [r.to_json() for r in results]}, ensure_ascii=False,
                     default=str))  # fmt: skip
    return 0 if all(r.identical for r in results) else 1
