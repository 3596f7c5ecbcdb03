"""``rhex-servo echo [KEYEXPR]``: print what is on the wire as JSON lines (operators, tests, debugging).

Each sample under ``KEYEXPR`` (relative to ``rhex/<robot_id>/`` unless it starts with ``rhex/``; default
``**``) is decoded and validated like any consumer would, then printed on stdout as one JSON object:
``{"key": ..., "message": {...}}`` (frame bytes shown as their length) or ``{"key": ..., "rejected":
reason, "detail": ...}``. With ``--liveliness`` it prints liveliness tokens appearing and disappearing
(``{"key": ..., "process": ..., "alive": true|false}``), the present ones first. ``--count N`` stops after
N lines (exit 1 if fewer arrived before ``--duration`` or a signal ended the run).
"""

from __future__ import annotations

import argparse
import json
import queue
import sys
import time
from typing import Any

import zenoh

from runtime import keys
from runtime.messages import MessageError, to_jsonable
from runtime.node import EXIT_ERROR, EXIT_OK, Node, add_node_arguments, run_process


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "keyexpr", nargs="?", default=None, help="key expression, relative to rhex/<robot_id>/ (default: ** or alive/*)"
    )
    parser.add_argument("--count", type=int, default=None, metavar="N", help="stop after N lines")
    parser.add_argument("--liveliness", action="store_true", help="print liveliness tokens instead of samples")
    parser.add_argument(
        "--max-age",
        type=float,
        default=None,
        metavar="S",
        help="also reject messages older than S seconds (same host only)",
    )
    add_node_arguments(parser)


def run(args: argparse.Namespace) -> int:
    return run_process("echo", args, lambda node: _echo(node, args), liveliness=False, health=False)


def full_key_expr(robot_id: str, keyexpr: str | None, default: str) -> str:
    """``keyexpr`` made absolute under ``rhex/<robot_id>/`` (unless it already starts with ``rhex/``)."""
    expr = keyexpr or default
    return expr if expr.startswith(f"{keys.ROOT}/") else keys.key(robot_id, expr)


def _emit(line: dict[str, Any]) -> None:
    sys.stdout.write(json.dumps(line, ensure_ascii=False, default=str) + "\n")
    sys.stdout.flush()


def _echo(node: Node, args: argparse.Namespace) -> int:
    if args.count is not None and args.count < 1:
        node.log.error("bad arguments", error=f"--count: expected N >= 1, got {args.count}")
        return 2
    printed = 0
    if args.liveliness:
        expr = full_key_expr(node.robot_id, args.keyexpr, "alive/*")
        events: queue.Queue[tuple[str, bool]] = queue.Queue()
        token_sub = node.session.liveliness().declare_subscriber(
            expr, lambda s: events.put((str(s.key_expr), s.kind == zenoh.SampleKind.PUT)), history=True
        )
        node.ready()
        try:
            while node.running and (args.count is None or printed < args.count):
                try:
                    key, alive = events.get(timeout=0.2)
                except queue.Empty:
                    continue
                _emit(
                    {
                        "key": key,
                        "process": keys.process_of_alive_key(node.robot_id, key),
                        "alive": alive,
                        "mono_s": round(time.monotonic(), 6),
                    }
                )
                printed += 1
        finally:
            token_sub.undeclare()  # type: ignore[no-untyped-call]  # zenoh stub leaves undeclare() unannotated
    else:
        expr = full_key_expr(node.robot_id, args.keyexpr, "**")
        sub = node.subscribe_any(expr, delivery="fifo", capacity=1024, max_age_s=args.max_age)
        node.ready()
        while node.running and (args.count is None or printed < args.count):
            got = sub.recv_or_error(timeout_s=0.5)
            if got is None:
                continue
            key, result = got
            if isinstance(result, MessageError):
                _emit({"key": key, "rejected": result.reason.value, "detail": result.detail})
            else:
                _emit({"key": key, "message": to_jsonable(result)})
            printed += 1
    if args.count is not None and printed < args.count:
        node.log.warning("fewer lines than --count", printed=printed, count=args.count)
        return EXIT_ERROR
    return EXIT_OK
