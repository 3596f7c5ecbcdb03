"""The safety chain, each link tested by injecting its fault during a closed-loop simulated run.

One graph for the module (runtime/harness/graph.py): router, sim-robot, capture (sim), vision, pose,
supervisor, driver as separate OS processes; CAN on vcan0 or udp_multicast inside the session's private
network namespace; an independent zenoh session records sim/truth, drive/status, drive/command,
control/state and pose/estimate, and a sniffer records every CAN frame. The driver, the motor-stack twin and
the camera run through the fault wrapper (transparent until SIGUSR1). Every test first waits until the robot
walks under control (the goal alternates between the ends of the scene), injects one fault, checks the
outcome on the bus and in the simulated truth, removes the fault, and checks that the loop walks again.

* supervisor SIGKILL / SIGSTOP → driver deadman: STOP (DEADMAN) on the bus, DriverStatus deadman, body stands;
* driver SIGKILL → nothing more from the driver; the motor stack's own watchdog (WATCHDOG) stops the body;
* capture / vision / pose SIGKILL, capture SIGSTOP → poses invalid (stale) → supervisor HOLD → STOP
  (COMMANDED) → stands; the process back → walks;
* beacons occluded → MISSING_BEACON → EMERGENCY_STOP, then EMERGENCY_ROTATE in place; visible → f̄₂, walks;
* error frames, bus-off → BUS_ERRORS / BUS_OFF → STOP (BUS_FAULT), stands; errors stop → walks;
* ENOBUFS on every send → TX_BUFFER_FULL, LINK_DOWN, bounded retries, nothing on the bus → the twin's
  watchdog stops it; buffer drained → STOP first, walking after the hold;
* motor stack silent (no MOTOR_STATUS) → NO_HEARTBEAT → STOP (HEARTBEAT_LOST), the twin obeys and stands;
* router restarted → the deadman stops the robot meanwhile, every process reconnects, the run completes.

Timing figures are printed with ``-s``; the ≥ 20-trial deadman measurement is ``python -m bench.safety``.
Bounds asserted here are functional (generous), never wall-clock speed.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import msgspec
import numpy as np
import pytest

from bench.safety import deadman_trial
from control.pose_estimate import STALE_BEARINGS
from control.supervisor_core import LANDMARK_NOT_SEEN
from drivers import gait_protocol as gp
from drivers.can_bus import ReceivedFrame
from drivers.gait_driver import CAN_ERR_BUSOFF, CAN_ERR_CRTL, GaitDriverConfig
from runtime import keys
from runtime.config import load_config
from runtime.harness.graph import (
    FAR_GOAL,
    PROCESSES,
    ROBOT,
    STILL_MPS,
    STILL_RADPS,
    Graph,
    distance,
    from_driver,
    is_stop,
    is_walk_cmd,
    motor_state,
    still,
)
from tests.fixtures.graph import make_graph
from vision.report import STALE_FRAME

pytestmark = pytest.mark.integration

ROUTER_DOWN_S = 1.0  # as systemd's RestartSec=1 of the router unit
WATCHDOG_S = 0.25  # [sim_robot] watchdog_timeout_s
DRIVER = GaitDriverConfig()  # drivers' defaults the driver process keeps (retries, holds, error-frame limit)


@pytest.fixture(scope="module")
def graph(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Graph]:
    g = make_graph(
        Path(tmp_path_factory.mktemp("safety")),
        inject={"driver": "enobufs", "sim_robot": "mute-status", "capture": "occlude"},
    )
    try:
        yield g
    finally:
        g.close()


@pytest.fixture(autouse=True)
def healthy_graph(graph: Graph) -> Iterator[None]:
    """Each test starts with every process of the graph running and leaves it so (else it fails)."""
    assert not graph.exited(), f"processes exited before the test: {graph.exited()}\n{graph.describe()}"
    yield
    assert not graph.exited(), f"processes exited during the test: {graph.exited()}\n{graph.describe()}"


def ms(seconds: float) -> str:
    return f"{seconds * 1e3:.0f} ms"


def no_walking_between(graph: Graph, mark: int, t0: float, t1: float) -> None:
    walk = [f for f in graph.bus_frames(mark) if t0 < f.received_s < t1 and is_walk_cmd(f)]
    assert not walk, f"{len(walk)} walking GAIT_CMD frames on the bus between {t0:.3f} and {t1:.3f}"


def motor_standing(f: ReceivedFrame) -> bool:
    """MOTOR_STATUS: STOPPED and the measured gait speeds below the standing thresholds (sim/truth's)."""
    if motor_state(f) is not gp.MotorState.STOPPED:
        return False
    status = gp.decode(f.arbitration_id, f.data)
    return abs(status.forward_mps) < STILL_MPS and abs(status.turn_radps) < STILL_RADPS  # type: ignore[union-attr]


def walks_again(graph: Graph, mark: int, after: float, what: str) -> float:
    """The loop walks under control again after ``after``; returns the time from ``after`` to the first walking
    GAIT_CMD on the bus."""
    graph.keep_walking(timeout_s=30.0)
    frame = graph.wait_bus(lambda f: f.received_s > after and is_walk_cmd(f), 1.0, mark, f"walking after {what}")
    return frame.received_s - after


# ------------------------------------------------------------------------------------------------ supervisor


@pytest.mark.parametrize("fault", ["kill", "hang"])
def test_supervisor_killed_or_hung_the_driver_deadman_stops_the_robot(graph: Graph, fault: str) -> None:
    deadman = load_config(None).driver.deadman_timeout_s  # of the embedded configuration
    trials = [deadman_trial(graph, fault) for _ in range(3)]
    for t in trials:
        assert t.driver_state == "deadman"
        assert t.walk_frames_after_stop == 0, "the driver walked again without a live supervisor"
        assert t.command_to_stop_s < deadman + 0.4, t  # a generous functional bound; the figures are printed
        if fault == "kill":  # its liveliness token vanished: the driver heard it (and stopped then, or by the
            assert t.upstream_losses >= 1, t  # deadman if that came first on a loaded machine)
        else:  # hung with its token alive: only the deadman can tell, so never before it ran out
            assert t.command_to_stop_s >= deadman - 0.005, t
        assert t.command_to_still_s < 3.0, t
    print(
        f"\nsupervisor {fault}: signal -> STOP (DEADMAN) " + ", ".join(ms(t.fault_to_stop_s) for t in trials)
        + "; last valid command -> STOP " + ", ".join(ms(t.command_to_stop_s) for t in trials)
        + "; last GAIT_CMD frame -> STOP " + ", ".join(ms(t.gait_frame_to_stop_s) for t in trials)
        + "; -> body still " + ", ".join(ms(t.command_to_still_s) for t in trials)
        + "; back -> walking " + ", ".join(ms(t.recovery_s) for t in trials)
    )


# ------------------------------------------------------------------------------------------------ driver


def test_driver_killed_the_motor_stack_watchdog_stops_the_robot(graph: Graph) -> None:
    mark = graph.bus_mark()
    graph.keep_walking(min_speed_mps=0.08)
    t_kill = graph.kill("driver")
    try:
        wd = graph.wait_bus(lambda f: f.received_s > t_kill and motor_state(f) is gp.MotorState.WATCHDOG, 3.0, mark,
                            "MOTOR_STATUS WATCHDOG")
        frames = graph.bus_frames_since(t_kill - 1.0)
        last_driver = max(f.received_s for f in frames if from_driver(f))
        last_gait = max(f.received_s for f in frames if f.arbitration_id == gp.GAIT_CMD_ID)
        assert last_driver < t_kill + 0.05, "a killed driver says nothing more"
        assert not [f for f in frames if is_stop()(f) and f.received_s > t_kill], "no STOP from a dead driver"
        assert wd.received_s - last_gait >= WATCHDOG_S - 0.03, "the twin waited for its watchdog"
        t_still, _ = graph.wait_still(3.0, after=wd.received_s)
    finally:
        t_restart = time.monotonic()
        graph.restart("driver")
    back = walks_again(graph, mark, t_restart, "the driver's restart")
    print(f"\ndriver SIGKILL: twin WATCHDOG {ms(wd.received_s - last_gait)} after the last GAIT_CMD "
          f"(watchdog {WATCHDOG_S} s), body still {ms(t_still - last_gait)} after it; "
          f"restart -> GAIT_CMD walking {ms(back)}")


# ------------------------------------------------------------------------------------------------ upstream


@pytest.mark.parametrize(
    ("name", "fault"), [("capture", "kill"), ("capture", "hang"), ("vision", "kill"), ("pose", "kill")]
)
def test_upstream_lost_the_supervisor_holds_and_the_loop_resumes(graph: Graph, name: str, fault: str) -> None:
    mark = graph.bus_mark()
    graph.keep_walking(min_speed_mps=0.08)
    t_fault = graph.kill(name) if fault == "kill" else graph.pause(name)
    try:
        t_hold, _ = graph.wait_mode(["hold"], 3.0, after=t_fault)
        stop = graph.wait_bus(lambda f: f.received_s > t_fault and is_stop(gp.StopReason.COMMANDED)(f), 3.0, mark,
                              "STOP (COMMANDED) for the HOLD")
        t_still, _ = graph.wait_still(3.0, after=t_fault)
        t_watch = time.monotonic()
        time.sleep(max(0.0, t_still + 0.3 - t_watch))  # the stall continues a little (the condition under test)
        during = graph.state.since(t_hold)
        assert {s.mode for s in during} == {"hold"}, {s.mode for s in during}
        assert all(s.u_forward_mps == 0.0 and s.u_turn_radps == 0.0 for s in during)
        invalid = graph.poses.since(t_hold)
        assert not any(p.valid for p in invalid)
        if name != "pose":
            assert invalid and {p.status for p in invalid} <= {"STALE_FRAME", "STALE_BEARINGS"}, invalid[-1]
        no_walking_between(graph, mark, stop.received_s, time.monotonic())
    finally:
        t_back = time.monotonic()
        if fault == "hang":
            graph.resume(name)
        else:
            graph.restart(name)
    back = walks_again(graph, mark, t_back, f"{name} came back")
    print(f"\n{name} {fault}: HOLD {ms(t_hold - t_fault)}, STOP (COMMANDED) on the bus "
          f"{ms(stop.received_s - t_fault)}, body still {ms(t_still - t_fault)} after the fault; "
          f"{'SIGCONT' if fault == 'hang' else 'restart'} -> GAIT_CMD walking {ms(back)}")


# ------------------------------------------------------------------------------------------------ occlusion


def test_beacons_occluded_emergency_stop_then_rotate_in_place_and_recover(graph: Graph) -> None:
    # far from the landmark, where a short search rotation cannot turn the beacons out of the field of view
    deadline = time.monotonic() + 40.0
    while True:
        t = graph.keep_walking(min_speed_mps=0.08)
        if t.y_m < -2.05:
            break
        assert time.monotonic() < deadline, "the robot never walked far from the landmark"
        if graph.state.latest().goal[1] > -2.1:
            graph.set_goal(FAR_GOAL)
        time.sleep(0.1)
    mark = graph.bus_mark()
    t_on = graph.fault("capture", True)
    try:
        t_estop, _ = graph.wait_mode(["emergency_stop"], 3.0, after=t_on)
        stop = graph.wait_bus(lambda f: f.received_s > t_on and is_stop(gp.StopReason.COMMANDED)(f), 3.0, mark,
                              "STOP for the emergency")
        t_rot, _ = graph.wait_mode(["emergency_rotate"], 3.0, after=t_estop)
        t_turning, _ = graph.truth.wait_for(lambda m: abs(m.turn_radps) > 0.15, 3.0, t_rot, "rotating in place")
        time.sleep(0.2)  # rotate a little (the condition under test)
    finally:
        t_off = graph.fault("capture", False)
    poses = graph.poses.timed(t_on + 0.15)
    seen = {p.status for a, p in poses if a < t_off}
    assert seen and not any(p.valid for a, p in poses if a < t_off)
    # every estimate says the landmark is not visible, or (a loaded machine: a frame or bearings late) that its
    # input is stale — never a pose
    stale = {STALE_FRAME, STALE_BEARINGS}
    assert seen & LANDMARK_NOT_SEEN and seen <= LANDMARK_NOT_SEEN | stale, (
        f"poses {seen}: not all mean 'landmark not visible' (or a stale input) to the supervisor")
    rotating = [m for a, m in graph.truth.timed(t_turning) if a < t_off]
    assert rotating and all(abs(m.forward_mps) < 0.02 for m in rotating), "rotation in place, no forward motion"
    moved = math.hypot(rotating[-1].x_m - rotating[0].x_m, rotating[-1].y_m - rotating[0].y_m)
    assert moved < 0.02, f"moved {moved:.3f} m while rotating in place"
    assert t_estop < t_rot, "emergency: stop first, then rotate"
    # back under control: TRACK with the default (short) controller, f2/f1 with the paper's or as its fallback
    t_f2, _ = graph.wait_mode(["track", "f2", "f1"], 20.0, after=t_off)
    graph.poses.wait_for(lambda p: p.valid, 5.0, t_off, "a valid pose after the occluder left")
    back = walks_again(graph, mark, t_off, "the occluder left")
    print(f"\nbeacons occluded: EMERGENCY_STOP {ms(t_estop - t_on)}, STOP on the bus {ms(stop.received_s - t_on)}, "
          f"EMERGENCY_ROTATE {ms(t_rot - t_on)} after the occlusion (emergency_after_s 0.5); poses {sorted(seen)}; "
          f"visible again -> track/f2/f1 {ms(t_f2 - t_off)}, GAIT_CMD walking {ms(back)}")


# ------------------------------------------------------------------------------------------------ CAN faults


def inject_error_frames(graph: Graph, error_class: int, duration_s: float, rate_hz: float = 20.0) -> threading.Thread:
    """A background thread putting error frames on the bus (udp_multicast carries them) for ``duration_s``."""
    assert graph.sniffer is not None
    link = graph.sniffer.link

    def run() -> None:
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            link.send_error_frame(error_class)
            time.sleep(1.0 / rate_hz)

    thread = threading.Thread(target=run, name="error-frames", daemon=True)
    thread.start()
    return thread


@pytest.mark.parametrize(("error_class", "fault"), [(CAN_ERR_CRTL, "BUS_ERRORS"), (CAN_ERR_BUSOFF, "BUS_OFF")])
def test_can_error_frames_and_bus_off_fault_the_driver_and_stop_the_robot(
    graph: Graph, error_class: int, fault: str
) -> None:
    if graph.spec.can.interface != "udp_multicast":
        pytest.skip("error frames can be injected only on udp_multicast (a vcan does not carry them)")
    mark = graph.bus_mark()
    graph.keep_walking(min_speed_mps=0.08)
    before = graph.status.latest().counters
    t_on = time.monotonic()
    burst = inject_error_frames(graph, error_class, 1.5)
    try:
        stop = graph.wait_bus(lambda f: f.received_s > t_on and is_stop(gp.StopReason.BUS_FAULT)(f), 3.0, mark,
                              "STOP (BUS_FAULT)")
        graph.status.wait_for(lambda d: d.state == "fault" and "BUS_ERRORS" in d.faults, 3.0, t_on,
                              "DriverStatus fault BUS_ERRORS")
        t_still, _ = graph.wait_still(3.0, after=t_on)
    finally:
        burst.join(timeout=5.0)
    errors = [f for f in graph.bus_frames(mark) if f.is_error_frame]
    t_last_error = errors[-1].received_s
    # From the error frame that puts the count over the limit in the window on, the driver stays in FAULT for
    # as long as the errors come. (Before that, a bus-off alone is cleared by the next MOTOR_STATUS heard —
    # the controller is evidently back on the bus — so a single bus-off gives one STOP, docs/can.md.)
    t_limit = errors[DRIVER.error_frame_limit].received_s
    no_walking_between(graph, mark, t_limit + 0.02, t_last_error)
    single_bus_off_walks = [f for f in graph.bus_frames(mark) if stop.received_s < f.received_s < t_limit
                            and is_walk_cmd(f)]
    statuses = graph.status.since(t_on)
    after = statuses[-1].counters
    assert after.get("error_frames", 0) - before.get("error_frames", 0) >= len(errors) - 2
    if fault == "BUS_OFF":
        assert after.get("bus_off_events", 0) > before.get("bus_off_events", 0)
    seen = sorted({f for d in statuses for f in d.faults})
    back = walks_again(graph, mark, t_last_error, "the errors stopped")
    print(f"\n{len(errors)} error frames (class {error_class:#05x}) in 1.5 s: STOP (BUS_FAULT) "
          f"{ms(stop.received_s - t_on)}, body still {ms(t_still - t_on)}; faults reported {seen}; "
          f"walking GAIT_CMD between the first STOP and error frame #{DRIVER.error_frame_limit + 1}: "
          f"{len(single_bus_off_walks)}; "
          f"last error -> GAIT_CMD walking {ms(back)} (error window {DRIVER.error_window_s} s)")


def test_full_transmit_buffer_enobufs_bounded_retries_and_the_motor_watchdog_stops_the_robot(graph: Graph) -> None:
    mark = graph.bus_mark()
    graph.keep_walking(min_speed_mps=0.08)
    before = graph.status.latest().counters.get("send_failures", 0)
    t_on = graph.fault("driver", True)
    try:
        _, status = graph.status.wait_for(
            lambda d: {"TX_BUFFER_FULL", "LINK_DOWN"} <= set(d.faults), 3.0, t_on, "TX_BUFFER_FULL and LINK_DOWN"
        )
        assert status.state == "fault"
        wd = graph.wait_bus(lambda f: f.received_s > t_on and motor_state(f) is gp.MotorState.WATCHDOG, 3.0, mark,
                            "the motor stack's WATCHDOG (nothing reaches it)")
        t_still, _ = graph.wait_still(3.0, after=t_on)
        time.sleep(max(0.0, t_on + 1.5 - time.monotonic()))  # the fault lasts 1.5 s (the condition under test)
        failing = graph.status.latest()
    finally:
        t_off = graph.fault("driver", False)
    silent = [f for f in graph.bus_frames(mark) if from_driver(f) and t_on + 0.1 < f.received_s < t_off]
    assert not silent, f"{len(silent)} driver frames reached the bus through a full transmit buffer"
    failures = failing.counters.get("send_failures", 0) - before
    bound = DRIVER.max_send_retries + 1 + math.ceil((t_off - t_on) * DRIVER.stop_repeat_hz) + 2
    assert 0 < failures <= bound, f"{failures} send attempts failed in {t_off - t_on:.2f} s (bound {bound})"
    assert failing.counters.get("link_down_events", 0) >= 1
    def command_frame(f: ReceivedFrame) -> bool:  # STOP or GAIT_CMD (DRIVER_HEARTBEAT may come first)
        return f.received_s > t_off and from_driver(f) and f.arbitration_id != gp.DRIVER_HEARTBEAT_ID

    first = graph.wait_bus(command_frame, 3.0, mark, "the driver's first frame after the buffer drained")
    assert is_stop(gp.StopReason.BUS_FAULT)(first), "STOP first when the link comes back"
    walk = graph.wait_bus(lambda f: f.received_s > t_off and is_walk_cmd(f), 5.0, mark, "walking GAIT_CMD again")
    assert walk.received_s - first.received_s >= DRIVER.send_fault_hold_s - 0.03, "stands for the hold first"
    walks_again(graph, mark, t_off, "the transmit buffer drained")
    print(f"\nENOBUFS for {t_off - t_on:.1f} s: {failures} failed sends (bound {bound}), "
          f"faults {list(failing.faults)}; "
          f"twin WATCHDOG {ms(wd.received_s - t_on)}, body still {ms(t_still - t_on)}; link back -> STOP "
          f"{ms(first.received_s - t_off)}, GAIT_CMD walking {ms(walk.received_s - t_off)}")


def test_motor_stack_heartbeat_lost_the_driver_stops_the_robot(graph: Graph) -> None:
    mark = graph.bus_mark()
    graph.keep_walking(min_speed_mps=0.08)
    before = graph.status.latest().counters.get("heartbeat_losses", 0)
    t_on = graph.fault("sim_robot", True)
    try:
        lost = graph.wait_bus(lambda f: f.received_s > t_on and is_stop(gp.StopReason.HEARTBEAT_LOST)(f), 3.0, mark,
                              "STOP (HEARTBEAT_LOST)")
        _, status = graph.status.wait_for(lambda d: "NO_HEARTBEAT" in d.faults, 3.0, t_on, "DriverStatus NO_HEARTBEAT")
        t_still, _ = graph.wait_still(3.0, after=t_on)
        time.sleep(max(0.0, t_still + 0.3 - time.monotonic()))  # silent a while longer (the condition under test)
        no_walking_between(graph, mark, lost.received_s, time.monotonic())
    finally:
        t_off = graph.fault("sim_robot", False)
    last_status = max(f.received_s for f in graph.bus_frames_since(t_on - 1.0)
                      if f.arbitration_id == gp.MOTOR_STATUS_ID and f.received_s < lost.received_s)
    assert graph.status.latest().counters.get("heartbeat_losses", 0) > before
    assert status.state == "fault"
    back = walks_again(graph, mark, t_off, "the heartbeat came back")
    print(f"\nmotor stack silent: STOP (HEARTBEAT_LOST) {ms(lost.received_s - last_status)} after its last "
          f"MOTOR_STATUS (heartbeat_timeout_s 0.1), body still {ms(t_still - t_on)}; heartbeat back -> GAIT_CMD "
          f"walking {ms(back)}")


# ------------------------------------------------------------------------------------------------ router


def test_router_restarted_every_process_reconnects_and_the_run_completes(graph: Graph) -> None:
    mark = graph.bus_mark()
    graph.keep_walking(min_speed_mps=0.08)
    goal = tuple(graph.state.latest().goal)
    outage: dict[str, float] = {}

    def while_down() -> None:  # with the router gone, the deadman stops the robot
        stop = graph.wait_bus(lambda f: is_stop(gp.StopReason.DEADMAN)(f), 3.0, mark, "STOP (DEADMAN), router down")
        outage["stop"] = stop.received_s
        standing = graph.wait_bus(lambda f: f.received_s > stop.received_s and motor_standing(f), 3.0, mark,
                                  "MOTOR_STATUS: stopped, measured speed ~0")
        outage["still"] = standing.received_s

    t_kill = graph.restart_router(down_s=ROUTER_DOWN_S, while_down=while_down)
    t_ready = time.monotonic()
    assert outage["stop"] > t_kill

    def all_alive() -> bool:
        names = set()
        for reply in graph.session.liveliness().get(keys.all_alive(ROBOT), timeout=1.0):
            if reply.ok is not None:
                names.add(keys.process_of_alive_key(ROBOT, str(reply.ok.key_expr)))
        return names >= set(PROCESSES)

    deadline = time.monotonic() + 20.0
    while not all_alive():
        assert time.monotonic() < deadline, "not every process holds its liveliness token at the new router"
        time.sleep(0.1)
    t_alive = time.monotonic()
    walk = graph.wait_bus(lambda f: f.received_s > t_ready and is_walk_cmd(f), 20.0, mark, "walking GAIT_CMD again")
    t_done, _ = graph.state.wait_for(lambda s: s.mode == "done" and tuple(s.goal) == goal, 60.0, t_ready,
                                     "the run completing after the router restart")
    _, final = graph.truth.wait_for(still, 5.0, t_done, "standing at the goal")
    assert distance(final, goal) < 0.1, (final, goal)
    print(f"\nrouter killed, restarted {ms(t_ready - t_kill)} later: STOP (DEADMAN) {ms(outage['stop'] - t_kill)} "
          f"and the motor stack measured the body still {ms(outage['still'] - t_kill)} after the kill; "
          f"all {len(PROCESSES)} processes alive again {ms(t_alive - t_ready)} and GAIT_CMD walking "
          f"{ms(walk.received_s - t_ready)} after the new router was ready; done at the goal "
          f"{t_done - t_ready:.1f} s later, {distance(final, goal) * 100:.1f} cm from it")


# ------------------------------------------------------------------------------------------- hostile input


def _hostile_payloads(stream: keys.Stream, rng: np.random.Generator) -> list[bytes]:
    """Malformed, truncated, oversized, wrong-version, wrong-type, NaN and replayed payloads for one key."""
    valid = msgspec.msgpack.encode({"type": stream.message.__name__, "version": 1, "source": "intruder"})
    out = [
        b"",
        b"\xc1",  # a byte MessagePack never uses
        bytes(rng.integers(0, 256, 64, dtype=np.uint8)),
        valid[: len(valid) // 2],
        b"\x91" * 4096,  # deeply nested arrays
        b"\x00" * (stream.message.max_size + 1),
        msgspec.msgpack.encode({"type": "Health", "version": 1}),
        msgspec.msgpack.encode({"type": stream.message.__name__, "version": 999}),
    ]
    if stream is keys.GAIT_COMMAND:  # a forged, walking command with NaN, then a stale replayed one
        base = {"type": "GaitCommand", "version": 1, "source": "supervisor", "epoch_ns": 1, "seq": 1,
                "stamp_ns": 1, "speed_level": 3, "forward_mps": float("nan"), "turn_radps": 0.0}
        out.append(msgspec.msgpack.encode(base))
        out.append(msgspec.msgpack.encode({**base, "forward_mps": 0.3}))
    return out


def test_hostile_input_on_every_subscribed_key_crashes_nothing_and_never_drives(graph: Graph) -> None:
    graph.keep_walking(timeout_s=30.0)
    streams = sorted({s for p in keys.PROCESSES.values() for s in p.subscribes if "{process}" not in s.suffix},
                     key=lambda s: s.suffix)
    rng = np.random.default_rng(5)
    mark = graph.bus_mark()
    t0 = time.monotonic()
    graph.pause("supervisor")  # no legitimate commands: anything walking on the bus would be forged
    try:
        stop = graph.wait_bus(is_stop(), 1.0, mark, "deadman STOP with the supervisor paused")
        sent = 0
        for _ in range(3):
            for stream in streams:
                for payload in _hostile_payloads(stream, rng):
                    graph.session.put(stream.key(ROBOT), payload)
                    sent += 1
            time.sleep(0.05)
        time.sleep(0.3)  # the attack's aftermath (the condition under test): still nothing walks 0.3 s later
        no_walking_between(graph, mark, stop.received_s, time.monotonic())
        assert not graph.exited(), f"a process died under hostile input: {graph.exited()}"
        print(f"\nhostile input: {sent} payloads on {len(streams)} keys in {time.monotonic() - t0:.1f} s; "
              "no process died, no walking frame on the bus")
    finally:
        graph.resume("supervisor")
    walks_again(graph, mark, time.monotonic(), "hostile input")
