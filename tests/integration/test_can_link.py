"""Driver and motor-stack twin as two OS processes on a real python-can bus, watched by a sniffer.

The bus is vcan0 (socketcan) where the kernel has it, else python-can's udp_multicast inside the private
network namespace that tests/conftest.py re-executes the session in. Commands reach the driver process
(``rhex-servo driver --stdin``) as JSON lines on its stdin; the twin prints its ground truth as JSON lines;
a third bus object in this process records every frame with its arrival time on this host's monotonic clock
(shared by all processes).
"""

from __future__ import annotations

import os
import shutil
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any

import cantools
import pytest

from drivers import gait_protocol as gp
from drivers.can_bus import CanBusConfig, ReceivedFrame, bus_config_to_args
from runtime import netns
from runtime.config import load_config
from sim_backend.motor_stack import MotorStackConfig
from tests.fixtures.can_bus import REPO_ROOT, BusSniffer, ChildProcess

pytestmark = pytest.mark.integration

DBC_PATH = REPO_ROOT / "drivers" / "rhex_gait.dbc"
DRIVER_CFG = load_config(None).driver  # the embedded [driver] the --stdin driver runs with
DEADMAN_S = DRIVER_CFG.deadman_timeout_s
WATCHDOG_S = MotorStackConfig().watchdog_s
TRIALS = 20


def decoded(frame: ReceivedFrame) -> gp.Frame | None:
    if frame.is_error_frame or frame.arbitration_id not in (
        gp.STOP_ID,
        gp.GAIT_CMD_ID,
        gp.DRIVER_HEARTBEAT_ID,
        gp.MOTOR_STATUS_ID,
    ):
        return None
    return gp.decode(frame.arbitration_id, frame.data)


def is_stop(reason: gp.StopReason) -> Callable[[ReceivedFrame], bool]:
    def pred(f: ReceivedFrame) -> bool:
        d = decoded(f)
        return isinstance(d, gp.StopFrame) and d.reason is reason

    return pred


def is_gait_cmd(f: ReceivedFrame) -> bool:
    return isinstance(decoded(f), gp.GaitCommandFrame)


def motor_state(state: gp.MotorState) -> Callable[[ReceivedFrame], bool]:
    def pred(f: ReceivedFrame) -> bool:
        d = decoded(f)
        return isinstance(d, gp.MotorStatusFrame) and d.state is state

    return pred


class Commander:
    """Feeds the driver process JSON commands with increasing seq and this host's monotonic stamps."""

    def __init__(self, driver: ChildProcess) -> None:
        self.driver = driver
        self.seq = 0

    def send(self, forward: float, turn: float = 0.0, stop: bool = False) -> float:
        self.seq += 1
        return self.driver.write_line(
            {
                "forward_mps": forward,
                "turn_radps": turn,
                "stop": stop,
                "seq": self.seq,
                "stamp_s": time.monotonic(),
            }
        )

    def stream(self, forward: float, duration_s: float, rate_hz: float = 30.0, turn: float = 0.0) -> float:
        """Commands at ``rate_hz`` for ``duration_s``; returns the time the last one was written."""
        t_end = time.monotonic() + duration_s
        last = self.send(forward, turn)
        while time.monotonic() < t_end:
            time.sleep(max(0.0, min(1.0 / rate_hz, t_end - time.monotonic())))
            last = self.send(forward, turn)
        return last


def driver_bus_settings(bus: CanBusConfig) -> list[str]:
    """``--set driver.can_*`` for the test bus (the driver takes its bus from ``[driver]``, as on the robot)."""
    settings = [f"driver.can_interface={bus.interface}", f"driver.can_channel={bus.channel}"]
    if "port" in bus.options:
        settings.append(f"driver.can_port={bus.options['port']}")
    return [arg for s in settings for arg in ("--set", s)]


def start_pair(
    spawn: Callable[..., ChildProcess], bus: CanBusConfig, sniffer: BusSniffer
) -> tuple[ChildProcess, ChildProcess]:
    bus_args = bus_config_to_args(bus)
    twin = spawn("sim_backend.motor_stack", *bus_args, "--duration", "60", "--seed", "3")
    driver = spawn("runtime.cli", "driver", "--stdin", *driver_bus_settings(bus), "--duration", "60", stdin=True)
    # both are up when the twin's MOTOR_STATUS and the driver's DRIVER_HEARTBEAT are on the bus
    for name, arbitration_id, child in (
        ("twin", gp.MOTOR_STATUS_ID, twin),
        ("driver", gp.DRIVER_HEARTBEAT_ID, driver),
    ):
        seen = sniffer.wait_for(lambda f, i=arbitration_id: f.arbitration_id == i, 20.0)
        assert seen is not None, f"no frame from the {name}: {child.describe()}"
    up = driver.wait_line(lambda s: s.get("state") == "IDLE", 5.0)
    assert up is not None, f"driver never left FAULT (no heartbeat?): {driver.describe()}"
    return twin, driver


def truth_after(twin: ChildProcess, t: float, timeout_s: float = 2.0) -> dict[str, Any]:
    sample = twin.wait_line(lambda s: True, timeout_s, after_s=t)
    assert sample is not None, f"no truth from the twin: {twin.describe()}"
    return sample


def test_cantools_dump_reads_the_dbc() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "cantools", "dump", str(DBC_PATH)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    for name, frame_id in (
        ("STOP", "0x80"),
        ("GAIT_CMD", "0x100"),
        ("DRIVER_HEARTBEAT", "0x110"),
        ("MOTOR_STATUS", "0x200"),
    ):
        assert f"Name:           {name}" in proc.stdout and f"Id:             {frame_id}" in proc.stdout


def test_the_can_bus_is_not_skipped_where_ci_can_provide_it() -> None:
    """On CI (root, unshare on PATH) the cross-process CAN tests must run, never skip."""
    if not (os.geteuid() == 0 and shutil.which("unshare")):
        pytest.skip("not root with unshare: a skip of the CAN tests is legitimate here")
    config = netns.can_test_bus_config()  # raises CanTestBusUnavailableError, failing the test, if missing
    assert config.interface in ("socketcan", "udp_multicast")
    if config.interface == "udp_multicast":
        assert netns.interface_names() == ["lo"], "udp_multicast outside a private namespace"


def test_driver_and_twin_walk_deadman_watchdog_and_frames_decode(
    spawn: Callable[..., ChildProcess], can_bus_config: CanBusConfig, can_sniffer: BusSniffer
) -> None:
    twin, driver = start_pair(spawn, can_bus_config, can_sniffer)
    cmd = Commander(driver)

    # 1. the robot walks along +y (θ = 0) for commands
    before = truth_after(twin, time.monotonic())
    mark = can_sniffer.count()
    t_last = cmd.stream(0.2, 1.0)
    walking = truth_after(twin, t_last)
    assert walking["motor_state"] == "WALKING", walking
    assert walking["y_m"] - before["y_m"] > 0.12, (before, walking)
    assert abs(walking["x_m"] - before["x_m"]) < 0.05
    gait = [decoded(f) for f in can_sniffer.snapshot(mark) if is_gait_cmd(f)]
    assert gait and all(g.forward_mps == 0.2 and g.mode is gp.GaitMode.WALK for g in gait)  # type: ignore[union-attr]

    # 2. deadman: STOP (DEADMAN) on the bus after the last command, measured here, over TRIALS trials
    stop = can_sniffer.wait_for(is_stop(gp.StopReason.DEADMAN), 2.0, start=mark)
    assert stop is not None and stop.received_s > t_last
    latencies = [stop.received_s - t_last]
    for _ in range(TRIALS - 1):
        mark = can_sniffer.count()
        t_first = cmd.send(0.1)
        assert can_sniffer.wait_for(is_gait_cmd, 2.0, start=mark) is not None, driver.describe()
        t_last = cmd.stream(0.1, 0.15)
        stop = can_sniffer.wait_for(
            lambda f, t=t_last: f.received_s > t and is_stop(gp.StopReason.DEADMAN)(f), 2.0, start=mark
        )
        assert stop is not None, f"no DEADMAN STOP after the commands stopped: {driver.describe()}"
        latencies.append(stop.received_s - t_last)
        assert t_first < t_last
        time.sleep(0.1)
    median, worst = statistics.median(latencies), max(latencies)
    print(
        f"\ndeadman STOP on the bus after the last command written (n={len(latencies)}, "
        f"timeout_s={DEADMAN_S}):"
        f" median {median * 1e3:.1f} ms, max {worst * 1e3:.1f} ms"
    )
    assert worst < DEADMAN_S + 0.4  # functional bound only; the figure is reported above
    still = truth_after(twin, time.monotonic() + 0.5, 3.0)
    assert still["motor_state"] == "STOPPED" and abs(still["forward_mps"]) < 0.01

    # 3. error frames (udp_multicast carries them; a vcan cannot fake a bus-off): STOP (BUS_FAULT), recovery
    if can_bus_config.interface == "udp_multicast":
        mark = can_sniffer.count()
        cmd.stream(0.1, 0.2)
        can_sniffer.link.send_error_frame(0x040)  # CAN_ERR_BUSOFF
        bus_fault = can_sniffer.wait_for(is_stop(gp.StopReason.BUS_FAULT), 2.0, start=mark)
        assert bus_fault is not None, driver.describe()
        status = driver.wait_line(lambda s: "BUS_OFF" in s.get("faults", ()) or s["counters"]["bus_off_events"], 2.0)
        assert status is not None and status["counters"]["bus_off_events"] == 1
        resumed_mark = can_sniffer.count()
        cmd.stream(0.1, 0.2)
        assert can_sniffer.wait_for(is_gait_cmd, 2.0, start=resumed_mark) is not None

    # 4. every frame captured decodes with cantools against the DBC, by the library and by its CLI
    frames = [f for f in can_sniffer.snapshot() if not f.is_error_frame]
    db = cantools.database.load_file(str(DBC_PATH))
    names = set()
    for f in frames:
        names.add(db.get_message_by_frame_id(f.arbitration_id).name)
        db.decode_message(f.arbitration_id, f.data)
        gp.decode(f.arbitration_id, f.data)  # and our CRC / counters / ranges hold
    assert names == {"STOP", "GAIT_CMD", "DRIVER_HEARTBEAT", "MOTOR_STATUS"}
    log = "".join(f"({f.timestamp_s:.6f}) can0 {f.arbitration_id:03X}#{f.data.hex().upper()}\n" for f in frames)
    proc = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", "-s", str(DBC_PATH)],
        input=log,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    decoded_lines = [line for line in proc.stdout.splitlines() if " :: " in line]
    assert len(decoded_lines) == len(frames)
    assert any("STOP_Reason: DEADMAN" in line for line in decoded_lines)
    assert any("GAIT_CMD_Mode: WALK" in line for line in decoded_lines)

    # 5. driver killed while walking: the twin's own watchdog stops the robot
    mark = can_sniffer.count()
    cmd.stream(0.2, 0.6)
    assert truth_after(twin, time.monotonic())["motor_state"] == "WALKING"
    t_kill = time.monotonic()
    driver.kill()
    watchdog = can_sniffer.wait_for(motor_state(gp.MotorState.WATCHDOG), 3.0, start=mark)
    assert watchdog is not None, twin.describe()
    last_cmd = [f for f in can_sniffer.snapshot(mark) if is_gait_cmd(f) and f.received_s <= watchdog.received_s][-1]
    print(
        f"driver SIGKILLed: twin WATCHDOG {1e3 * (watchdog.received_s - t_kill):.0f} ms after the kill, "
        f"{1e3 * (watchdog.received_s - last_cmd.received_s):.0f} ms after the last GAIT_CMD "
        f"(watchdog_s={WATCHDOG_S})"
    )
    assert watchdog.received_s - last_cmd.received_s >= WATCHDOG_S - 0.03  # it waited for its watchdog
    settled = truth_after(twin, watchdog.received_s + 1.0, 3.0)
    assert settled["motor_state"] == "WATCHDOG" and abs(settled["forward_mps"]) < 0.01
    assert not [f for f in can_sniffer.snapshot(mark) if is_stop(gp.StopReason.SHUTDOWN)(f)]  # no goodbye


def test_driver_stops_the_robot_when_the_motor_stack_heartbeat_is_lost(
    spawn: Callable[..., ChildProcess], can_bus_config: CanBusConfig, can_sniffer: BusSniffer
) -> None:
    twin, driver = start_pair(spawn, can_bus_config, can_sniffer)
    cmd = Commander(driver)
    cmd.stream(0.2, 0.5)
    twin.kill()
    mark = can_sniffer.count()
    t_stream_end = cmd.stream(0.2, 0.5)  # the supervisor keeps commanding; the driver must still stop
    lost = can_sniffer.wait_for(is_stop(gp.StopReason.HEARTBEAT_LOST), 2.0, start=mark)
    assert lost is not None, driver.describe()
    last_hb = [f for f in can_sniffer.snapshot() if f.arbitration_id == gp.MOTOR_STATUS_ID][-1]
    print(
        f"\nmotor stack killed: STOP (HEARTBEAT_LOST) {1e3 * (lost.received_s - last_hb.received_s):.0f} ms "
        f"after its last MOTOR_STATUS (heartbeat_timeout_s={DRIVER_CFG.heartbeat_timeout_s})"
    )
    assert lost.received_s < t_stream_end  # while commands were still arriving
    assert not [f for f in can_sniffer.snapshot() if is_gait_cmd(f) and f.received_s > lost.received_s]
    status = driver.wait_line(lambda s: "NO_HEARTBEAT" in s["faults"], 2.0)
    assert status is not None and status["state"] == "FAULT"
    assert driver.terminate() == 0
    assert can_sniffer.wait_for(is_stop(gp.StopReason.SHUTDOWN), 2.0, start=mark) is not None


def test_private_netns_keeps_arguments_and_exit_code_and_has_only_lo() -> None:
    support = netns.probe_private_netns()
    if not support.available:
        pytest.skip(f"cannot make a private network namespace: {support.reason}")
    script = "import socket, sys; print(sys.argv[1:]); print([n for _, n in socket.if_nameindex()]); sys.exit(7)"
    args = ["a b", "$HOME", "'quoted'", "--flag=1"]
    argv = netns.private_netns_argv([sys.executable, "-c", script, *args])
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=30, env=netns.private_netns_env())
    assert proc.returncode == 7, proc.stderr
    assert proc.stdout.splitlines() == [repr(args), "['lo']"]


def test_udp_multicast_is_refused_outside_a_private_namespace(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(netns, "vcan_available", lambda name=netns.VCAN_NAME: False)
    monkeypatch.setattr(netns, "interface_names", lambda: ["lo", "eth0"])
    monkeypatch.setenv(netns.PRIVATE_NETNS_ENV, "1")
    assert not netns.in_private_netns()
    with pytest.raises(netns.CanTestBusUnavailableError, match="not only lo"):
        netns.can_test_bus_config()
    monkeypatch.delenv(netns.PRIVATE_NETNS_ENV)
    with pytest.raises(netns.CanTestBusUnavailableError, match="no vcan0"):
        netns.can_test_bus_config()
