"""A replay can never drive a real robot: frames played back from a recording are marked ``replayed``, the mark
travels through vision, pose and the supervisor to the gait command, and the driver refuses marked commands
unless its bus is the simulated backend. Each stage runs the core its process runs, with the real messages."""

from __future__ import annotations

import dataclasses
from dataclasses import replace
from pathlib import Path

import cv2
import msgspec
import numpy as np
import pytest

from control.pose_estimate import estimate
from drivers.camera_sources import open_camera
from drivers.can_bus import CanBusConfig
from drivers.gait_driver import CommandRejection, GaitDriverCore
from runtime import netns
from runtime.config import load_config
from runtime.messages import Bearings, CameraFrame, GaitCommand, PoseEstimate, decode, encode
from runtime.processes import wiring
from runtime.processes.driver_node import command_input
from runtime.processes.supervisor import core_for
from vision.report import bearings_fields

CFG = load_config(None)
START = (0.3, -2.6, 0.1)
T0 = 10**12


def header(seq: int, stamp_ns: int) -> dict[str, object]:
    return {"source": "test", "epoch_ns": 1, "seq": seq, "stamp_ns": stamp_ns}


def replayed_command(tmp_path: Path, frame_source: str) -> GaitCommand:
    """One pass of a frame through capture → vision → pose → supervisor, as the processes do it."""
    renderer = wiring.renderer_factory(CFG)()
    folder = tmp_path / "recording"
    folder.mkdir()
    assert cv2.imwrite(str(folder / "frame_000.png"), renderer.render(START).image)
    settings = dataclasses.replace(wiring.capture_settings(CFG, frame_source), replay_path=str(folder))
    with open_camera(settings) as camera:
        frame = camera.read()
    msg = decode(
        encode(
            CameraFrame(
                **header(0, T0),
                width=frame.width,
                height=frame.height,
                capture_stamp_ns=T0,
                data=frame.image.tobytes(),
                replayed=frame.replayed,
            )
        ),
        CameraFrame,
    )
    pipeline, _, _ = wiring.beacon_pipeline(CFG)
    image = np.frombuffer(msg.data, dtype=np.uint8).reshape(msg.height, msg.width, 3)
    fields = bearings_fields(pipeline(image), msg.seq, msg.capture_stamp_ns, replayed=msg.replayed)
    bearings = decode(encode(Bearings(**header(0, T0 + 1000), **fields)), Bearings)
    assert bearings.status == "OK", bearings
    pose_fields = estimate(bearings, wiring.landmark(CFG), T0 + 2000, CFG.pose.max_bearings_age_s)
    pose = decode(encode(PoseEstimate(**header(0, T0 + 2000), **pose_fields)), PoseEstimate)
    assert pose.valid
    core = core_for(CFG)
    core.settings = replace(core.settings, path_query_latency_s=0.0, path_build_latency_s=0.0)  # paths at once
    core.set_plan(core.plan_goal(pose=tuple(CFG.supervisor.goal)))
    asked = core.step(pose, T0 + 3000)
    assert asked.command["stop"] and asked.command["replayed"], "standing for the path: still marked"
    step = core.step(pose, T0 + 4000)
    command = decode(encode(GaitCommand(**header(0, T0 + 4000), **step.command)), GaitCommand)
    assert not command.stop and (command.speed_level or command.turn_radps), "the supervisor wants to move"
    return command


def test_frames_played_back_are_marked_and_the_mark_reaches_the_gait_command(tmp_path: Path) -> None:
    command = replayed_command(tmp_path, "replay")
    assert command.replayed


@pytest.mark.parametrize(
    ("interface", "channel", "accepted"),
    [("socketcan", "can0", False), ("pcan", "PCAN_USBBUS1", False), ("virtual", "sim", True)],
)
def test_the_driver_refuses_a_replayed_command_unless_its_bus_is_simulated(
    tmp_path: Path, interface: str, channel: str, accepted: bool
) -> None:
    command = replayed_command(tmp_path, "replay")
    cfg = load_config(None, [f"driver.can_interface={interface}", f"driver.can_channel={channel}"])
    config = wiring.gait_driver_config(cfg)
    now = command.stamp_ns / 1e9
    verdict = GaitDriverCore(config, now).on_command(command_input(command), now)
    assert verdict.accepted is accepted
    if not accepted:
        assert verdict.reason is CommandRejection.REPLAYED
        live = msgspec.structs.replace(command, replayed=False, seq=command.seq + 1)
        assert GaitDriverCore(config, now).on_command(command_input(live), now).accepted  # the mark alone refuses


def test_which_buses_count_as_the_simulated_backend(monkeypatch: pytest.MonkeyPatch) -> None:
    def bus(interface: str, channel: str) -> CanBusConfig:
        return CanBusConfig(interface=interface, channel=channel)

    assert wiring.simulated_bus(bus("virtual", "x"))
    assert wiring.simulated_bus(bus("socketcan", "vcan0"))
    assert not wiring.simulated_bus(bus("socketcan", "can0"))
    monkeypatch.setattr(netns, "in_private_netns", lambda: False)
    assert not wiring.simulated_bus(bus("udp_multicast", "239.74.163.2"))  # a motor stack on ethernet may use it
    monkeypatch.setattr(netns, "in_private_netns", lambda: True)
    assert wiring.simulated_bus(bus("udp_multicast", "239.74.163.2"))  # up --sim and the tests
