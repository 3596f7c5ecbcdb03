"""The gait driver: the state machine on a fake clock, the CAN link layer, and the loop on python-can's
in-process ``virtual`` bus (also with a bus that raises on send)."""

from __future__ import annotations

import dataclasses
import errno
import itertools
import json
import math
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import can
import pytest

from drivers import gait_protocol as gp
from drivers.can_bus import (
    CanBusConfig,
    CanBusDownError,
    CanConfigError,
    CanInterfaceUnavailableError,
    CanLink,
    CanSendError,
    CanSendTimeoutError,
    CanTxBufferFullError,
    ReceivedFrame,
    bus_config_from_args,
    bus_config_to_args,
    classify_send_error,
)
from drivers.gait_driver import (
    CAN_ERR_BUSOFF,
    CAN_ERR_CRTL,
    CommandRejection,
    DriverConfigError,
    FrameKind,
    GaitCommandInput,
    GaitDriverConfig,
    GaitDriverCore,
    GaitDriverLoop,
    quantise_command,
)
from sim_backend.motor_stack import MotorStackConfig, MotorStackTwin
from sim_backend.robot_model import RobotModel, RobotModelConfig

CFG = GaitDriverConfig()
ENOBUFS_ERROR = can.CanOperationError("Failed to transmit: No buffer space available", errno.ENOBUFS)


# --------------------------------------------------------------------------------------------- quantisation


@pytest.mark.parametrize(
    ("forward", "expected", "level"),
    [
        (0.0, 0.0, 0),
        (0.04, 0.0, 0),
        (0.05, 0.0, 0),  # tie → the slower gait
        (0.051, 0.1, 1),
        (0.17, 0.2, 2),
        (0.3, 0.3, 3),
        (-0.12, -0.1, -1),
        (-0.26, -0.3, -3),
    ],
)
def test_forward_speed_snaps_to_the_nearest_gait(forward: float, expected: float, level: int) -> None:
    q = quantise_command(forward, 0.0, CFG)
    assert (q.forward_mps, q.speed_level, q.clamped) == (expected, level, ())
    assert q.mode is (gp.GaitMode.WALK if level else gp.GaitMode.STAND)


def test_quantisation_clamps_and_reports() -> None:
    q = quantise_command(2.0, -5.0, CFG)
    assert (q.forward_mps, q.turn_radps, q.clamped) == (0.3, -1.0, ("forward_mps", "turn_radps"))
    q = quantise_command(-0.2, 0.0, GaitDriverConfig(allow_reverse=False))
    assert (q.forward_mps, q.mode, q.clamped) == (0.0, gp.GaitMode.STAND, ("forward_mps",))


def test_turning_in_place_is_a_walking_gait_and_turn_rate_has_wire_resolution() -> None:
    q = quantise_command(0.01, 0.40004, CFG)
    assert (q.mode, q.forward_mps, q.turn_radps) == (gp.GaitMode.WALK, 0.0, 0.4)


# --------------------------------------------------------------------------------------------- harness


@dataclass
class Sent:
    t: float
    kind: FrameKind
    frame: gp.Frame


@dataclass
class Harness:
    """Drives GaitDriverCore like the loop does, on a fake clock, with a motor stack heartbeat at 50 Hz.

    ``event_driven``: wake only at next_deadline() and external events (as the real loop); otherwise poll
    every millisecond. ``fail_sends``: callable(now, OutgoingFrame) → exception or None.
    """

    config: GaitDriverConfig = field(default_factory=GaitDriverConfig)
    event_driven: bool = False
    heartbeat: bool = True
    fail_sends: Callable[[float, Any], CanSendError | None] | None = None
    t: float = 0.0
    sent: list[Sent] = field(default_factory=list)
    attempts: int = 0
    _hb_counter: int = 0
    _next_hb: float = 0.0

    def __post_init__(self) -> None:
        self.core = GaitDriverCore(self.config, self.t)

    def heartbeat_frame(self, counter: int | None = None) -> ReceivedFrame:
        c = self._hb_counter if counter is None else counter
        enc = gp.encode(gp.MotorStatusFrame(gp.MotorState.STANDING, gp.GaitMode.STAND, 0.0, 0.0, 0, c))
        return ReceivedFrame(enc.arbitration_id, enc.data)

    def _service(self, now: float) -> None:
        for _ in range(8):
            out = self.core.poll(now)
            if out is None:
                return
            self.attempts += 1
            err = self.fail_sends(now, out) if self.fail_sends else None
            if err is not None:
                self.core.on_send_failed(out, err, now)
                return
            self.core.on_sent(out, now)
            self.sent.append(Sent(now, out.kind, out.frame))

    def run_until(self, end: float, commands: dict[float, GaitCommandInput] | None = None) -> None:
        """Advance to ``end``; ``commands`` maps arrival time → command. Events due at the current time are
        handled first, then the core is serviced (as the loop does after each wake-up)."""
        pending = sorted((commands or {}).items())
        while True:
            if self.heartbeat and self._next_hb <= self.t + 1e-12:
                self.core.on_frame(self.heartbeat_frame(), self.t)
                self._hb_counter = gp.next_counter(self._hb_counter)
                self._next_hb = round(self._next_hb + 0.02, 9)
            while pending and pending[0][0] <= self.t + 1e-12:
                self.core.on_command(pending.pop(0)[1], self.t)
            self._service(self.t)
            ext = [self._next_hb] if self.heartbeat else []
            if pending:
                ext.append(pending[0][0])
            if self.event_driven:
                nxt = min([self.core.next_deadline(self.t), *ext])
                assert nxt > self.t
            else:
                nxt = round(self.t + 0.001, 9)
            if nxt > end + 1e-12:
                self.t = end
                return
            self.t = nxt

    def of(self, kind: FrameKind, after: float = -1.0) -> list[Sent]:
        return [s for s in self.sent if s.kind is kind and s.t > after]


def cmd(seq: int, t: float, forward: float = 0.2, turn: float = 0.0, stop: bool = False) -> GaitCommandInput:
    return GaitCommandInput(forward, turn, stop, seq, t)


def stream(t0: float, t1: float, rate_hz: float = 30.0, **kw: Any) -> dict[float, GaitCommandInput]:
    """Commands stamped and arriving at t0, t0 + 1/rate, …, t1; seq = the stamp in µs (always increasing)."""
    n = round((t1 - t0) * rate_hz)
    times = [round(t0 + i / rate_hz, 9) for i in range(n + 1)]
    return {t: cmd(round(t * 1e6), t, **kw) for t in times}


# --------------------------------------------------------------------------------------------- state machine


def test_without_a_heartbeat_the_driver_faults_and_sends_stop() -> None:
    h = Harness(heartbeat=False)
    h.run_until(0.5, stream(0.0, 0.5))
    core_status = h.core.status(h.t)
    assert core_status.state == "FAULT" and "NO_HEARTBEAT" in core_status.faults
    assert h.of(FrameKind.GAIT_CMD) == []
    stops = h.of(FrameKind.STOP)
    assert stops and all(s.frame.reason is gp.StopReason.HEARTBEAT_LOST for s in stops)
    assert len(stops) == 3  # at t = 0, 0.2, 0.4: STOP_repeat_hz = 5


def test_idle_until_the_first_command_then_gait_cmd_with_quantised_values() -> None:
    h = Harness()
    h.run_until(0.1)
    assert h.core.state(h.t) is gp.DriverState.IDLE
    assert [s.frame.reason for s in h.of(FrameKind.STOP)] == [gp.StopReason.STARTUP]  # heartbeat came first
    h.run_until(0.2, {0.15: cmd(1, 0.15, forward=0.17, turn=0.25)})
    gait = h.of(FrameKind.GAIT_CMD)
    assert gait[0].t == pytest.approx(0.15)
    assert gait[0].frame == gp.GaitCommandFrame(gp.GaitMode.WALK, 0.2, 0.25, 0)
    last = h.core.status(h.t).last_sent
    assert last is not None and (last.kind, last.speed_level, last.command_seq) == (FrameKind.GAIT_CMD, 2, 1)


@pytest.mark.parametrize("event_driven", [False, True], ids=["poll-1ms", "event-driven"])
def test_deadman_sends_stop_exactly_timeout_after_the_last_valid_command(event_driven: bool) -> None:
    h = Harness(event_driven=event_driven)
    commands = stream(0.1, 1.0)
    last_t = max(commands)
    h.run_until(2.0, commands)
    stops = h.of(FrameKind.STOP, after=0.1)
    assert stops[0].frame.reason is gp.StopReason.DEADMAN
    assert stops[0].t == pytest.approx(last_t + CFG.timeout_s, abs=1e-9)
    # no GAIT_CMD after the deadman, STOP repeated at 5 Hz
    assert not h.of(FrameKind.GAIT_CMD, after=stops[0].t)
    gaps = [b.t - a.t for a, b in itertools.pairwise(stops)]
    assert gaps and all(g == pytest.approx(0.2, abs=1e-9) for g in gaps)
    assert h.core.status(h.t).counters["deadman_trips"] == 1


def test_the_source_vanishing_stops_at_once_and_its_commands_in_flight_are_refused() -> None:
    h = Harness()
    h.run_until(0.5, stream(0.1, 0.5))
    assert h.core.state(h.t) is gp.DriverState.ACTIVE
    h.core.on_upstream_lost(0.51)  # the supervisor's liveliness token vanished (killed)
    h.run_until(0.52)
    stops = h.of(FrameKind.STOP, after=0.5)
    assert stops and stops[0].frame.reason is gp.StopReason.DEADMAN
    assert stops[0].t == pytest.approx(0.51, abs=0.002)  # not 0.5 + timeout_s
    # a command the dead supervisor published just before it died, delivered late: refused
    verdict = h.core.on_command(cmd(10**9, 0.505), 0.53)
    assert not verdict.accepted and verdict.reason is CommandRejection.SOURCE_LOST
    h.run_until(0.6)
    assert not h.of(FrameKind.GAIT_CMD, after=0.51)
    # the restarted supervisor's commands (new epoch, seq from 0, stamped after the loss) drive again
    h.run_until(0.8, stream(0.65, 0.8))
    assert h.of(FrameKind.GAIT_CMD, after=0.65)
    counters = h.core.status(h.t).counters
    assert counters["upstream_losses"] == 1 and counters["commands_rejected"] == {"source_lost": 1}


def test_a_source_lost_while_already_stopped_changes_nothing_but_the_count() -> None:
    h = Harness()
    h.run_until(1.0, stream(0.1, 0.3))  # the deadman stopped it at 0.3 + timeout_s
    stops_before = len(h.of(FrameKind.STOP))
    h.core.on_upstream_lost(1.0)
    h.run_until(1.1)
    assert h.core.state(h.t) is gp.DriverState.DEADMAN
    assert h.core.status(h.t).counters["deadman_trips"] == 1
    assert len(h.of(FrameKind.STOP)) >= stops_before


def test_freshness_runs_from_the_source_stamp_when_clocks_are_shared() -> None:
    h = Harness()
    h.run_until(1.0, {0.5: cmd(1, 0.47)})  # arrived 30 ms after it was made
    assert h.of(FrameKind.STOP, after=0.5)[0].t == pytest.approx(0.47 + CFG.timeout_s)
    h2 = Harness(GaitDriverConfig(use_source_stamp=False))
    h2.run_until(1.0, {0.5: cmd(1, 123.0)})  # foreign clock: stamp ignored, freshness from arrival
    assert h2.of(FrameKind.STOP, after=0.5)[0].t == pytest.approx(0.5 + CFG.timeout_s)


def test_rejected_commands_are_counted_by_reason_and_do_not_feed_the_deadman() -> None:
    h = Harness()
    commands = {
        0.10: cmd(5, 0.10),
        0.12: cmd(6, 0.12, forward=math.nan),
        0.13: cmd(7, 0.13, turn=math.inf),
        0.14: cmd(8, 0.14 - CFG.timeout_s),  # already expired when it arrives
        0.15: cmd(9, 0.25),  # from the future
        0.16: cmd(5, 0.16),  # replayed seq
        0.17: cmd(4, 0.17),  # out of order
        0.18: GaitCommandInput("fast", 0.0, False, 10, 0.18),  # type: ignore[arg-type]
        0.19: GaitCommandInput(0.1, 0.0, 1, 11, 0.19),  # type: ignore[arg-type]
    }
    h.run_until(0.5, commands)
    status = h.core.status(h.t)
    assert status.counters["commands_accepted"] == 1
    assert status.counters["commands_rejected"] == {
        CommandRejection.NON_FINITE.value: 2,
        CommandRejection.STALE.value: 1,
        CommandRejection.FUTURE.value: 1,
        CommandRejection.OUT_OF_ORDER.value: 2,
        CommandRejection.BAD_TYPE.value: 2,
    }
    assert h.of(FrameKind.STOP, after=0.1)[0].t == pytest.approx(0.10 + CFG.timeout_s)


@pytest.mark.parametrize("accept", [False, True])
def test_replayed_commands_never_walk_unless_the_bus_is_simulated(accept: bool) -> None:
    """A command decided on a recording played back: refused (counted; the deadman stops the robot) unless the
    configuration says the bus is the simulated backend."""
    h = Harness(config=GaitDriverConfig(accept_replayed=accept))
    commands = {t: dataclasses.replace(c, replayed=True) for t, c in stream(0.1, 0.5).items()}
    h.run_until(0.6, commands)
    walked = [s for s in h.of(FrameKind.GAIT_CMD) if s.frame.mode is gp.GaitMode.WALK]  # type: ignore[union-attr]
    rejected = h.core.status(h.t).counters["commands_rejected"].get(CommandRejection.REPLAYED.value, 0)
    if accept:
        assert walked and rejected == 0
    else:
        assert not walked and rejected == len(commands)
        assert h.of(FrameKind.STOP), "the robot is held stopped"


def test_a_new_stream_may_restart_its_sequence_after_the_deadman() -> None:
    h = Harness()
    h.run_until(1.0, {0.1: cmd(500, 0.1), 0.5: cmd(1, 0.5)})
    assert h.core.status(h.t).counters["commands_accepted"] == 2
    assert h.of(FrameKind.GAIT_CMD, after=0.45)[0].t == pytest.approx(0.5)


def test_explicit_stop_is_sent_at_once_and_repeated() -> None:
    h = Harness()
    commands = {**stream(0.1, 0.3), **stream(0.31, 0.9, stop=True)}
    commands = {
        t: GaitCommandInput(c.forward_mps, c.turn_radps, c.stop, i, c.stamp_s)
        for i, (t, c) in enumerate(sorted(commands.items()), start=1)
    }
    h.run_until(0.9, commands)
    stops = h.of(FrameKind.STOP, after=0.3)
    assert stops[0].t == pytest.approx(0.31) and stops[0].frame.reason is gp.StopReason.COMMANDED
    assert [round(s.t, 6) for s in stops] == [0.31, 0.51, 0.71]
    assert not h.of(FrameKind.GAIT_CMD, after=0.31)
    assert h.core.state(h.t) is gp.DriverState.STOPPED


def test_changing_commands_are_rate_limited_and_unchanged_ones_refreshed() -> None:
    h = Harness()
    # a new speed every millisecond for one second
    changing = {
        round(0.1 + i * 0.001, 9): cmd(i + 1, round(0.1 + i * 0.001, 9), forward=0.1 + 0.2 * (i % 2))
        for i in range(1000)
    }
    h.run_until(1.1, changing)
    gait = h.of(FrameKind.GAIT_CMD)
    gaps = [b.t - a.t for a, b in itertools.pairwise(gait)]
    assert min(gaps) >= 1.0 / CFG.command_rate_max_hz - 1e-9
    assert 45 <= len(gait) <= 51
    h2 = Harness()
    h2.run_until(1.1, stream(0.1, 1.1, rate_hz=100.0))  # the same command at 100 Hz
    gaps = [b.t - a.t for a, b in itertools.pairwise(h2.of(FrameKind.GAIT_CMD))]
    assert all(g == pytest.approx(1.0 / CFG.command_refresh_hz, abs=1e-9) for g in gaps)


def test_a_refresh_frame_does_not_delay_the_next_change() -> None:
    h = Harness()
    h.run_until(0.5, stream(0.1, 0.5))  # the same command at 30 Hz: GAIT_CMD refreshed at 20 Hz
    refresh = h.of(FrameKind.GAIT_CMD)[-1].t
    t_change = round(refresh + 0.005, 9)  # a new speed 5 ms after a refresh went out
    h.run_until(t_change + 0.05, {t_change: cmd(10**9, t_change, forward=0.1)})
    changed = [s for s in h.of(FrameKind.GAIT_CMD, after=refresh) if s.frame.forward_mps == pytest.approx(0.1)]
    assert changed and changed[0].t == pytest.approx(t_change)


def test_gait_cmd_counters_roll_over_and_heartbeats_are_sent_at_10_hz() -> None:
    h = Harness()
    h.run_until(1.5, stream(0.0, 1.5))
    counters = [s.frame.counter for s in h.of(FrameKind.GAIT_CMD)]
    assert len(counters) > 16
    assert all(gp.counter_gap(a, b) == 1 for a, b in itertools.pairwise(counters))
    hbs = h.of(FrameKind.DRIVER_HEARTBEAT)
    assert len(hbs) == 16  # t = 0.0, 0.1, …, 1.5
    assert hbs[-1].frame.state is gp.DriverState.ACTIVE


def test_heartbeat_loss_faults_stops_and_recovers() -> None:
    h = Harness()
    h.run_until(0.5, stream(0.0, 0.5))
    h.heartbeat = False
    last_hb = round(h._next_hb - 0.02, 9)
    h.run_until(0.8, stream(0.5, 0.8))
    stops = h.of(FrameKind.STOP, after=0.3)
    assert stops[0].frame.reason is gp.StopReason.HEARTBEAT_LOST
    assert stops[0].t == pytest.approx(last_hb + CFG.heartbeat_timeout_s, abs=1e-9)
    assert "NO_HEARTBEAT" in h.core.status(h.t).faults
    h.heartbeat, h._next_hb = True, 0.8
    h.run_until(1.0, stream(0.8, 1.0))
    assert h.of(FrameKind.GAIT_CMD, after=0.79)[0].t == pytest.approx(0.8, abs=1e-9)
    assert h.core.status(h.t).counters["heartbeat_losses"] == 1


def test_repeated_or_corrupt_status_frames_do_not_count_as_heartbeat() -> None:
    h = Harness(heartbeat=False)
    core = h.core
    core.on_frame(h.heartbeat_frame(counter=3), 0.0)
    for i in range(1, 20):  # the same counter again and again: a stuck sender
        core.on_frame(h.heartbeat_frame(counter=3), i * 0.02)
    bad = h.heartbeat_frame(counter=4)
    core.on_frame(ReceivedFrame(bad.arbitration_id, bad.data[:7] + bytes([bad.data[7] ^ 1])), 0.2)
    assert "NO_HEARTBEAT" in core.status(0.25).faults
    counters = core.status(0.25).counters
    assert counters["status_stale"] == 19 and counters["status_rejected"] == {"CrcError": 1}


def test_error_frames_over_the_limit_fault_and_bus_off_stops_until_the_motor_stack_is_heard() -> None:
    h = Harness()
    h.run_until(0.3, stream(0.0, 0.3))
    for i in range(CFG.error_frame_limit + 1):
        h.core.on_frame(ReceivedFrame(CAN_ERR_CRTL, bytes(8), is_error_frame=True), 0.3 + i * 1e-4)
    assert "BUS_ERRORS" in h.core.status(0.301).faults
    h.run_until(0.4, stream(0.3, 0.4))
    assert h.of(FrameKind.STOP, after=0.29)[0].frame.reason is gp.StopReason.BUS_FAULT
    h.run_until(1.5, stream(0.4, 1.5))  # the window empties: fault clears, commands resume
    assert "BUS_ERRORS" not in h.core.status(h.t).faults
    assert h.of(FrameKind.GAIT_CMD, after=1.3)
    # bus-off: stop; cleared by the next valid MOTOR_STATUS (heartbeats continue in the harness)
    h.core.on_frame(ReceivedFrame(CAN_ERR_BUSOFF, bytes(8), is_error_frame=True), h.t)
    assert "BUS_OFF" in h.core.status(h.t).faults
    t_off = h.t
    h._service(h.t)  # the loop polls right after handling a frame
    h.run_until(2.0, stream(1.5, 2.0))
    assert h.of(FrameKind.STOP, after=t_off - 1e-9)[0].frame.reason is gp.StopReason.BUS_FAULT
    # one bus-off is a real stop: no walking frame for send_fault_hold_s after the bus is heard again
    resumed = h.of(FrameKind.GAIT_CMD, after=t_off)
    assert resumed and resumed[0].t >= t_off + CFG.send_fault_hold_s - 0.03
    assert "BUS_OFF" not in h.core.status(h.t).faults
    assert h.core.status(h.t).counters["bus_off_events"] == 1


def test_full_tx_buffer_backs_off_exponentially_then_stops_and_resumes() -> None:
    fail_until = 0.5

    def fail(now: float, out: Any) -> CanSendError | None:
        return CanTxBufferFullError("ENOBUFS", errno.ENOBUFS) if 0.3 <= now < fail_until else None

    h = Harness(fail_sends=fail)
    h.run_until(1.2, stream(0.0, 1.2))
    status = h.core.status(0.49)
    assert status.counters["send_failures"] > 0
    # the first success after the failures is a STOP (BUS_FAULT), then the hold, then GAIT_CMD again
    after = [s for s in h.sent if s.t >= fail_until and s.kind is not FrameKind.DRIVER_HEARTBEAT]
    assert after[0].kind is FrameKind.STOP and after[0].frame.reason is gp.StopReason.BUS_FAULT
    resumed = h.of(FrameKind.GAIT_CMD, after=fail_until)[0].t
    assert resumed >= after[0].t + CFG.send_fault_hold_s - 1e-9
    assert h.core.status(h.t).faults == ()


def test_send_retries_are_bounded_and_link_down_is_reported() -> None:
    def always_fail(now: float, out: Any) -> CanSendError:
        return CanSendError("interface gone", errno.ENODEV)

    h = Harness(fail_sends=always_fail)
    h.run_until(0.2)  # retries at +2, 4, 8, 16, 32 ms, then capped
    first = h.attempts
    h.run_until(2.2)
    status = h.core.status(h.t)
    assert "LINK_DOWN" in status.faults and "SEND_FAILED" in status.faults
    assert status.counters["link_down_events"] == 1
    assert h.attempts - first <= int(2.0 * CFG.stop_repeat_hz) + 1  # one probe per stop period
    assert h.sent == []


def test_backoff_doubles_from_initial_to_max() -> None:
    core = GaitDriverCore(CFG, 0.0)
    t, waits = 0.0, []
    for _ in range(7):
        out = core.poll(t)
        assert out is not None
        core.on_send_failed(out, CanTxBufferFullError("full", errno.ENOBUFS), t)
        nxt = core.next_deadline(t)
        assert core.poll(nxt - 1e-6) is None
        waits.append(round(nxt - t, 6))
        t = nxt
    assert waits[:5] == [0.002, 0.004, 0.008, 0.016, 0.032]
    assert waits[5] == pytest.approx(0.2)  # retries exhausted: LINK_DOWN, probe at the stop rate


def test_receive_errors_fault_for_a_hold_time() -> None:
    h = Harness()
    h.run_until(0.2, stream(0.0, 0.2))
    h.core.on_receive_error(0.2)
    assert "RECV_FAILED" in h.core.status(0.2).faults
    assert "RECV_FAILED" not in h.core.status(0.2 + CFG.recv_fault_hold_s).faults


def test_status_is_json_serialisable_and_complete() -> None:
    h = Harness()
    h.run_until(0.3, stream(0.0, 0.3))
    d = h.core.status(h.t).to_dict()
    text = json.dumps(d)
    assert json.loads(text)["last_sent"]["kind"] == "GAIT_CMD"
    assert d["state"] == "ACTIVE" and d["motor_state"] == "STANDING" and d["heartbeat_age_s"] < 0.021


def test_config_errors_name_the_field() -> None:
    with pytest.raises(DriverConfigError, match="'timeout_s'"):
        GaitDriverConfig(timeout_s=0)
    with pytest.raises(DriverConfigError, match="'gait_speeds_mps'"):
        GaitDriverConfig(gait_speeds_mps=(0.1, 0.2))
    with pytest.raises(DriverConfigError, match="'gait_speeds_mps'"):
        GaitDriverConfig(gait_speeds_mps=(0.0, 0.2, 0.2))
    with pytest.raises(DriverConfigError, match=r"rhex.toml \[driver\]: unknown field 'timeout'"):
        GaitDriverConfig.from_mapping({"timeout": 0.1}, source="rhex.toml [driver]")
    with pytest.raises(DriverConfigError, match="'command_refresh_hz'"):
        GaitDriverConfig(command_refresh_hz=100.0)
    cfg = GaitDriverConfig.from_mapping({"gait_speeds_mps": [0, 0.15, 0.3], "timeout_s": 0.08})
    assert cfg.gait_speeds_mps == (0, 0.15, 0.3) and cfg.timeout_s == 0.08


# --------------------------------------------------------------------------------------------- link layer


def test_unknown_interface_is_a_clear_domain_error() -> None:
    with pytest.raises(CanInterfaceUnavailableError, match="'no_such_bus' is not a python-can interface") as ei:
        CanLink.open(CanBusConfig("no_such_bus", "x", source="rhex.toml [can]"))
    assert "rhex.toml [can]" in str(ei.value) and isinstance(ei.value.__cause__, NotImplementedError)


def test_bus_config_validation_names_the_field() -> None:
    with pytest.raises(CanConfigError, match="'interface'"):
        CanBusConfig("", "can0")
    with pytest.raises(CanConfigError, match="'bitrate'"):
        CanBusConfig("socketcan", "can0", bitrate=-5)
    with pytest.raises(CanConfigError, match=r"'options\.channel'"):
        CanBusConfig("socketcan", "can0", options={"channel": "can1"})
    with pytest.raises(CanConfigError, match="unknown field 'port'"):
        CanBusConfig.from_mapping({"interface": "udp_multicast", "channel": "239.74.163.2", "port": 1})
    cfg = CanBusConfig.from_mapping(
        {"interface": "udp_multicast", "channel": "239.74.163.2", "options": {"port": 43113}}
    )
    assert CanBusConfig.from_mapping(cfg.to_mapping()) == cfg


def test_bus_config_command_line_round_trip() -> None:
    import argparse

    from drivers.can_bus import add_bus_arguments

    cfg = CanBusConfig("udp_multicast", "239.74.163.2", bitrate=500000, options={"port": 43113, "fd": False})
    parser = argparse.ArgumentParser()
    add_bus_arguments(parser)
    back = bus_config_from_args(parser.parse_args(bus_config_to_args(cfg)))
    assert (back.interface, back.channel, back.bitrate, dict(back.options)) == (
        cfg.interface,
        cfg.channel,
        cfg.bitrate,
        dict(cfg.options),
    )


def _caused(outer: Exception, cause: BaseException) -> Exception:
    outer.__cause__ = cause
    return outer


@pytest.mark.parametrize(
    ("error", "expected"),
    [
        (ENOBUFS_ERROR, CanTxBufferFullError),
        (can.CanOperationError("Transmit buffer full"), CanTxBufferFullError),  # socketcan, no errno
        (
            _caused(can.CanOperationError("failed to send via socket"), OSError(errno.ENOBUFS, "x")),
            CanTxBufferFullError,
        ),
        (can.CanOperationError("Failed to transmit: Network is down", errno.ENETDOWN), CanBusDownError),
        (can.CanTimeoutError(), CanSendTimeoutError),
        (can.CanOperationError("other", errno.EIO), CanSendError),
    ],
)
def test_send_errors_map_into_our_tree(error: Exception, expected: type) -> None:
    mapped = classify_send_error(error, "bus")
    assert type(mapped) is expected and "bus" in str(mapped)


def test_link_wraps_python_can_errors_from_the_original() -> None:
    link = CanLink(RaisingBus(fail_first=1), "flaky bus")
    with pytest.raises(CanTxBufferFullError) as ei:
        link.send(0x100, bytes(8))
    assert ei.value.__cause__ is ENOBUFS_ERROR and ei.value.errno == errno.ENOBUFS
    link.send(0x100, bytes(8))  # the second attempt goes through
    link.close()


def test_virtual_bus_round_trip_through_links() -> None:
    channel = f"t-{uuid.uuid4()}"
    with (
        CanLink.open(CanBusConfig("virtual", channel)) as a,
        CanLink.open(CanBusConfig("virtual", channel)) as b,
    ):
        a.send(0x100, b"\x01\x02\x03\x04\x05\x06\x07\x08")
        frame = b.recv(1.0)
        assert frame is not None and (frame.arbitration_id, frame.data) == (0x100, bytes(range(1, 9)))
        assert not frame.is_extended_id and frame.received_s > 0
        assert b.recv(0.01) is None


# --------------------------------------------------------------------------------------------- the loop


class RaisingBus(can.BusABC):
    """A virtual bus whose send raises ENOBUFS for the first ``fail_first`` calls (or always)."""

    def __init__(self, channel: str | None = None, fail_first: int = 0, always: bool = False) -> None:
        self._inner = can.Bus(interface="virtual", channel=channel or f"r-{uuid.uuid4()}")
        self.fail_first = fail_first
        self.always = always
        self.attempts = 0
        super().__init__(channel=channel)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.attempts += 1
        if self.always or self.attempts <= self.fail_first:
            raise ENOBUFS_ERROR
        self._inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self._inner.recv(timeout), False

    def shutdown(self) -> None:
        self._inner.shutdown()
        super().shutdown()


class VirtualSniffer:
    def __init__(self, channel: str) -> None:
        self.link = CanLink.open(CanBusConfig("virtual", channel))
        self.frames: list[ReceivedFrame] = []
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            f = self.link.recv(0.02)
            if f is not None:
                self.frames.append(f)

    def wait(self, pred: Callable[[gp.Frame], bool], timeout_s: float, after_s: float = 0.0) -> float | None:
        deadline = time.monotonic() + timeout_s
        i = 0
        while time.monotonic() < deadline:
            while i < len(self.frames):
                f = self.frames[i]
                i += 1
                if f.received_s > after_s and f.arbitration_id in (gp.STOP_ID, gp.GAIT_CMD_ID):
                    if pred(gp.decode(f.arbitration_id, f.data)):
                        return f.received_s
            time.sleep(0.002)
        return None

    def close(self) -> None:
        self._stop.set()
        self._t.join(2.0)
        self.link.close()


@pytest.fixture
def virtual_rig() -> Any:
    """Driver loop + motor-stack twin + sniffer on one in-process virtual channel, each in a thread."""
    channel = f"rig-{uuid.uuid4()}"
    stop = threading.Event()
    twin_link = CanLink.open(CanBusConfig("virtual", channel))
    twin = MotorStackTwin(twin_link, MotorStackConfig(), RobotModel(RobotModelConfig.noiseless()))
    driver_link = CanLink.open(CanBusConfig("virtual", channel))
    statuses: list[Any] = []
    loop = GaitDriverLoop(GaitDriverCore(CFG, time.monotonic()), driver_link, statuses.append, 20.0)
    sniffer = VirtualSniffer(channel)
    threads = [
        threading.Thread(target=twin.run, args=(stop, 10.0), daemon=True),
        threading.Thread(target=loop.run, args=(stop, 10.0), daemon=True),
    ]
    for t in threads:
        t.start()
    yield loop, twin, sniffer, statuses, stop, threads
    stop.set()
    for t in threads:
        t.join(3.0)
    sniffer.close()
    twin_link.close()
    driver_link.close()


def test_loop_drives_the_twin_and_its_deadman_stops_it(virtual_rig: Any) -> None:
    loop, twin, sniffer, statuses, stop, threads = virtual_rig
    assert sniffer.wait(lambda f: isinstance(f, gp.StopFrame), 2.0) is not None  # startup STOP
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and (loop.latest_status() is None or loop.latest_status().state == "FAULT"):
        time.sleep(0.01)  # wait for the twin's heartbeat
    assert loop.latest_status() is not None and loop.latest_status().state != "FAULT", "never heard the twin"
    t0 = time.monotonic()
    seq = 0
    while time.monotonic() - t0 < 0.6:
        seq += 1
        loop.submit(GaitCommandInput(0.2, 0.0, False, seq, time.monotonic()))
        time.sleep(0.02)
    t_last = time.monotonic()
    t_stop = sniffer.wait(lambda f: isinstance(f, gp.StopFrame) and f.reason is gp.StopReason.DEADMAN, 2.0, t_last)
    assert t_stop is not None, "no DEADMAN STOP on the bus"
    truth = twin.latest_truth()
    assert truth is not None and truth.robot.y_m > 0.05 and abs(truth.robot.x_m) < 1e-6
    deadline = time.monotonic() + 5.0
    while twin.core.state is not gp.MotorState.STOPPED and time.monotonic() < deadline:
        time.sleep(0.01)  # the twin obeys the STOP it received
    assert twin.core.state is gp.MotorState.STOPPED
    stop.set()
    for t in threads:
        t.join(3.0)
    assert sniffer.wait(lambda f: isinstance(f, gp.StopFrame) and f.reason is gp.StopReason.SHUTDOWN, 1.0)
    states = {s.state for s in statuses}
    assert {"ACTIVE", "DEADMAN"} <= states


def test_loop_survives_a_bus_that_raises_on_send() -> None:
    bus = RaisingBus(fail_first=3)
    link = CanLink(bus, "raising bus")
    statuses: list[Any] = []
    loop = GaitDriverLoop(GaitDriverCore(CFG, time.monotonic()), link, statuses.append, 50.0)
    loop.run(threading.Event(), duration_s=0.3)
    faults_seen = {f for s in statuses for f in s.faults}
    assert "TX_BUFFER_FULL" in faults_seen
    final = loop.latest_status()
    assert final is not None and final.counters["send_failures"] == 3
    assert final.counters["frames_sent"]["STOP"] >= 1  # the stop went out once the queue drained
    link.close()


def test_loop_keeps_retries_bounded_when_the_bus_never_accepts() -> None:
    bus = RaisingBus(always=True)
    link = CanLink(bus, "dead bus")
    loop = GaitDriverLoop(GaitDriverCore(CFG, time.monotonic()), link, None, 10.0)
    loop.run(threading.Event(), duration_s=1.0)
    status = loop.latest_status()
    assert status is not None and "LINK_DOWN" in status.faults
    # 1 + 5 backed-off retries, then one probe per 0.2 s, plus ≤ 3 shutdown attempts
    assert bus.attempts <= 1 + CFG.max_send_retries + int(1.0 * CFG.stop_repeat_hz) + 1 + 3
    link.close()
