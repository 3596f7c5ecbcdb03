# ruff: noqa: F811  (pytest fixtures are imported from tests.fixtures.zenoh_net and used as arguments)
"""``rhex-servo telemetry`` as a process: streams published over zenoh end up in a valid, bounded .rrd.

A publisher in the test floods every stream faster than telemetry's limits (frames at 60 Hz, state at
100 Hz); telemetry records to a file and serves a live viewer; after SIGTERM the file passes
``rerun rrd verify``, holds every entity, at most ``image_rate_hz`` images and ``entity_rate_hz`` samples
per entity and second, and the configuration it was made with. Without a sink it refuses to start (exit 2).
"""

from __future__ import annotations

import json
import socket
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from runtime import keys
from runtime.config import load_config
from runtime.node import Node
from tests.fixtures.zenoh_net import (  # noqa: F401  (fixtures)
    free_port,
    node_config,
    router,
    spawn,
    wait_until,
    zenoh_port,
)

pytestmark = pytest.mark.integration

FLOOD_S = 3.0
IMAGE_RATE_HZ = 5.0
ENTITY_RATE_HZ = 10.0


def rows_per_entity(rrd: Path) -> Counter[str]:
    from rerun.chunk import RrdReader

    rows: Counter[str] = Counter()
    for chunk in RrdReader(str(rrd)).stream():
        rows[chunk.entity_path] += chunk.num_rows
    return rows


def text_of(rrd: Path, entity: str) -> str:
    from rerun.chunk import RrdReader

    out = []
    for chunk in RrdReader(str(rrd)).stream():
        if chunk.entity_path == entity:
            batch = chunk.to_record_batch()
            for name in batch.column_names:
                if name.endswith(":text"):  # TextLog:text, TextDocument:text
                    out.append(str(batch.column(name).to_pylist()))
    return "\n".join(out)


def flood(cfg_path: Path, seconds: float) -> dict[str, int]:
    """Publish every stream telemetry logs, faster than its limits; returns how many of each were sent."""
    cfg = load_config(cfg_path)
    sent: Counter[str] = Counter()
    img = np.zeros((cfg.camera.height_px, cfg.camera.width_px, 3), np.uint8)
    img[200:280, 150:190] = (0, 0, 255)
    with Node("sim_robot", cfg, handle_signals=False) as node:
        pubs = {s: node.publisher(s) for s in (keys.CAMERA_FRAME, keys.BEARINGS, keys.POSE, keys.CONTROL_STATE)}
        pubs.update({s: node.publisher(s) for s in (keys.GAIT_COMMAND, keys.DRIVER_STATUS, keys.SIM_TRUTH)})
        node.ready()
        t_end = time.monotonic() + seconds
        k = 0
        while time.monotonic() < t_end:
            now = time.monotonic_ns()
            x, y, th = 0.3 - 0.001 * k, -2.8 + 0.003 * k, 0.05
            if k % 2 == 0:  # 50 Hz
                f = pubs[keys.CAMERA_FRAME].publish(
                    width=img.shape[1], height=img.shape[0], capture_stamp_ns=now, data=img.tobytes()
                )
                pubs[keys.BEARINGS].publish(
                    status="OK",
                    zeta=(1.8, 1.57, 1.3),
                    centroids_px=((170.0, 240.0), (320.0, 240.0), (470.0, 240.0)),
                    frame_seq=f.seq,
                    frame_stamp_ns=now,
                )
                pubs[keys.POSE].publish(
                    valid=True,
                    status="OK",
                    x_m=x,
                    y_m=y,
                    theta_rad=th,
                    bearings_seq=k,
                    bearings_stamp_ns=now,
                    frame_stamp_ns=now,
                )
                pubs[keys.SIM_TRUTH].publish(x_m=x, y_m=y, theta_rad=th, visible=(True, True, k % 40 != 0))
                sent["frames"] += 1
            mode = "f2" if k < 100 else "f1"
            pubs[keys.CONTROL_STATE].publish(
                mode=mode,
                phi=0.5 / (k + 1),
                xi=0.3,
                sigma=0.1,
                u_forward_mps=0.2,
                u_turn_radps=0.1,
                goal=(0.0, -1.6, 0.0),
                zeta_goal=(1.87, 1.57, 1.27),
                switches=int(k >= 100),
                pose_seq=k,
                frame_stamp_ns=now,
            )
            pubs[keys.GAIT_COMMAND].publish(speed_level=2, forward_mps=0.2, turn_radps=0.1, frame_stamp_ns=now)
            pubs[keys.DRIVER_STATUS].publish(
                state="active" if k < 150 else "deadman",
                last_sent_forward_mps=0.2,
                last_sent_turn_radps=0.1,
                last_sent_stop=False,
                command_age_s=0.01,
                sends=((k, now - 6_000_000, now),),  # the CAN leg: this command's frame went out 6 ms after capture
            )
            sent["states"] += 1
            k += 1
            time.sleep(0.01)  # pacing the flood, ~100 Hz
    return dict(sent)


def test_recording_is_valid_complete_and_rate_limited(router, node_config, spawn, tmp_path: Path) -> None:
    rrd = tmp_path / "telemetry.rrd"
    grpc = free_port()
    tel = spawn(
        "telemetry",
        [
            "telemetry",
            "--record",
            str(rrd),
            "--serve",
            "--grpc-port",
            str(grpc),
            "--config",
            str(node_config),
            "--set",
            f"telemetry.image_rate_hz={IMAGE_RATE_HZ}",
            "--set",
            f"telemetry.entity_rate_hz={ENTITY_RATE_HZ}",
        ],
    )
    tel.wait_ready(30)
    events = {e["event"]: e for e in tel.log_events()}
    assert events["live viewer"]["url"] == f"rerun+http://127.0.0.1:{grpc}/proxy"
    with socket.create_connection(("127.0.0.1", grpc), timeout=5):
        pass  # a viewer can connect to the gRPC server
    t0 = time.monotonic()
    sent = flood(node_config, FLOOD_S)
    span_s = time.monotonic() - t0
    assert tel.stop() == 0, tel.stderr()
    rerun = Path(sys.executable).with_name("rerun")
    import subprocess

    verify = subprocess.run([str(rerun), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=120)
    assert verify.returncode == 0, verify.stdout + verify.stderr
    rows = rows_per_entity(rrd)
    for entity in (
        "/camera/image",
        "/camera/blobs",
        "/world/landmark",
        "/world/goal",
        "/world/truth/pose",
        "/world/truth/path",
        "/world/estimate/pose",
        "/plots/phi",
        "/plots/mode",
        "/plots/command/forward_mps",
        "/plots/driver/sent_forward_mps",
        "/plots/latency/command_ms",
        "/plots/latency/can_ms",
        "/plots/latency/budget_ms",
        "/log/events",
        "/config/robot",
        "/config/calibration",
    ):
        assert rows[entity] > 0, f"{entity} missing: {sorted(rows)}"
    # bounded: the flood sent ~50 frames/s and ~100 states/s; the recording keeps what the limits allow
    assert sent["frames"] > 2 * IMAGE_RATE_HZ * FLOOD_S
    assert rows["/camera/image"] <= IMAGE_RATE_HZ * span_s + 2
    assert rows["/plots/phi"] <= ENTITY_RATE_HZ * span_s + 2
    # latency at full rate: every command's CAN leg is logged, not rate-limited like the other plots
    assert rows["/plots/latency/can_ms"] > 2 * ENTITY_RATE_HZ * span_s, rows["/plots/latency/can_ms"]
    assert rows["/world/truth/path"] <= span_s + 2  # trajectories are re-logged at 1 Hz
    # mode changes and driver state changes are events, each logged once
    log = text_of(rrd, "/log/events")
    assert log.count("mode f2 → f1") == 1 and log.count("driver active → deadman") == 1
    # the configuration the recording was made with, logged once (static)
    assert rows["/config/robot"] == 1
    robot = text_of(rrd, "/config/robot")
    assert str(node_config) in robot and '"id": "test"' in robot
    print(f"\ntelemetry: sent {sent}, recorded rows {dict(rows)}")


def test_telemetry_without_a_sink_refuses_to_start(router, node_config, spawn) -> None:
    tel = spawn("telemetry", ["telemetry", "--config", str(node_config)])
    assert tel.wait(30) == 2
    errors = [e for e in tel.log_events() if e.get("level") == "error"]
    assert any("nothing to log to" in json.dumps(e) for e in errors), tel.stderr()
