# ruff: noqa: F811  (pytest fixtures are imported from tests.fixtures.zenoh_net and used as arguments)
"""The wrapped processes as separate OS processes over zenoh and a real python-can bus.

* router + sim-robot + capture (sim) + vision + pose: an independent zenoh session sees valid PoseEstimates
  within 2 cm / 1° of SimTruth; when capture stalls (SIGSTOP) the pose turns invalid with a staleness
  reason and comes back when it resumes.
* router + sim-robot + driver: GaitCommands published over zenoh move the twin; when they stop, the driver's
  deadman puts STOP (DEADMAN) on the bus and the twin stands; malformed and stale commands are rejected and
  counted.
* configuration errors exit 2 naming the field; ``rhex-servo pose`` dispatches between tool and process.

Zenoh: a router on a free tcp/127.0.0.1 port, multicast scouting off. CAN: vcan0, or udp_multicast inside the
private network namespace the test session runs in (tests/conftest.py). Every child is stopped by PID at
teardown (a SIGSTOPped one is continued first); every wait is bounded. Run with ``-s`` for the figures.
"""

from __future__ import annotations

import math
import os
import signal
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from drivers import gait_protocol as gp
from drivers.can_bus import CanBusConfig
from runtime import keys
from runtime.cli import main as cli_main
from runtime.config import load_config
from runtime.harness.graph import Recorder
from runtime.messages import GaitCommand, encode
from runtime.node import EXIT_CONFIG, Node
from runtime.pubsub import wait_matched
from tests.fixtures.zenoh_net import (  # noqa: F401  (fixtures)
    Child,
    client_session,
    router,
    spawn,
    test_config_text,
    wait_until,
    zenoh_port,
)

pytestmark = pytest.mark.integration

ROBOT = "test"
START = (0.3, -1.8, 0.1)


@pytest.fixture
def node_config(tmp_path: Path, zenoh_port: int, can_bus_config: CanBusConfig) -> Path:
    """robot.toml for this test: router on zenoh_port, the test CAN bus, the start pose."""
    port = can_bus_config.options.get("port", 43113)
    extra = f"""
[driver]
can_interface = "{can_bus_config.interface}"
can_channel = "{can_bus_config.channel}"
can_port = {port}

[sim_robot]
start = [{START[0]}, {START[1]}, {START[2]}]
"""
    path = tmp_path / "robot.toml"
    path.write_text(test_config_text(zenoh_port, ROBOT, extra))
    return path


def _start(spawn: Callable[..., Child], node_config: Path, *commands: list[str]) -> list[Child]:
    children = [spawn(cmd[0], [*cmd, "--config", str(node_config)]) for cmd in commands]
    for c in children:
        c.wait_ready(timeout_s=20.0)
    return children


def _angle(a: float) -> float:
    return math.remainder(a, 2 * math.pi)


def _ms(values: list[float]) -> str:
    s = sorted(values)
    return f"median {statistics.median(s) * 1e3:.1f} ms, p95 {s[int(0.95 * (len(s) - 1))] * 1e3:.1f} ms (n={len(s)})"


# ------------------------------------------------------------------------------------------------ tests


def test_sim_camera_vision_pose_track_the_truth_and_go_invalid_when_capture_stalls(
    router, node_config, spawn, client_session
) -> None:
    observer = client_session()
    truth = Recorder(observer, keys.SIM_TRUTH)
    poses = Recorder(observer, keys.POSE)
    bearings = Recorder(observer, keys.BEARINGS)
    frames = Recorder(observer, keys.CAMERA_FRAME)
    children = _start(spawn, node_config, ["sim-robot"], ["capture", "--source", "sim"], ["vision"], ["pose"])
    capture = children[1]
    try:
        # valid poses, each compared with the truth whose stamp is its frame's capture stamp
        wait_until(lambda: sum(p.valid for p in poses.since()) >= 40, 20.0, "40 valid poses")
        by_stamp = {t.stamp_ns: t for t in truth.since()}
        valid = [p for p in poses.since() if p.valid]
        matched = [(p, by_stamp[p.frame_stamp_ns]) for p in valid if p.frame_stamp_ns in by_stamp]
        assert len(matched) >= 0.9 * len(valid), "each frame is rendered from a published truth sample"
        pos_err = [math.hypot(p.x_m - t.x_m, p.y_m - t.y_m) for p, t in matched]
        head_err = [abs(_angle(p.theta_rad - t.theta_rad)) for p, t in matched]
        assert max(pos_err) < 0.02, f"position error up to {max(pos_err):.4f} m"
        assert max(head_err) < math.radians(1.0), f"heading error up to {math.degrees(max(head_err)):.3f} deg"
        assert all(t.visible == (True, True, True) for _, t in matched)
        f_by_seq = {f.seq: f for f in frames.since()}
        hop_render = [(f.stamp_ns - f.capture_stamp_ns) / 1e9 for f in f_by_seq.values()]
        hop_vision = [(b.stamp_ns - f_by_seq[b.frame_seq].stamp_ns) / 1e9 for b in bearings.since()
                      if b.status == "OK" and b.frame_seq in f_by_seq]
        hop_pose = [(p.stamp_ns - p.bearings_stamp_ns) / 1e9 for p in valid]
        frame_to_pose = [(p.stamp_ns - p.frame_stamp_ns) / 1e9 for p in valid]
        print(f"\npose vs truth: position error median {statistics.median(pos_err) * 100:.2f} cm, "
              f"max {max(pos_err) * 100:.2f} cm; heading median {math.degrees(statistics.median(head_err)):.3f} deg"
              f"\ntruth stamp -> rendered frame published (capture): {_ms(hop_render)}"
              f"\nframe published -> bearings published (vision): {_ms(hop_vision)}"
              f"\nbearings published -> pose published (pose): {_ms(hop_pose)}"
              f"\ntruth stamp (sim frame capture) -> pose published: {_ms(frame_to_pose)}")

        # capture stalls: the pose turns invalid with a staleness reason, without numbers
        os.kill(capture.pid, signal.SIGSTOP)
        stopped = time.monotonic()
        try:
            t_invalid, first = poses.wait_for(
                lambda p: not p.valid and p.status in ("STALE_FRAME", "STALE_BEARINGS"), 3.0, after=stopped,
                what="an invalid pose after capture stalled",
            )
            # Observe the stall for 0.5 s (the condition under test, not a synchronisation). From 0.3 s after
            # the stop, no input can be fresh any more: a frame is used ≤ 0.1 s after capture, bearings ≤ 0.1 s
            # after publication, so a late frame from before the stop cannot give a valid pose either.
            time.sleep(max(0.0, stopped + 0.8 - time.monotonic()))
            during = poses.since(stopped + 0.3)
            assert during and not any(p.valid for p in during), "no valid pose while the camera is stalled"
            assert all(p.x_m is None and p.theta_rad is None for p in during)
            assert {p.status for p in during} <= {"STALE_FRAME", "STALE_BEARINGS"}
            print(f"capture SIGSTOP -> first invalid pose ({first.status}): {(t_invalid - stopped) * 1e3:.0f} ms")
        finally:
            os.kill(capture.pid, signal.SIGCONT)
        resumed = time.monotonic()
        t_back, _ = poses.wait_for(lambda p: p.valid, 10.0, after=resumed, what="a valid pose after resuming")
        print(f"capture SIGCONT -> valid pose again: {(t_back - resumed) * 1e3:.0f} ms")
        for child in reversed(children):  # SIGTERM: each stops cleanly with exit code 0
            assert child.stop() == 0, child.stderr()[-2000:]
    finally:
        capture.signal(signal.SIGCONT)  # a stopped child would not see the SIGTERM of the teardown


def test_gait_commands_over_zenoh_move_the_twin_and_silence_ends_in_deadman_stop(
    router, node_config, spawn, client_session, can_sniffer
) -> None:
    observer = client_session()
    truth = Recorder(observer, keys.SIM_TRUTH)
    status = Recorder(observer, keys.DRIVER_STATUS)
    health = Recorder(observer, keys.HEALTH, process="driver")
    _twin, driver = _start(spawn, node_config, ["sim-robot"], ["driver"])
    status.wait_for(lambda s: s.heartbeat_age_s is not None and "NO_HEARTBEAT" not in s.faults, 10.0,
                    what="the driver hearing the motor stack")
    command_key = keys.GAIT_COMMAND.key(ROBOT)
    probe = observer.declare_publisher(command_key)  # the observer's puts leave once it knows the driver's subscription
    try:
        wait_matched(probe, 5.0, "the driver's subscription, seen by the observer")
    finally:
        probe.undeclare()

    # garbage and a stale command are rejected by the driver's Receiver (and the robot does not move)
    # (one at a time: the command subscription keeps only the newest sample, so a second one put at once
    # would overwrite the first before the driver takes it)
    observer.put(command_key, b"\xc1 not msgpack")
    health.wait_for(lambda h: h.counters.get("drive/command.malformed", 0) >= 1, 5.0,
                    what="driver Health counting the malformed command")
    now = time.monotonic_ns()
    stale = GaitCommand(source="intruder", seq=1, epoch_ns=now, stamp_ns=now - 2_000_000_000, speed_level=3,
                        forward_mps=0.3, turn_radps=0.0)
    observer.put(command_key, encode(stale))
    health.wait_for(lambda h: h.counters.get("drive/command.stale", 0) >= 1, 5.0,
                    what="driver Health counting the stale command")
    assert status.since()[-1].state == "idle"

    start_truth = truth.since()[-1]
    with Node("supervisor", load_config(node_config), handle_signals=False, health=False) as supervisor:
        pub = supervisor.publisher(keys.GAIT_COMMAND)
        pub.wait_matched(5.0, "the driver's subscription")
        t_end = time.monotonic() + 1.5
        while time.monotonic() < t_end:
            last_command = pub.publish(speed_level=2, forward_mps=0.2, turn_radps=0.1)
            time.sleep(1 / 30)
        last_sent = last_command.stamp_ns / 1e9  # the monotonic clock the sniffer stamps frames with
        last_index = can_sniffer.count()
    moving = truth.since()[-1]
    travelled = math.hypot(moving.x_m - start_truth.x_m, moving.y_m - start_truth.y_m)
    assert travelled > 0.15, f"the twin walked {travelled:.3f} m in 1.5 s at 0.2 m/s"
    assert moving.theta_rad > start_truth.theta_rad + 0.05, "and turned counter-clockwise"
    assert any(s.state == "active" and s.last_sent_forward_mps == pytest.approx(0.2) for s in status.since())

    # silence: the deadman puts STOP (DEADMAN) on the bus and the twin stands still
    def deadman_stop(f: Any) -> bool:
        return f.arbitration_id == gp.STOP_ID and gp.decode(f.arbitration_id, f.data).reason is gp.StopReason.DEADMAN

    stop_frame = can_sniffer.wait_for(deadman_stop, 3.0, start=last_index)
    assert stop_frame is not None, "no STOP (DEADMAN) on the bus after the commands stopped"
    _, dead = status.wait_for(lambda s: s.state == "deadman", 3.0, after=last_sent, what="DriverStatus deadman")
    assert dead.last_sent_stop and dead.last_sent_forward_mps == 0.0
    assert dead.counters.get("deadman_trips", 0) >= 1
    wait_until(lambda: abs(truth.since()[-1].forward_mps) < 0.005, 3.0, "the twin to stand still")
    # SIGTERM: the driver exits 0 and its last word on the bus is STOP (SHUTDOWN)
    before_exit = can_sniffer.count()
    assert driver.stop() == 0, driver.stderr()[-2000:]

    def shutdown_stop(f: Any) -> bool:
        return f.arbitration_id == gp.STOP_ID and gp.decode(f.arbitration_id, f.data).reason is gp.StopReason.SHUTDOWN

    assert can_sniffer.wait_for(shutdown_stop, 2.0, start=before_exit) is not None
    latency_ms = (stop_frame.received_s - last_sent) * 1e3
    print(f"\nlast GaitCommand published -> STOP (DEADMAN) on the bus: {latency_ms:.0f} ms"
          f" (deadman_timeout_s = {load_config(node_config).driver.deadman_timeout_s})")


def test_bad_configuration_exits_2_naming_the_field(router, node_config, spawn) -> None:
    capture = spawn("capture", ["capture", "--source", "gopro", "--config", str(node_config)])
    vision = spawn("vision", ["vision", "--config", str(node_config),
                              "--set", "vision.camera_calibration_path=/nonexistent/camera.yaml"])
    replay = spawn("capture", ["capture", "--source", "replay", "--config", str(node_config),
                               "--set", "capture.replay_path=/nonexistent/recording"])
    assert capture.wait(20.0) == EXIT_CONFIG
    assert "capture.source: unknown camera source 'gopro'" in capture.stderr()
    assert vision.wait(20.0) == EXIT_CONFIG
    assert "vision.camera_calibration_path" in vision.stderr() and "/nonexistent/camera.yaml" in vision.stderr()
    assert replay.wait(20.0) == EXIT_CONFIG
    assert "capture.replay_path = '/nonexistent/recording': no such file or folder" in replay.stderr()


def test_pose_command_dispatches_between_tool_and_process(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        cli_main(["pose", "--camera", "camera.yaml"])
    assert e.value.code == 2 and "belong to the offline tool" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        cli_main(["pose", "image.png", "--camera", "camera.yaml"])
    assert e.value.code == 2 and "required with IMAGE: --colors, --landmark" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        cli_main(["pose", "image.png", "--camera", "c.yaml", "--colors", "c.npz", "--landmark", "0.5,0.5,1.5",
                  "--duration", "3"])
    assert e.value.code == 2 and "--duration belong to the pose process" in capsys.readouterr().err



# ------------------------------------------------------------------------------------------------ pure parts
# (in-process and fast: the per-message functions the processes above are made of)


def _header(stamp_ns: int) -> dict[str, Any]:
    return {"source": "vision", "seq": 7, "epoch_ns": 1, "stamp_ns": stamp_ns}


def test_pose_estimate_is_valid_only_from_fresh_ok_invertible_bearings() -> None:
    from control.camera_map import LINEAR_LANDMARK, camera_map
    from control.pose_estimate import estimate
    from runtime.messages import Bearings, PoseEstimate

    now = 10_000_000_000
    zeta = tuple(float(z) for z in camera_map(START, LINEAR_LANDMARK))
    ok = Bearings(**_header(now - 20_000_000), status="OK", zeta=zeta, frame_seq=3, frame_stamp_ns=now - 30_000_000)
    fields = estimate(ok, LINEAR_LANDMARK, now, 0.1)
    assert fields["valid"] and fields["status"] == "OK"
    assert math.hypot(fields["x_m"] - START[0], fields["y_m"] - START[1]) < 1e-9
    assert fields["frame_stamp_ns"] == now - 30_000_000 and fields["bearings_seq"] == 7
    cases = {
        "STALE_BEARINGS": (ok, now + 90_000_000),  # 110 ms old when used
        "MISSING_BEACON": (Bearings(**_header(now), status="MISSING_BEACON", frame_seq=3, frame_stamp_ns=now), now),
        "STALE_FRAME": (Bearings(**_header(now), status="STALE_FRAME", frame_seq=3, frame_stamp_ns=now), now),
        # ζ₁ < ζ₂ < ζ₃: seen from behind the landmark, no pose in front of it produces these
        "NOT_INVERTIBLE": (Bearings(**_header(now), status="OK", zeta=(1.2, 1.5, 1.9), frame_seq=3,
                                    frame_stamp_ns=now), now),
    }
    for status, (bearings, at) in cases.items():
        out = estimate(bearings, LINEAR_LANDMARK, at, 0.1)
        assert out["status"] == status and not out["valid"] and "x_m" not in out, (status, out)
        encode(PoseEstimate(**_header(at), **out))  # a valid message: invalid poses carry no numbers
    encode(PoseEstimate(**_header(now), **fields))


def test_driver_status_and_commands_map_onto_the_messages() -> None:
    from drivers import gait_protocol as gp
    from drivers.can_bus import ReceivedFrame
    from drivers.gait_driver import FrameKind, GaitDriverConfig, GaitDriverCore
    from runtime.messages import DriverStatus as DriverStatusMessage
    from runtime.processes.driver_node import command_input, flatten_counters, status_fields

    core = GaitDriverCore(GaitDriverConfig(), 100.0)
    fields = status_fields(core.status(100.0))
    assert fields["state"] == "fault" and "NO_HEARTBEAT" in fields["faults"]  # no motor stack heard yet
    assert fields["last_sent_stop"] and fields["command_age_s"] is None
    assert fields["counters"]["frames_sent.STOP"] == 0 and all(isinstance(v, int) for v in fields["counters"].values())
    encode(DriverStatusMessage(**_header(1), **fields))
    assert fields["sends"] == ()
    # the CAN leg: a command decided on a frame captured at 100.10 s, first on the bus at 100.16 s
    core = GaitDriverCore(GaitDriverConfig(use_source_stamp=False), 100.0)
    heard = gp.encode(gp.MotorStatusFrame(gp.MotorState.STANDING, gp.GaitMode.STAND, 0.0, 0.0, 0, 0))
    core.on_frame(ReceivedFrame(heard.arbitration_id, heard.data), 100.1)  # the motor stack is there
    msg = GaitCommand(**_header(1), speed_level=2, forward_mps=0.2, turn_radps=0.0, frame_stamp_ns=100_100_000_000)
    assert core.on_command(command_input(msg), 100.15).accepted
    out = core.poll(100.16)
    assert out is not None and out.kind is FrameKind.GAIT_CMD and out.command_seq == msg.seq
    core.on_sent(out, 100.16)
    while (more := core.poll(100.17)) is not None:
        core.on_sent(more, 100.17)  # a heartbeat, not a put of the command: not counted
    sends = status_fields(core.status(100.18))["sends"]
    assert sends == ((msg.seq, 100_100_000_000, 100_160_000_000),)
    encode(DriverStatusMessage(**_header(1), **status_fields(core.status(100.18))))
    nested = {"a": {"b": 2, "c": {"d": 3}}, "e": 1.5, "f": True, "g": 4}
    assert flatten_counters(nested) == {"a.b": 2, "a.c.d": 3, "g": 4}
    msg = GaitCommand(source="supervisor", seq=9, stamp_ns=2_500_000_000, speed_level=-1, forward_mps=-0.1,
                      turn_radps=0.2)
    cmd = command_input(msg)
    assert (cmd.forward_mps, cmd.turn_radps, cmd.stop, cmd.seq, cmd.stamp_s) == (-0.1, 0.2, False, 9, 2.5)


def test_sim_truth_visibility_follows_the_camera() -> None:
    from runtime.processes import wiring
    from sim_backend.truth import beacons_visible

    cfg = load_config()
    camera, beacons = wiring.camera_model(cfg), wiring.beacon_points(cfg)
    assert beacons_visible(camera, beacons, START, 0.0, 0.0) == (True, True, True)
    assert beacons_visible(camera, beacons, (START[0], START[1], math.pi), 0.0, 0.0) == (False, False, False)
    # turned left by 26° (half field of view 31.6°): beacon 3, 17° right of ahead, leaves the image; b2 stays
    assert beacons_visible(camera, beacons, (0.0, -1.6, 0.45), 0.0, 0.0) == (True, True, False)
    # a strong pitch puts the beacons' centres below the image
    assert beacons_visible(camera, beacons, START, 0.6, 0.0) == (False, False, False)
