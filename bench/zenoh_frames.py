"""Camera-frame latency through the node base: plain bytes vs zenoh shared memory, three processes.

    python -m bench.zenoh_frames [--frames 300] [--rate 30]

For each mode a router subprocess, a subscriber subprocess (``Node.subscribe(CAMERA_FRAME)``) and this process
as publisher (``Node.publisher(CAMERA_FRAME)``), all clients over tcp/127.0.0.1 with multicast scouting off.
Latency is the subscriber's ``time.monotonic_ns()`` after the frame was decoded and validated minus the
publisher's ``stamp_ns`` (one host, one monotonic clock), so it includes encode, copy into shared memory,
routing, copy out, decode and validation. Modes:

* ``plain`` — ``[zenoh] shared_memory = false`` everywhere: bytes over TCP through the router;
* ``implicit`` — shared memory on, the publisher sends plain bytes (zenoh's transport optimisation moves
  payloads above 3 KiB through shared memory by itself);
* ``explicit`` — the publisher allocates from a ``zenoh.shm.ShmProvider`` and copies the encoded frame in.

A 64-byte-class message (GaitCommand) is measured alongside at 100 Hz for reference.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from typing import TypedDict

import numpy as np

from runtime import keys
from runtime.config import load_config
from runtime.node import Node, configure_logging


class _Latency(TypedDict):
    """Latency statistics of one stream, in µs (``n`` samples)."""

    n: int
    median_us: float
    p99_us: float
    max_us: float


class _ModeResult(TypedDict):
    """One mode's result: the subscriber's JSON line plus the publisher's counters."""

    frames: _Latency
    commands: _Latency
    frame_counts: dict[str, int]
    publisher_counts: dict[str, int]


def _overrides(port: int, shm: bool) -> list[str]:
    ep = f'["tcp/127.0.0.1:{port}"]'
    return [
        f"zenoh.connect={ep}",
        f"router.listen={ep}",
        f"zenoh.shared_memory={'true' if shm else 'false'}",
        "robot.id=bench",
        "runtime.log_level=warning",
    ]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _start(args: list[str], notify_path: str) -> subprocess.Popen[bytes]:
    env = {**os.environ, "NOTIFY_SOCKET": notify_path}
    return subprocess.Popen([sys.executable, "-m", *args], env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)


def _wait_ready(sock: socket.socket, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        sock.settimeout(max(0.01, deadline - time.monotonic()))
        try:
            if "READY=1" in sock.recv(4096).decode().splitlines():
                return
        except TimeoutError:
            break
    raise TimeoutError("child not ready")


def _stats(lat_us: list[float]) -> _Latency:
    a = np.sort(np.asarray(lat_us))
    return {
        "n": len(a),
        "median_us": float(np.median(a)),
        "p99_us": float(np.percentile(a, 99)),
        "max_us": float(a[-1]),
    }


def subscriber(argv: list[str]) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--port", type=int, required=True)
    p.add_argument("--shm", choices=("on", "off"), required=True)
    p.add_argument("--frames", type=int, required=True)
    p.add_argument("--commands", type=int, required=True)
    a = p.parse_args(argv)
    configure_logging("bench-sub", "warning")
    cfg = load_config(None, _overrides(a.port, a.shm == "on"))
    frames_us: list[float] = []
    cmds_us: list[float] = []
    with Node("bench_sub", cfg, health=False, duration_s=120) as node:
        frames = node.subscribe(keys.CAMERA_FRAME, max_age_s=None)
        cmds = node.subscribe(keys.GAIT_COMMAND, max_age_s=None, delivery="fifo", capacity=256)
        node.ready()

        def take_commands() -> None:  # its own thread, so neither stream waits for the other
            while node.running and len(cmds_us) < a.commands:
                c = cmds.recv(timeout_s=0.5)
                if c is not None:
                    cmds_us.append((time.monotonic_ns() - c.stamp_ns) / 1e3)

        t = threading.Thread(target=take_commands, daemon=True)
        t.start()
        while node.running and len(frames_us) < a.frames:
            f = frames.recv(timeout_s=0.5)
            if f is not None:
                frames_us.append((time.monotonic_ns() - f.stamp_ns) / 1e3)
        t.join(timeout=30)
        counts = frames.counters()
    print(json.dumps({"frames": _stats(frames_us), "commands": _stats(cmds_us), "frame_counts": counts}))
    return 0


def run_mode(mode: str, n_frames: int, rate_hz: float) -> _ModeResult:
    port = _free_port()
    shm = mode != "plain"
    tmp = tempfile.mkdtemp(prefix="rhx-bench-")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(os.path.join(tmp, "n.sock"))
    sets = [x for o in _overrides(port, shm) for x in ("--set", o)]
    router = _start(["runtime.cli", "router", *sets], sock.getsockname())
    sub = None
    try:
        _wait_ready(sock, 10)
        n_cmds = int(n_frames / rate_hz * 100 * 0.9)
        sub = _start(
            [
                "bench.zenoh_frames",
                "sub",
                "--port",
                str(port),
                "--shm",
                "on" if shm else "off",
                "--frames",
                str(n_frames),
                "--commands",
                str(n_cmds),
            ],
            sock.getsockname(),
        )
        _wait_ready(sock, 10)
        cfg = load_config(None, _overrides(port, shm))
        frame = np.random.default_rng(0).integers(0, 256, 640 * 480 * 3, dtype=np.uint8).tobytes()
        with Node("bench_pub", cfg, health=False, handle_signals=True) as node:
            fpub = node.publisher(keys.CAMERA_FRAME, shm=(mode == "explicit"))
            cpub = node.publisher(keys.GAIT_COMMAND)
            fpub.wait_matched(10.0, "the bench subscriber's frame subscription")
            cpub.wait_matched(10.0, "the bench subscriber's command subscription")
            node.wait(0.3)  # not a synchronisation (both are matched): the first frames are not measured cold
            t_end = time.monotonic() + (n_frames + 10) / rate_hz
            next_frame = time.monotonic()
            for _ in node.ticks(100.0):
                now = time.monotonic()
                if now >= t_end:
                    break
                if now >= next_frame:
                    fpub.publish(width=640, height=480, capture_stamp_ns=time.monotonic_ns(), data=frame)
                    next_frame += 1.0 / rate_hz
                cpub.publish(speed_level=1, forward_mps=0.1, turn_radps=0.0)
            counts = dict(fpub.counts)
        out, _ = sub.communicate(timeout=60)
        result: _ModeResult = json.loads(out.decode().strip().splitlines()[-1])
        result["publisher_counts"] = counts
        return result
    finally:
        for proc in (sub, router):
            if proc is not None and proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    proc.kill()
        sock.close()
        shutil.rmtree(tmp, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["sub"]:
        return subscriber(argv[1:])
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=300)
    p.add_argument("--rate", type=float, default=30.0)
    p.add_argument("--modes", default="plain,implicit,explicit")
    a = p.parse_args(argv)
    configure_logging("bench", "warning")
    print(f"640×480×3 frames at {a.rate:g} Hz and GaitCommand at 100 Hz, router + 2 clients, tcp/127.0.0.1")
    print(f"{'mode':10} {'frame median':>13} {'p99':>9} {'max':>9}   {'cmd median':>11} {'p99':>9}  notes")
    for mode in a.modes.split(","):
        r = run_mode(mode, a.frames, a.rate)
        f, c = r["frames"], r["commands"]
        notes = f"n={f['n']}, shm puts={r['publisher_counts'].get('published_shm', 0)}"
        print(
            f"{mode:10} {f['median_us'] / 1e3:10.2f} ms {f['p99_us'] / 1e3:6.2f} ms {f['max_us'] / 1e3:6.2f} ms"
            f"   {c['median_us']:8.0f} µs {c['p99_us']:6.0f} µs  {notes}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
