"""Latency of the running graph, per hop and end to end: camera frame captured → CAN frame on the bus.

``python -m bench.runtime_latency [--rates 30,60,90,120] [--seconds 15]`` (also ``rhex-servo bench runtime``)
runs ``rhex-servo up --sim --headless --keep-running`` at each camera rate, with a zenoh observer (bearings,
pose, gait commands, controller state) and a CAN sniffer on the graph's bus, and prints median and p99 of:

| hop | from → to (both on the host's monotonic clock) |
|---|---|
| capture → frame | frame's capture stamp → CameraFrame published (in simulation: rendering; encoding) |
| frame → bearings | CameraFrame published → Bearings published (shared-memory transport, vision pipeline) |
| bearings → pose | Bearings published → PoseEstimate published (transport, inverse camera map) |
| pose → command | PoseEstimate published → GaitCommand published (transport, supervisor) |
| command → CAN | GaitCommand published → the GAIT_CMD frame carrying it on the bus |
| frame → CAN | CameraFrame published (the image in hand) → that GAIT_CMD frame on the bus: the runtime's share |
| end to end | capture stamp → that GAIT_CMD frame on the bus (in simulation including the rendering) |

"On the bus" is the kernel's receive stamp of the sniffer's socket (SO_TIMESTAMPNS, which python-can's
udp_multicast and socketcan interfaces both report), so the sniffer's own scheduling does not count. For a
real camera the capture stamp is the moment the driver delivered the image, so "frame → CAN" and "end to end"
differ only by the publish; for the simulated camera the capture stamp is the true pose's, and the difference
is the rendering, which stands in for the camera's exposure and readout.

Matching a CAN frame to its command: the driver sends GAIT_CMD at once when the command changes (rate
limit ``[driver] max_command_rate_hz``, raised here to twice the camera rate so that it does not add a wait) and
refreshes unchanged ones; so every command whose (gait, speed, turn rate) differs from the previous one is
matched with the first GAIT_CMD frame after it carrying exactly its values (1 mm/s, 1 mrad/s resolution).
The robot is kept moving by alternating the goal between two poses whenever the supervisor reports DONE.
"Sustained" means bearings, poses and commands all arrive at ≥ 95 % of the camera rate.

Scheduling is as deployed: the control path (router, capture, vision, pose, supervisor, driver) at SCHED_FIFO
20 (``[runtime] realtime_priority``, runtime.scheduling), everything else at normal priority, and the router
holding a PM QoS CPU latency request of 0 µs (``[runtime] cpu_dma_latency_us``); the table says what each
process actually got (a process that may not use SCHED_FIFO says so and runs normally).
``--normal-priority`` and ``--no-pm-qos`` measure without either, for comparison.

The sniffer needs the bus, so the benchmark re-runs itself inside a private network namespace (as the tests
do) unless vcan0 is present. Figures go to stdout (a table) and, with ``--json FILE``, to a file. Not a test.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import msgspec

if TYPE_CHECKING:
    from cantools.database.can import Database

    from runtime.messages import Message

_M = TypeVar("_M", bound="Message")

REPO = Path(__file__).resolve().parents[1]
GOALS = ((0.0, -1.6, 0.0), (0.2, -2.5, 0.1))
START = (0.3, -2.8, 0.2)
SUSTAINED = 0.95
DEPLOYED_PRIORITY = 20  # [runtime] realtime_priority in deploy/etc/rhex-servo/robot.toml
DEPLOYED_CPU_LATENCY_US = 0  # [runtime] cpu_dma_latency_us there
HOPS = (
    "capture → frame",
    "frame → bearings",
    "bearings → pose",
    "pose → command",
    "command → CAN",
    "frame → CAN",
    "end to end",
)


class FrameStamps(msgspec.Struct):
    """Only the two stamps of a CameraFrame (the pixels are skipped by the decoder)."""

    stamp_ns: int
    capture_stamp_ns: int


FRAME_STAMPS = msgspec.msgpack.Decoder(FrameStamps)


def percentile(values: list[float], q: float) -> float:
    """The q-quantile (0..1) by linear interpolation between order statistics."""
    s = sorted(values)
    if not s:
        return float("nan")
    pos = q * (len(s) - 1)
    lo = int(pos)
    hi = min(lo + 1, len(s) - 1)
    return s[lo] + (s[hi] - s[lo]) * (pos - lo)


def realtime_minus_monotonic_ns(pairs: int = 50) -> int:
    """CLOCK_REALTIME − CLOCK_MONOTONIC, from the tightest of ``pairs`` back-to-back readings."""
    best: tuple[int, int] | None = None
    for _ in range(pairs):
        m0 = time.monotonic_ns()
        r = time.time_ns()
        m1 = time.monotonic_ns()
        if best is None or m1 - m0 < best[0]:
            best = (m1 - m0, r - (m0 + m1) // 2)
    assert best is not None
    return best[1]


@dataclass
class Sample:
    """Stamps (ns) of one frame as it travels; filled in as messages are seen."""

    bearings_ns: int | None = None
    pose_ns: int | None = None
    command_ns: int | None = None
    can_ns: int | None = None


@dataclass
class RateResult:
    rate_hz: float
    seconds: float
    frames: int
    poses: int
    commands: int
    matched: int
    changed: int
    hops_ms: dict[str, tuple[float, float, int]] = field(default_factory=dict)  # median, p99, n
    sustained: bool = False
    goals: int = 0
    scheduling: dict[str, str] = field(default_factory=dict)  # process → what it reported at start


def match_can(
    commands: list[tuple[int, int | None, int, int, bool]], frames: list[tuple[int, int, int, int]]
) -> dict[int, int]:
    """frame_stamp_ns → CAN receive time (ns) for every command that changed the value on the bus.

    ``commands``: (stamp_ns, frame_stamp_ns, speed_mmps, turn_mradps, stop) in publication order;
    ``frames``: GAIT_CMD (received_ns, mode, speed_mmps, turn_mradps) in arrival order.
    """
    out: dict[int, int] = {}
    j = 0
    previous: tuple[int, int, bool] | None = None
    for stamp, frame_stamp, speed, turn, stop in commands:
        value = (speed, turn, stop)
        changed = value != previous
        previous = value
        if not changed or stop or frame_stamp is None:
            continue
        while j < len(frames) and frames[j][0] < stamp:
            j += 1
        k = j
        while k < len(frames) and frames[k][0] - stamp < 200_000_000:
            if frames[k][2] == speed and frames[k][3] == turn:
                out[frame_stamp] = frames[k][0]
                break
            k += 1
    return out


def _gait_cmd_signals(db: Database, data: bytes) -> tuple[float, float, float]:
    """GAIT_CMD's mode, forward speed and turn rate as the DBC decodes them (no CRC or range checks)."""
    signals = db.decode_message(0x100, data, decode_choices=False)
    assert isinstance(signals, dict)  # a plain message (not a container) decodes to its signals
    mode, forward, turn = (signals[f"GAIT_CMD_{name}"] for name in ("Mode", "ForwardSpeed", "TurnRate"))
    # decode_choices=False: every signal is a number
    assert isinstance(mode, int | float) and isinstance(forward, int | float) and isinstance(turn, int | float)
    return mode, forward, turn


def measure(
    rate_hz: float,
    seconds: float,
    workdir: Path,
    command_rate_hz: float | None = None,
    overrides: tuple[str, ...] = (),
    telemetry: bool = False,
) -> RateResult:
    """One rate: run the graph, observe zenoh and the bus, return the figures."""
    from drivers import gait_protocol as gp
    from drivers.can_bus import CanLink
    from runtime import keys, netns
    from runtime.config import default_config, load_config
    from runtime.launch.children import stop_process
    from runtime.launch.plan import free_tcp_port, free_udp_port
    from runtime.messages import Bearings, ControllerState, GaitCommand, Goal, GoalReply, PoseEstimate, decode, encode
    from runtime.session import open_session

    robot = default_config().robot.id
    port = free_tcp_port()
    can_port = free_udp_port()  # this run's bus, apart from any other
    bus = netns.can_test_bus_config(port=can_port)
    link = CanLink.open(bus)
    can_frames: deque[tuple[int, int, int, int]] = deque()
    stop = threading.Event()

    def sniff() -> None:
        while not stop.is_set():
            f = link.recv(0.05)
            if f is None or f.arbitration_id != 0x100 or f.is_error_frame:
                continue
            # the kernel's receive stamp (SO_TIMESTAMPNS, wall clock) when the interface gives one: the moment
            # the frame reached the bus, whenever this sniffer thread gets to run
            t = round(f.timestamp_s * 1e9) - offset_ns if f.timestamp_s > 0 else time.monotonic_ns()
            try:
                mode_signal, forward_signal, turn_signal = _gait_cmd_signals(gp.database(), f.data)
            except Exception:  # a frame we cannot decode is not a latency sample
                continue
            can_frames.append(
                (
                    t,
                    int(mode_signal),
                    round(forward_signal * 1000),
                    round(turn_signal * 1000),
                )
            )

    offset_ns = realtime_minus_monotonic_ns()
    sniffer = threading.Thread(target=sniff, daemon=True)
    sniffer.start()
    duration = seconds + 30.0
    argv = [
        sys.executable, "-m", "runtime.cli", "up", "--sim", "--headless", "--keep-running",
        "--duration", str(duration), "--port", str(port), "--start", *map(str, START),
        "--set", f"driver.can_port={can_port}", "--set", f"capture.rate_hz={rate_hz}",
        "--set", f"driver.max_command_rate_hz={command_rate_hz or max(50.0, 2 * rate_hz)}",
        "--set", f"sim_robot.truth_rate_hz={max(30.0, rate_hz)}",
        "--run-dir", str(workdir / f"logs-{rate_hz:g}"),
        *(a for o in overrides for a in ("--set", o)),
        *(["--record", str(workdir / f"telemetry-{rate_hz:g}.rrd")] if telemetry else []),
    ]  # fmt: skip
    err = open(workdir / f"up-{rate_hz:g}.stderr", "wb")
    up = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.DEVNULL, stderr=err, stdin=subprocess.DEVNULL)
    observer = load_config(None, [f'zenoh.connect=["tcp/127.0.0.1:{port}"]', "zenoh.mode=client"])
    session = open_session(observer)
    lock = threading.Lock()
    bearings: dict[int, int] = {}
    published: dict[int, int] = {}
    poses: dict[int, int] = {}
    commands: list[tuple[int, int | None, int, int, bool]] = []
    mode = {"value": "", "goals": 0}
    recording = threading.Event()

    def on(kind: type[_M], store: Callable[[_M], None]) -> Callable[[Any], None]:
        def cb(sample: Any) -> None:
            if not recording.is_set():
                if kind is ControllerState:
                    mode["value"] = decode(sample.payload.to_bytes(), ControllerState).mode
                return
            m = decode(sample.payload.to_bytes(), kind)
            with lock:
                store(m)

        return cb

    def store_b(m: Bearings) -> None:
        bearings[m.frame_stamp_ns] = m.stamp_ns

    def store_p(m: PoseEstimate) -> None:
        if m.valid:
            poses[m.frame_stamp_ns] = m.stamp_ns

    def store_c(m: GaitCommand) -> None:
        commands.append((m.stamp_ns, m.frame_stamp_ns, round(m.forward_mps * 1000), round(m.turn_radps * 1000), m.stop))

    def store_s(m: ControllerState) -> None:
        mode["value"] = m.mode

    def on_frame(sample: Any) -> None:
        if recording.is_set():
            f = FRAME_STAMPS.decode(sample.payload.to_bytes())
            with lock:
                published[f.capture_stamp_ns] = f.stamp_ns

    subs = [
        session.declare_subscriber(keys.CAMERA_FRAME.key(robot), on_frame),
        session.declare_subscriber(keys.BEARINGS.key(robot), on(Bearings, store_b)),
        session.declare_subscriber(keys.POSE.key(robot), on(PoseEstimate, store_p)),
        session.declare_subscriber(keys.GAIT_COMMAND.key(robot), on(GaitCommand, store_c)),
        session.declare_subscriber(keys.CONTROL_STATE.key(robot), on(ControllerState, store_s)),
    ]
    result = RateResult(rate_hz, seconds, 0, 0, 0, 0, 0)
    try:
        deadline = time.monotonic() + 90
        while mode["value"] in ("", "idle") and time.monotonic() < deadline and up.poll() is None:
            time.sleep(0.1)  # until up has set the goal and the supervisor moves
        if up.poll() is not None or mode["value"] in ("", "idle"):
            raise RuntimeError(f"the graph did not start (see {workdir / f'up-{rate_hz:g}.stderr'})")
        time.sleep(1.0)  # past the start-up transient
        can_frames.clear()
        recording.set()
        t0 = time.monotonic_ns()
        goal_index = 0
        while time.monotonic_ns() - t0 < seconds * 1e9:
            time.sleep(0.1)
            if mode["value"] == "done":
                goal_index = 1 - goal_index
                request = Goal(source="bench", epoch_ns=0, seq=goal_index, stamp_ns=time.monotonic_ns(), kind="pose",
                               pose=GOALS[goal_index])  # fmt: skip
                for reply in session.get(keys.GOAL.key(robot), payload=encode(request), timeout=2.0):
                    if reply.ok is not None and decode(reply.ok.payload.to_bytes(), GoalReply).accepted:
                        mode["value"] = "f2"
                        result.goals += 1
        elapsed_s = (time.monotonic_ns() - t0) / 1e9
        recording.clear()
        time.sleep(0.3)  # the last CAN frames
    finally:
        for s in subs:
            s.undeclare()  # type: ignore[no-untyped-call]  # zenoh stub leaves undeclare() unannotated
        session.close()  # type: ignore[no-untyped-call]  # zenoh stub leaves Session.close() unannotated
        stop_process(up, 30.0)
        err.close()
        stop.set()
        sniffer.join(timeout=2)
        link.close()
    with lock:
        frames = list(can_frames)
        cmds = list(commands)
        b, p, fp = dict(bearings), dict(poses), dict(published)
    can = match_can(cmds, frames)
    hops: dict[str, list[float]] = {h: [] for h in HOPS}
    cmd_by_frame = {fs: st for st, fs, *_ in cmds if fs is not None}
    for fs, tb in b.items():
        if fs in fp:
            hops["capture → frame"].append((fp[fs] - fs) / 1e6)
            hops["frame → bearings"].append((tb - fp[fs]) / 1e6)
        if fs in p:
            hops["bearings → pose"].append((p[fs] - tb) / 1e6)
            if fs in cmd_by_frame:
                hops["pose → command"].append((cmd_by_frame[fs] - p[fs]) / 1e6)
    for fs, t_can in can.items():
        if fs in cmd_by_frame:
            hops["command → CAN"].append((t_can - cmd_by_frame[fs]) / 1e6)
            hops["end to end"].append((t_can - fs) / 1e6)
            if fs in fp:
                hops["frame → CAN"].append((t_can - fp[fs]) / 1e6)
    result.seconds = elapsed_s
    result.scheduling = scheduling_of(workdir / f"logs-{rate_hz:g}")
    result.frames, result.poses, result.commands = len(b), len(p), len(cmd_by_frame)
    result.matched = len(can)
    result.changed = sum(1 for i, c in enumerate(cmds) if i == 0 or c[2:] != cmds[i - 1][2:])
    result.hops_ms = {h: (statistics.median(v), percentile(v, 0.99), len(v)) for h, v in hops.items() if v}
    need = SUSTAINED * rate_hz * elapsed_s
    result.sustained = result.frames >= need and result.poses >= need and result.commands >= need
    return result


def scheduling_of(log_dir: Path) -> dict[str, str]:
    """Each process's scheduling as it logged it when its session opened ("fifo 20", "normal", ...)."""
    out: dict[str, str] = {}
    for path in sorted(log_dir.glob("*.log")):
        for line in path.read_text(errors="replace").splitlines():
            if '"session open"' not in line:
                continue
            try:
                event = json.loads(line)
            except json.JSONDecodeError:
                continue
            if "scheduling" in event:
                held = str(event.get("cpu_latency", ""))
                extra = f" + {held}" if held and held != "cpu_dma_latency off" else ""
                out[str(event.get("process", path.stem))] = str(event["scheduling"]) + extra
    return out


def print_table(results: list[RateResult]) -> None:
    print("\nlatency per hop, ms (median / p99, n samples); camera frame captured → GAIT_CMD on the CAN bus\n")
    header = "| hop | " + " | ".join(f"{r.rate_hz:g} Hz" for r in results) + " |"
    print(header)
    print("|---|" + "---|" * len(results))
    for h in HOPS:
        cells = []
        for r in results:
            if h in r.hops_ms:
                med, p99, n = r.hops_ms[h]
                cells.append(f"{med:.2f} / {p99:.2f} ({n})")
            else:
                cells.append("—")
        print(f"| {h} | " + " | ".join(cells) + " |")
    rows: list[tuple[str, Callable[[RateResult], str]]] = [
        ("frames/s through vision", lambda r: f"{r.frames / r.seconds:.1f}"),
        ("poses/s", lambda r: f"{r.poses / r.seconds:.1f}"),
        ("commands/s", lambda r: f"{r.commands / r.seconds:.1f}"),
        ("commands matched on CAN", lambda r: f"{r.matched} of {r.changed} changes"),
        ("sustained (≥ 95 %)", lambda r: "yes" if r.sustained else "no"),
    ]
    for name, fn in rows:
        print(f"| {name} | " + " | ".join(fn(r) for r in results) + " |")
    for r in results:
        policies = ", ".join(f"{k} {v}" for k, v in sorted(r.scheduling.items()))
        print(f"\nscheduling at {r.rate_hz:g} Hz: {policies or 'not reported'}")
    ok = [r.rate_hz for r in results if r.sustained]
    print(f"\nhighest sustained camera rate: {max(ok):g} Hz" if ok else "\nno rate sustained")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.runtime_latency", description=__doc__.splitlines()[0])
    parser.add_argument("--rates", default="30,60,90,120", help="camera rates to run, Hz (comma separated)")
    parser.add_argument("--seconds", type=float, default=15.0, help="measurement time per rate")
    parser.add_argument("--json", default=None, metavar="FILE", help="also write the figures as JSON")
    parser.add_argument(
        "--command-rate",
        type=float,
        default=None,
        metavar="HZ",
        help="[driver] max_command_rate_hz (default: max(50, 2 × camera rate)); a changed command waits up to 1/HZ",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SECTION.FIELD=VALUE",
        help="more configuration for the graph, passed to `up` (repeatable), e.g. runtime.realtime_priority=0",
    )
    parser.add_argument(
        "--telemetry",
        action="store_true",
        help="also run the telemetry process (recording everything to an .rrd file in a temporary directory)",
    )
    parser.add_argument(
        "--normal-priority",
        action="store_true",
        help="leave every process at normal priority (default: SCHED_FIFO 20 for the control path, as deployed)",
    )
    parser.add_argument(
        "--no-pm-qos",
        action="store_true",
        help="no PM QoS CPU latency request (default: the router holds cpu_dma_latency 0 us, as deployed)",
    )
    args = parser.parse_args(argv)
    sys.path.insert(0, str(REPO))
    from runtime import netns

    rc = netns.run_module_with_a_can_bus("bench.runtime_latency", sys.argv[1:] if argv is None else argv,
                                         "bench.runtime_latency")  # fmt: skip
    if rc is not None:
        return rc
    rates = [float(r) for r in args.rates.split(",") if r.strip()]
    priority = 0 if args.normal_priority else DEPLOYED_PRIORITY
    pm_qos = -1 if args.no_pm_qos else DEPLOYED_CPU_LATENCY_US
    overrides = (f"runtime.realtime_priority={priority}", f"runtime.cpu_dma_latency_us={pm_qos}", *args.set)
    results = []
    with tempfile.TemporaryDirectory(prefix="rhex-bench-") as tmp:
        for rate in rates:
            print(f"measuring at {rate:g} Hz for {args.seconds:g} s ...", file=sys.stderr, flush=True)
            try:
                results.append(measure(rate, args.seconds, Path(tmp), args.command_rate, overrides, args.telemetry))
            except RuntimeError as e:
                print(f"{rate:g} Hz: {e}", file=sys.stderr)
    print_table(results)
    if args.json:
        Path(args.json).write_text(json.dumps([r.__dict__ for r in results], indent=2, ensure_ascii=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
