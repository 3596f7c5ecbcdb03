"""``rhex-servo up --sim``: the whole graph as separate OS processes over zenoh and a real python-can bus.

* From five start poses inside the visible set, ``up --sim --headless --record RUN.rrd`` reaches the goal
  neighbourhood (judged from the simulated truth), the landmark never leaves the camera's field of view,
  and the recording passes ``rerun rrd verify`` (three runs at a time).
* During the first run an independent zenoh session (raw zenoh-python, not our node base) sees every
  documented key — each stream from one of its documented publishers, each process's health and liveliness
  token, the goal queryable — and nothing undocumented; a sniffer on the CAN bus captures the frames, which
  decode with cantools (library and ``cantools decode`` CLI) against drivers/rhex_gait.dbc with valid CRCs.
* SIGINT stops every child; a child that dies is reported and ends the run with exit code 1.

CAN: the test session runs inside a private network namespace (tests/conftest.py), so ``up`` uses
udp_multicast there directly, on a free port per run. Every process is stopped by PID, also on failure.
Run with ``-s`` to see the outcomes.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections import Counter, defaultdict
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from drivers import gait_protocol as gp
from runtime import keys, netns
from runtime.config import default_config
from runtime.harness.graph import observer_config
from runtime.launch.children import stop_process
from runtime.messages import MessageError, decode_any
from tests.fixtures.can_bus import BusSniffer, free_udp_port
from tests.fixtures.zenoh_net import free_port

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[2]
DBC = REPO / "drivers" / "rhex_gait.dbc"
ROBOT = default_config().robot.id
STARTS = [
    (0.2, -2.8, 0.1),
    (-0.2, -2.6, -0.2),
    (0.3, -3.0, 0.1),
    (-0.3, -2.8, -0.2),
    (0.4, -3.2, 0.2),
]
"""Inside the visible set, 1.0–1.7 m from the goal, headings ±0.2 rad. Chosen with the control core on a
unicycle with RHex's gait response (closed loop at 30 Hz, pose noise): each reaches the goal without an
emergency and keeps the beacons ≥ 0.06 rad inside the lens's field of view even with 0–133 ms of extra
latency (a loaded machine). Starts straight in front of the goal (x = 0) are avoided: there, with ≥ 4 frames of
latency, f₁ hunted around the goal without settling before the supervisor compensated the latency (kept as
they were, so that the figures in docs/processes.md stay comparable)."""
SEARCH_STARTS = [
    ((-0.083, -1.93, 0.308), "BEACONS_RIGHT"),
    ((0.0, -4.3, 0.1), "TOO_FAR"),
]
"""Outside Q, with what the supervisor must do first: 0.34 m from the goal with beacon 3 just outside the
image (turn right: the first of the 24 random starts of issue "Start anywhere" that never moved), and 4.3 m in
front of the landmark, beyond the range barrier ζ₁ − ζ₃ = ζ_d (walk towards it)."""
ALL_STARTS = STARTS + [s for s, _ in SEARCH_STARTS]
PARALLEL = 1 if netns.vcan_available() else 3
"""Graphs at a time: each udp_multicast run has a bus of its own (a free port); runs on vcan0 would share it."""
RUN_DURATION_S = 150.0
"""up's own bound from the goal being set. A run ends when the goal is reached (20–40 s on an idle machine); the
bound is generous because PARALLEL graphs share two cores: on a busy machine frames arrive late, the supervisor
holds (stands still) while its pose is stale, and a run that reaches its goal takes longer (observed: 40 of 60 s
in hold with two other test processes running). The tests assert where and how the robot ended, not how fast."""
RUN_TIMEOUT_S = RUN_DURATION_S + 90.0  # ours, for the whole process (start-up and stop included)
POSITION_TOL_M = 0.10
HEADING_TOL_RAD = 0.15
FINAL_POSITION_M = 0.025
"""The fine approach declares DONE when the mean of its estimates while standing (SETTLE) is within 1 cm of the
goal (after at most 4 plans, else within the 3 cm goal tolerance); the truth is within that plus the estimate's
own error at 1.6 m (~1 cm). The twin's 24 random starts ended within 0.2–1.5 cm."""
FINAL_HEADING_RAD = 0.07
"""... and within its 0.05 rad heading tolerance plus the estimate's error (~0.01-0.02 rad); it stands still
before DONE, so no turn overshoots it afterwards (before SETTLE: up to 0.06 rad beyond the tolerance)."""
RUNNING = ("router", "capture", "sim_robot", "driver", "vision", "pose", "supervisor", "telemetry")
"""The processes of ``up --sim --record``: every entry of keys.PROCESSES but the operator tool ``goal``."""


def up_argv(*args: str) -> list[str]:
    return [sys.executable, "-m", "runtime.cli", "up", "--sim", *args]


def log_events(path: Path) -> list[dict[str, Any]]:
    out = []
    for line in path.read_text(errors="replace").splitlines() if path.exists() else []:
        with contextlib.suppress(json.JSONDecodeError):
            out.append(json.loads(line))
    return out


def wait_for_event(path: Path, proc: subprocess.Popen[bytes], event: str, timeout_s: float) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for e in log_events(path):
            if e.get("event") == event:
                return e
        if proc.poll() is not None:
            break
        time.sleep(0.1)
    pytest.fail(f"no {event!r} from up within {timeout_s} s (exit {proc.poll()}):\n{path.read_text()[-3000:]}")


def stop_by_pid(proc: subprocess.Popen[bytes]) -> None:
    stop_process(proc, 20.0)


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with contextlib.suppress(OSError):  # a zombie is not running: it only waits for its parent
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        return state != "Z"
    return True


def child_pids(run_dir: Path, up_log: Path) -> dict[str, int]:
    """PIDs of every process up started (its own log) and of the bus group's members (the group's log)."""
    pids = {e["name"]: e["child_pid"] for e in log_events(up_log) if e.get("event") == "started" and "child_pid" in e}
    for e in log_events(run_dir / "bus-group.log"):
        if e.get("event") == "started":
            pids.update(e["children"])
    return pids


# ---------------------------------------------------------------------------------------------------------
# the launcher's pure parts (no processes)


def up_args(*argv: str) -> argparse.Namespace:
    from runtime.commands import up

    parser = argparse.ArgumentParser()
    up.configure(parser)
    return parser.parse_args(list(argv))


def test_plan_of_a_simulated_run(tmp_path: Path) -> None:
    from runtime.launch.plan import plan_run

    plan = plan_run(
        up_args("--sim", "--headless", "--start", "0.1", "-2.5", "0.05", "--goal", "0", "-1.7", "0"), tmp_path
    )
    names = [c.name for c in plan.children]
    assert names == ["router", "sim_robot", "capture", "driver", "vision", "pose", "supervisor"]  # no telemetry
    argv = {c.name: c.argv for c in plan.children}
    assert argv["capture"][4:6] == ("--source", "sim") and "--idle" in argv["supervisor"]
    assert plan.cfg.sim_robot.start == (0.1, -2.5, 0.05) and plan.goal == (0.0, -1.7, 0.0) and plan.set_goal
    assert plan.cfg.supervisor.nav_kappa == 1000.0  # the simulated demo's settings
    assert plan.cfg.zenoh.connect == (f"tcp/127.0.0.1:{plan.port}",)
    assert all(c.in_netns == (plan.can.own_netns and c.name in ("sim_robot", "driver")) for c in plan.children)
    recorded = plan_run(up_args("--sim", "--record", str(tmp_path / "x.rrd"), "--grpc-port", "9999"), tmp_path)
    tel = dict((c.name, c.argv) for c in recorded.children)["telemetry"]
    assert "--record" in tel and "--serve" in tel and recorded.viewer_url == "rerun+http://127.0.0.1:9999/proxy"


def test_plan_refuses_a_bad_configuration_naming_the_field(tmp_path: Path) -> None:
    from runtime.launch.plan import EXIT_CONFIG, LaunchError, plan_run

    with pytest.raises(LaunchError, match=r"supervisor\.beta: expected float > 0.0, got -1") as e:
        plan_run(up_args("--sim", "--headless", "--set", "supervisor.beta=-1"), tmp_path)
    assert e.value.exit_code == EXIT_CONFIG


def test_outcome_from_truth_and_controller_state() -> None:
    from runtime.launch.outcome import OutcomeTracker
    from runtime.messages import ControllerState, SimTruth

    def truth(k: int, x: float, y: float, th: float, visible: bool = True) -> SimTruth:
        return SimTruth(source="sim_robot", epoch_ns=1, seq=k, stamp_ns=k * 10**8, x_m=x, y_m=y, theta_rad=th,
                        visible=(True, visible, True))  # fmt: skip

    def state(k: int, mode: str, switches: int) -> ControllerState:
        return ControllerState(source="supervisor", epoch_ns=1, seq=k, stamp_ns=k * 10**8, mode=mode,
                               u_forward_mps=0.0, u_turn_radps=0.0, switches=switches)  # fmt: skip

    tr = OutcomeTracker((0.0, -1.6, 0.0), 0.1, 0.1)
    tr.set_goal((0.0, -1.6, 0.0), 0)
    for k, (y, mode, sw) in enumerate([(-2.6, "f2", 0), (-2.1, "f2", 0), (-1.8, "f1", 1), (-1.62, "done", 1)]):
        tr.add_truth(truth(k, 0.0, y, 0.05, visible=k != 1))
        tr.add_state(state(k, mode, sw))
    o = tr.outcome(10 * 10**8)
    assert o.done and o.reached and o.switches == 1 and o.duration_s == pytest.approx(0.3)
    assert o.final_position_error_m == pytest.approx(0.02) and o.final_heading_error_rad == pytest.approx(0.05)
    assert o.visibility_lost and o.visibility_lost_samples == 1 and o.truth_samples == 4
    assert o.path_length_m == pytest.approx(0.98) and o.arc_length_ratio == pytest.approx(0.98)
    assert o.modes == pytest.approx({"f2": 0.2, "f1": 0.1, "done": 0.7})
    far = OutcomeTracker((0.0, -1.6, 0.0), 0.01, 0.1)
    far.set_goal((0.0, -1.6, 0.0), 0)
    far.add_truth(truth(0, 0.0, -1.62, 0.0))
    far.add_state(state(0, "done", 1))
    assert not far.outcome(10**8).reached  # DONE by the estimate, but 2 cm > 1 cm from the truth
    lost = OutcomeTracker((0.0, -1.6, 0.0), 0.1, 0.1)
    lost.set_goal((0.0, -1.6, 0.0), 0)
    lost.add_truth(truth(0, 3.0, -0.5, 1.0, visible=False))  # put down facing away: not a loss of view
    lost.add_state(ControllerState(source="supervisor", epoch_ns=1, seq=1, stamp_ns=10**8, mode="failed",
                                   u_forward_mps=0.0, u_turn_radps=0.0, never_seen=(1, 2, 3), search_s=13.7,
                                   tried=("NOTHING_SEEN",), failure="no beacon seen in 6.60 rad of rotation"))
    o = lost.outcome(2 * 10**8)
    assert lost.failed_ns == 10**8 and not o.reached and not o.visibility_lost
    assert o.start == [3.0, -0.5, 1.0] and o.never_seen == [1, 2, 3] and o.search_s == 13.7
    assert o.failure == "no beacon seen in 6.60 rad of rotation" and o.tried == ["NOTHING_SEEN"]


# ---------------------------------------------------------------------------------------------------------
# observers of the first run


class KeyObserver:
    """An independent raw zenoh client: every sample under rhex/<id>/ with its source, liveliness tokens."""

    def __init__(self, port: int) -> None:
        import zenoh

        self.zenoh = zenoh
        self.session = zenoh.open(observer_config([f"tcp/127.0.0.1:{port}"], connect_timeout_ms=30000))
        self.sources: dict[str, Counter[str]] = defaultdict(Counter)
        self.rejected: Counter[str] = Counter()
        self.alive: set[str] = set()
        self._lock = threading.Lock()
        self._sub = self.session.declare_subscriber(f"rhex/{ROBOT}/**", self._on_sample)
        self._live = self.session.liveliness().declare_subscriber(keys.all_alive(ROBOT), self._on_alive, history=True)

    def _on_sample(self, sample: Any) -> None:
        key = str(sample.key_expr)
        try:
            message = decode_any(sample.payload.to_bytes())
        except MessageError as e:
            with self._lock:
                self.rejected[f"{key}:{e.reason.value}"] += 1
            return
        with self._lock:
            self.sources[key][message.source] += 1

    def _on_alive(self, sample: Any) -> None:
        name = keys.process_of_alive_key(ROBOT, str(sample.key_expr))
        if name is not None and sample.kind == self.zenoh.SampleKind.PUT:
            with self._lock:
                self.alive.add(name)

    def goal_queryable_answers(self) -> list[str]:
        """Query control/goal with an empty request: the supervisor's queryable answers with an error reply."""
        answers = []
        for reply in self.session.get(keys.GOAL.key(ROBOT), payload=b"", timeout=5.0):
            if reply.err is not None:
                answers.append(reply.err.payload.to_bytes().decode(errors="replace"))
            elif reply.ok is not None:
                answers.append("ok")
        return answers

    def snapshot(self) -> tuple[dict[str, Counter[str]], set[str], Counter[str]]:
        with self._lock:
            return {k: Counter(v) for k, v in self.sources.items()}, set(self.alive), Counter(self.rejected)

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self._sub.undeclare()
            self._live.undeclare()
        self.session.close()


@dataclass
class Run:
    start: tuple[float, float, float]
    workdir: Path
    port: int | None = None
    can_port: int | None = None
    proc: subprocess.Popen[bytes] | None = None
    rc: int | None = None
    outcome: dict[str, Any] = field(default_factory=dict)
    observer: KeyObserver | None = None
    sniffer: BusSniffer | None = None
    goal_answers: list[str] = field(default_factory=list)
    keys_seen: tuple[dict[str, Counter[str]], set[str], Counter[str]] | None = None
    started_s: float = 0.0
    wall_s: float = 0.0

    @property
    def rrd(self) -> Path:
        return self.workdir / "run.rrd"

    @property
    def stderr(self) -> Path:
        return self.workdir / "up.stderr"

    def launch(self) -> None:
        args = ["--headless", "--record", str(self.rrd), "--duration", str(RUN_DURATION_S)]
        args += ["--start", *map(str, self.start), "--run-dir", str(self.workdir / "logs")]
        args += ["--tolerance-m", str(POSITION_TOL_M), "--tolerance-rad", str(HEADING_TOL_RAD)]
        if self.port is not None:
            args += ["--port", str(self.port), "--set", f"driver.can_port={self.can_port}"]
        with open(self.stderr, "wb") as err, open(self.workdir / "up.stdout", "wb") as out:
            self.proc = subprocess.Popen(up_argv(*args), cwd=REPO, stdout=out, stderr=err, stdin=subprocess.DEVNULL)
        self.started_s = time.monotonic()

    def finish(self) -> None:
        assert self.proc is not None
        self.rc = self.proc.wait(timeout=5)
        self.wall_s = time.monotonic() - self.started_s
        text = (self.workdir / "up.stdout").read_text().strip()
        self.outcome = json.loads(text.splitlines()[-1]) if text else {}


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> Iterator[list[Run]]:
    """All five runs, PARALLEL at a time; the first with a key observer and a CAN sniffer attached."""
    try:
        netns.can_test_bus_config()
    except netns.CanTestBusUnavailableError as e:
        pytest.skip(f"no cross-process CAN bus: {e}")
    base = tmp_path_factory.mktemp("up")
    all_runs = [Run(s, base / f"run{i}") for i, s in enumerate(ALL_STARTS)]
    for r in all_runs:
        r.workdir.mkdir()
    first = all_runs[0]
    first.port, first.can_port = free_port(), free_udp_port()
    pending = list(all_runs)
    active: list[Run] = []
    deadline = time.monotonic() + RUN_TIMEOUT_S * len(ALL_STARTS) / PARALLEL + 60
    try:
        first.sniffer = BusSniffer(netns.can_test_bus_config(port=first.can_port))
        while pending or active:
            while pending and len(active) < PARALLEL:
                r = pending.pop(0)
                r.launch()
                active.append(r)
                if r is first:
                    first.observer = KeyObserver(first.port)  # connects once up's router listens
            for r in list(active):
                assert r.proc is not None
                if r is first and r.observer is not None and not r.goal_answers and r.proc.poll() is None:
                    seen = r.observer.snapshot()[1]
                    if "supervisor" in seen:
                        r.goal_answers = r.observer.goal_queryable_answers()
                if r.proc.poll() is not None:
                    if r.observer is not None:
                        r.keys_seen = r.observer.snapshot()
                    r.finish()
                    active.remove(r)
                elif time.monotonic() - r.started_s > RUN_TIMEOUT_S:
                    stop_by_pid(r.proc)
                    pytest.fail(
                        f"up from {r.start} did not finish within {RUN_TIMEOUT_S} s:\n{r.stderr.read_text()[-3000:]}"
                    )
            if time.monotonic() > deadline:
                pytest.fail("the runs did not finish in time")
            time.sleep(0.1)
        for r in all_runs:
            o = r.outcome
            print(
                f"\nup --sim from {r.start}: exit {r.rc}, reached {o.get('reached')}, "
                f"error {o.get('final_position_error_m')} m / {o.get('final_heading_error_rad')} rad, "
                f"{o.get('duration_s')} s, switches {o.get('switches')}, visibility lost {o.get('visibility_lost')}, "
                f"holds {o.get('holds')}, emergencies {o.get('emergencies')}, arc ratio {o.get('arc_length_ratio')}, "
                f"wall {r.wall_s:.1f} s"
            )
        yield all_runs
    finally:
        for r in all_runs:
            if r.proc is not None:
                stop_by_pid(r.proc)
            if r.observer is not None:
                r.observer.close()
            if r.sniffer is not None:
                r.sniffer.close()


@pytest.mark.parametrize("index", range(len(STARTS)), ids=[f"start={s}" for s in STARTS])
def test_reaches_the_goal_without_losing_the_landmark(runs: list[Run], index: int) -> None:
    r = runs[index]
    o = r.outcome
    context = f"start {r.start}: exit {r.rc}, outcome {json.dumps(o)}\n{r.stderr.read_text()[-2000:]}"
    assert r.rc == 0, context
    assert o["reached"] and o["done"], context
    assert o["final_position_error_m"] <= FINAL_POSITION_M, context
    assert o["final_heading_error_rad"] <= FINAL_HEADING_RAD, context
    # the beacons never left Q (slowed at its edge, latency compensated) — on a machine that kept the loop fed: when
    # it starved the graph (over 5 s of HOLD for stale poses; a suite repeat at load ~18 held 36 s of a 56 s run),
    # commands land later than `actuation_lag_s` allows for and the estimate may cross Q's edge, which the
    # supervisor rightly answers with an emergency stop; the truth check below still holds the beacons in view
    starved = o["modes"].get("hold", 0.0) > 5.0
    assert o["emergencies"] == 0 or starved, context
    assert o["modes"].get("settle", 0.0) > 0.0, context  # stood still inside the tolerances before DONE
    assert o["truth_samples"] > 100, context  # the verdict rests on the simulated truth
    assert not o["visibility_lost"] and o["visibility_lost_samples"] == 0, context
    assert o["start"] == pytest.approx(list(r.start), abs=0.02), context
    # started on f̄₂ and crossed the stable-manifold approximation, or reached the fine approach's radius on f̄₂
    assert o["switches"] >= 1 or o["modes"].get("fine", 0.0) > 0.0, context
    assert o["stopped_by"] == "done"
    assert all(code == 0 for code in o["exit_codes"].values()), context


@pytest.mark.parametrize("index", range(len(SEARCH_STARTS)), ids=[f"start={s}" for s, _ in SEARCH_STARTS])
def test_from_outside_q_searches_then_reaches_the_goal(runs: list[Run], index: int) -> None:
    """A start where the landmark is not usable: the goal is taken at once, the search does what the bearings
    call for (turn the short way, or walk into range), then the run reaches the goal as from inside Q."""
    start, situation = SEARCH_STARTS[index]
    r = runs[len(STARTS) + index]
    o = r.outcome
    context = f"start {r.start}: exit {r.rc}, outcome {json.dumps(o)}\n{r.stderr.read_text()[-2000:]}"
    assert r.rc == 0, context
    assert o["reached"] and o["done"] and o["stopped_by"] == "done", context
    assert o["final_position_error_m"] <= FINAL_POSITION_M, context
    assert o["start"] == pytest.approx(list(start), abs=0.02), context  # the true start, before any search
    assert o["tried"] and o["tried"][0] == situation, context
    assert o["search_s"] > 0 and o["failure"] is None and o["never_seen"] == [], context
    assert not o["visibility_lost"], context  # once found, the landmark stayed in view
    assert o["modes"].get("emergency_rotate", 0.0) < 0.5 * o["duration_s"], context  # no endless spin


@pytest.mark.parametrize("index", range(len(STARTS)), ids=[f"start={s}" for s in STARTS])
def test_recording_passes_rerun_verify(runs: list[Run], index: int) -> None:
    rrd = runs[index].rrd
    rerun = Path(sys.executable).with_name("rerun")
    assert rrd.exists() and rrd.stat().st_size > 10_000
    verify = subprocess.run([str(rerun), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=120)
    assert verify.returncode == 0, verify.stdout + verify.stderr
    stats = subprocess.run([str(rerun), "rrd", "stats", str(rrd)], capture_output=True, text=True, timeout=120)
    assert stats.returncode == 0, stats.stderr
    for entity in (
        "/camera/image",
        "/camera/blobs",
        "/world/landmark",
        "/world/goal",
        "/world/truth/path",
        "/world/estimate/pose",
        "/plots/phi",
        "/plots/mode",
        "/plots/command/forward_mps",
        "/plots/latency/command_ms",
        "/config/robot",
        "/config/calibration",
    ):
        assert re.search(rf"^{re.escape(entity)}: \d+", stats.stdout, re.M), f"{entity} missing:\n{stats.stdout}"


def test_an_independent_session_sees_every_documented_key(runs: list[Run]) -> None:
    r = runs[0]
    assert r.keys_seen is not None
    sources, alive, rejected = r.keys_seen
    assert not rejected, f"undecodable samples: {rejected}"
    missing_processes = set(RUNNING) - alive
    assert not missing_processes, f"no liveliness token from {missing_processes}"
    assert set(keys.PROCESSES) - set(RUNNING) == {"goal"}  # the only process not running is the operator tool
    for stream in keys.STREAMS:
        if stream.queryable:
            continue
        if stream is keys.HEALTH:
            for p in RUNNING:
                k = stream.key(ROBOT, p)
                assert k in sources and set(sources[k]) == {p}, f"{k}: {sources.get(k)}"
            continue
        k = stream.key(ROBOT)
        assert k in sources, f"nothing seen on {k}"
        documented = set(keys.publishers_of(stream))
        assert set(sources[k]) <= documented, f"{k} published by {set(sources[k])}, documented {documented}"
    documented_keys = {s.key(ROBOT) for s in keys.STREAMS if "{process}" not in s.suffix}
    documented_keys |= {keys.HEALTH.key(ROBOT, p) for p in keys.PROCESSES}
    assert set(sources) <= documented_keys, f"undocumented keys: {set(sources) - documented_keys}"
    # the goal queryable answers (an empty request is refused with the decoder's reason, changing nothing)
    assert r.goal_answers and all(re.match(r"(malformed|truncated)", a) for a in r.goal_answers), r.goal_answers


def test_can_frames_decode_with_cantools_against_the_dbc(runs: list[Run]) -> None:
    import cantools

    sniffer = runs[0].sniffer
    assert sniffer is not None
    frames = [f for f in sniffer.snapshot() if not f.is_error_frame]
    db = cantools.database.load_file(str(DBC))
    names = {m.frame_id: m.name for m in db.messages}
    seen = Counter(names.get(f.arbitration_id, hex(f.arbitration_id)) for f in frames)
    assert set(seen) == {"STOP", "GAIT_CMD", "DRIVER_HEARTBEAT", "MOTOR_STATUS"}, seen
    speeds = set(default_config().gait.speeds_mps)
    modes = Counter()
    for f in frames:
        assert not f.is_extended_id and len(f.data) == 8
        decoded = db.decode_message(f.arbitration_id, f.data, decode_choices=True)
        assert f.data[7] == gp.frame_crc(f.arbitration_id, f.data), f"bad CRC in {names[f.arbitration_id]}"
        if names[f.arbitration_id] == "GAIT_CMD":
            modes[str(decoded["GAIT_CMD_Mode"])] += 1
            assert round(abs(decoded["GAIT_CMD_ForwardSpeed"]), 3) in speeds, decoded
    assert modes["WALK"] > 10, modes
    statuses = {
        str(db.decode_message(f.arbitration_id, f.data)["MOTOR_STATUS_State"])
        for f in frames
        if f.arbitration_id == 0x200
    }
    assert "WALKING" in statuses, statuses
    # the cantools CLI decodes them too, in candump's format
    sample = frames[:: max(1, len(frames) // 400)]
    text = "".join(f"  vcan0  {f.arbitration_id:03X}   [8]  {' '.join(f'{b:02X}' for b in f.data)}\n" for f in sample)
    cli = Path(sys.executable).with_name("cantools")
    out = subprocess.run(
        [str(cli), "decode", "--single-line", str(DBC)], input=text, capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert len(lines) == len(sample) and all(" :: " in line for line in lines), out.stdout[:2000]
    print(f"\nCAN frames captured during the first run: {dict(seen)}; GAIT_CMD modes {dict(modes)}")


# ---------------------------------------------------------------------------------------------------------
# supervision


def start_short_up(tmp_path: Path) -> tuple[subprocess.Popen[bytes], Path, Path]:
    """``up --sim --headless`` as a user would start it from a shell: without the test session's private-netns
    marker, so ``up`` makes a namespace of its own for the bus pair (the group path; vcan0 if present)."""
    run_dir = tmp_path / "logs"
    stderr = tmp_path / "up.stderr"
    env = {k: v for k, v in os.environ.items() if k != netns.PRIVATE_NETNS_ENV}
    with open(stderr, "wb") as err, open(tmp_path / "up.stdout", "wb") as out:
        proc = subprocess.Popen(
            up_argv("--headless", "--duration", "60", "--start", "0.0", "-2.8", "0.0", "--run-dir", str(run_dir)),
            cwd=REPO,
            stdout=out,
            stderr=err,
            stdin=subprocess.DEVNULL,
            env=env,
        )
    return proc, stderr, run_dir


def test_sigint_stops_every_child(tmp_path: Path) -> None:
    proc, stderr, run_dir = start_short_up(tmp_path)
    try:
        wait_for_event(stderr, proc, "graph up", 60)
        pids = child_pids(run_dir, stderr)
        assert {"router", "capture", "vision", "pose", "supervisor", "driver", "sim_robot"} <= set(pids), pids
        os.kill(proc.pid, signal.SIGINT)
        assert proc.wait(timeout=30) == 0
    finally:
        stop_by_pid(proc)
    outcome = json.loads((tmp_path / "up.stdout").read_text().splitlines()[-1])
    assert outcome["stopped_by"] == "signal SIGINT", outcome
    still = {n: p for n, p in pids.items() if pid_alive(p)}
    assert not still, f"children still running after up exited: {still}"


def test_a_dying_child_is_reported_and_ends_the_run(tmp_path: Path) -> None:
    proc, stderr, run_dir = start_short_up(tmp_path)
    try:
        wait_for_event(stderr, proc, "graph up", 60)
        pids = child_pids(run_dir, stderr)
        os.kill(pids["driver"], signal.SIGKILL)  # in the bus namespace's group when up made one
        assert proc.wait(timeout=30) == 1
    finally:
        stop_by_pid(proc)
    outcome = json.loads((tmp_path / "up.stdout").read_text().splitlines()[-1])
    assert outcome["failed_process"] == "driver" and not outcome["reached"], outcome
    assert outcome["stopped_by"].startswith("error: driver exited with code -9"), outcome
    reported = [e for e in log_events(stderr) if e.get("event") == "child exited"]
    assert reported and reported[0]["name"] == "driver" and reported[0]["exit_code"] == -signal.SIGKILL
    assert outcome["logs"] == str(run_dir)
    assert not any(pid_alive(p) for p in pids.values())
    starts = [e for e in log_events(stderr) if e.get("event") == "started"]
    assert len(starts) == len({e["name"] for e in starts})  # nothing was started twice: never restarted
