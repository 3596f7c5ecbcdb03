"""The gait driver: upstream gait commands in, CAN frames to RHex's motor stack out.

Two parts:

* :class:`GaitDriverCore` — an I/O-free state machine driven by an explicit clock (seconds, monotonic).
  It validates commands, quantises them to the robot's discrete gait speeds, decides which frame is due
  (GAIT_CMD, STOP, DRIVER_HEARTBEAT) under rate limits, runs the deadman, watches the motor stack's
  heartbeat and the bus's error frames and send failures, and reports a :class:`DriverSnapshot`.
* :class:`GaitDriverLoop` — the one thin loop that owns a :class:`~drivers.can_bus.CanLink`, feeds the core
  with commands (``submit``, thread-safe) and received frames (a reader thread), sends what the core asks
  for, and hands status snapshots to a sink.

States (precedence top to bottom; every state except ACTIVE puts STOP on the bus, on entry and then at
``stop_repeat_hz``):

    FAULT    a fault is active: no valid MOTOR_STATUS for heartbeat_timeout_s, bus-off / too many error
             frames, send failures (ENOBUFS, interface down, …), receive failures
    IDLE     no valid command received yet
    DEADMAN  the last valid command is older than timeout_s
    STOPPED  the last valid command asked for a stop
    ACTIVE   GAIT_CMD on change (at most command_rate_max_hz) and refreshed at command_refresh_hz

The one CLI is ``rhex-servo driver``: the zenoh process composes this loop with a subscription
(runtime/processes/driver_node.py), and ``rhex-servo driver --stdin`` with JSON-lines commands on stdin and
JSON-lines status on stdout, for bench tests of the CAN link without zenoh.
"""

from __future__ import annotations

import collections
import functools
import itertools
import logging
import math
import queue
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field, fields
from enum import StrEnum
from typing import Any

from control.gait_levels import GaitLevels, quantise
from drivers import gait_protocol as gp
from drivers.can_bus import (
    CanLink,
    CanReceiveError,
    CanSendError,
    CanTxBufferFullError,
    ReceivedFrame,
)

log = logging.getLogger(__name__)

# Linux <linux/can/error.h> error classes (in the ID of an error frame).
CAN_ERR_TX_TIMEOUT = 0x001
CAN_ERR_CRTL = 0x004
CAN_ERR_ACK = 0x020
CAN_ERR_BUSOFF = 0x040
CAN_ERR_RESTARTED = 0x100


class DriverConfigError(ValueError):
    """A driver configuration field is invalid; the message names the source and the field."""


@dataclass(frozen=True)
class GaitDriverConfig:
    """Driver parameters. Times in s, rates in Hz, speeds in m/s and rad/s."""

    # The robot's discrete forward gait speeds (magnitudes, ascending, starting at 0 = stand). A command snaps to
    # the nearest; ties go to the slower one.
    gait_speeds_mps: tuple[float, ...] = gp.DEFAULT_GAIT_SPEEDS_MPS
    allow_reverse: bool = True  # walk backwards at the negated speeds; false: a negative forward speed becomes 0
    max_turn_radps: float = 1.0  # yaw-rate limit; a larger command is clamped (and reported)
    # Deadman: with no fresh valid command for this long, STOP goes on the bus. 0.09 s tolerates two lost commands
    # at 30 Hz and keeps STOP on the bus within 100 ms of the last valid command.
    timeout_s: float = 0.09
    # The command's stamp is on this host's monotonic clock (same machine): freshness runs from the stamp and a
    # stale or future command is rejected. False for commands from another host: freshness runs from reception.
    use_source_stamp: bool = True
    future_tolerance_s: float = 0.005  # how far in the future a stamp may be before it is rejected
    command_rate_max_hz: float = 50.0  # at most this many GAIT_CMD frames per second (a changed command waits)
    command_refresh_hz: float = 20.0  # an unchanged command is re-sent at this rate (motor watchdog: 0.25 s)
    stop_repeat_hz: float = 5.0  # STOP repeat rate while stopped
    heartbeat_timeout_s: float = 0.1  # no valid MOTOR_STATUS for this long → NO_HEARTBEAT (5 periods at 50 Hz)
    driver_heartbeat_hz: float = 10.0  # DRIVER_HEARTBEAT rate
    error_frame_limit: int = 5  # more error frames than this ...
    error_window_s: float = 1.0  # ... within this window → BUS_ERRORS
    retry_initial_s: float = 0.002  # send-retry backoff, doubling from this ...
    retry_max_s: float = 0.05  # ... to this
    max_send_retries: int = 5  # consecutive failures before LINK_DOWN; then one attempt per stop period
    send_fault_hold_s: float = 0.2  # a send fault stays this long after the last failure (the link proves itself)
    recv_fault_hold_s: float = 0.2  # RECV_FAILED stays this long after the last receive error
    send_timeout_s: float = 0.005  # timeout given to the bus's send
    # Take commands marked replayed (decided on a recording played back). Only for the simulated backend (the
    # runtime sets it from the bus: runtime.processes.wiring.simulated_bus); on a robot they are refused
    # (``commands_rejected.replayed``) and the deadman stops it.
    accept_replayed: bool = False
    source: str = "driver config"  # names the configuration in errors

    def __post_init__(self) -> None:
        where = self.source
        speeds = self.gait_speeds_mps
        if isinstance(speeds, list):
            speeds = tuple(speeds)
            object.__setattr__(self, "gait_speeds_mps", speeds)
        if not isinstance(speeds, tuple) or not speeds:
            raise DriverConfigError(f"{where}: field 'gait_speeds_mps' must be a non-empty list, got {speeds!r}")
        for s in speeds:
            if isinstance(s, bool) or not isinstance(s, int | float) or not math.isfinite(s) or s < 0:
                raise DriverConfigError(f"{where}: field 'gait_speeds_mps' has a bad speed {s!r} (m/s, ≥ 0)")
        if speeds[0] != 0 or any(b <= a for a, b in itertools.pairwise(speeds)):
            raise DriverConfigError(
                f"{where}: field 'gait_speeds_mps' must start at 0 and increase strictly, got {list(speeds)}"
            )
        if not isinstance(self.allow_reverse, bool):
            raise DriverConfigError(f"{where}: field 'allow_reverse' must be true or false")
        if not isinstance(self.accept_replayed, bool):
            raise DriverConfigError(f"{where}: field 'accept_replayed' must be true or false")
        if not isinstance(self.use_source_stamp, bool):
            raise DriverConfigError(f"{where}: field 'use_source_stamp' must be true or false")
        positive = (
            "max_turn_radps",
            "timeout_s",
            "command_rate_max_hz",
            "command_refresh_hz",
            "stop_repeat_hz",
            "heartbeat_timeout_s",
            "driver_heartbeat_hz",
            "error_window_s",
            "retry_initial_s",
            "retry_max_s",
        )
        for name in positive:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
                raise DriverConfigError(f"{where}: field '{name}' must be a positive number, got {v!r}")
        for name in ("future_tolerance_s", "send_fault_hold_s", "recv_fault_hold_s", "send_timeout_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
                raise DriverConfigError(f"{where}: field '{name}' must be a number ≥ 0, got {v!r}")
        for name in ("error_frame_limit", "max_send_retries"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise DriverConfigError(f"{where}: field '{name}' must be an integer ≥ 0, got {v!r}")
        if self.command_refresh_hz > self.command_rate_max_hz:
            raise DriverConfigError(
                f"{where}: field 'command_refresh_hz' ({self.command_refresh_hz}) exceeds "
                f"'command_rate_max_hz' ({self.command_rate_max_hz})"
            )
        if self.retry_max_s < self.retry_initial_s:
            raise DriverConfigError(f"{where}: field 'retry_max_s' must be ≥ 'retry_initial_s'")

    @functools.cached_property
    def levels(self) -> GaitLevels:
        """The gaits as the quantiser takes them."""
        return GaitLevels.from_speeds(self.gait_speeds_mps, self.max_turn_radps, self.allow_reverse)

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], source: str = "driver config") -> GaitDriverConfig:
        """Build from a TOML-like table; unknown keys are errors naming the key."""
        known = {f.name for f in fields(cls)} - {"source"}
        for key in data:
            if key not in known:
                raise DriverConfigError(f"{source}: unknown field '{key}' (known: {', '.join(sorted(known))})")
        kwargs = dict(data)
        if "gait_speeds_mps" in kwargs and isinstance(kwargs["gait_speeds_mps"], list):
            kwargs["gait_speeds_mps"] = tuple(kwargs["gait_speeds_mps"])
        return cls(**kwargs, source=source)


# --------------------------------------------------------------------------------------------- inputs


@dataclass(frozen=True)
class GaitCommandInput:
    """One upstream gait command.

    forward_mps: forward speed along body +y (m/s); turn_radps: yaw rate, counter-clockwise (rad/s);
    stop: stand still (STOP on the bus); seq: the source's sequence number (increasing);
    stamp_s: the source's monotonic time of the command (s); replayed: decided on replayed data (a recording
    played back), refused unless the configuration says the bus is the simulated backend; frame_stamp_s: the
    capture stamp of the camera frame the command was decided on (same clock), for the latency's CAN leg.
    """

    forward_mps: float
    turn_radps: float
    stop: bool
    seq: int
    stamp_s: float
    replayed: bool = False
    frame_stamp_s: float | None = None


class CommandRejection(StrEnum):
    BAD_TYPE = "bad_type"
    NON_FINITE = "non_finite"
    STALE = "stale"
    FUTURE = "future"
    OUT_OF_ORDER = "out_of_order"
    REPLAYED = "replayed"  # decided on replayed data, and this bus is not the simulated backend
    SOURCE_LOST = "source_lost"  # stamped before its source's liveliness vanished: in flight from a dead source


@dataclass(frozen=True)
class CommandVerdict:
    accepted: bool
    reason: CommandRejection | None = None
    clamped: tuple[str, ...] = ()


@dataclass(frozen=True)
class QuantisedCommand:
    """A command as it will be sent: one of the discrete gait speeds and a clamped turn rate."""

    mode: gp.GaitMode
    forward_mps: float
    turn_radps: float
    speed_level: int  # signed index into gait_speeds_mps (negative = backwards), 0 = stand
    clamped: tuple[str, ...] = ()  # 'forward_mps' / 'turn_radps' when the request was outside the limits


def quantise_command(forward_mps: float, turn_radps: float, config: GaitDriverConfig) -> QuantisedCommand:
    """Snap a forward speed to the nearest gait speed (ties to the slower), clamp the turn rate (pure).

    The one quantiser of the tree (``control.gait_levels.quantise``), with the driver's policy: a small
    forward request rounds to stand.
    """
    q = quantise(forward_mps, turn_radps, config.levels)
    mode = gp.GaitMode.WALK if q.moving else gp.GaitMode.STAND
    return QuantisedCommand(mode, q.forward_mps, q.turn_radps, q.speed_level, q.clamped)


# --------------------------------------------------------------------------------------------- outputs


class FrameKind(StrEnum):
    STOP = "STOP"
    GAIT_CMD = "GAIT_CMD"
    DRIVER_HEARTBEAT = "DRIVER_HEARTBEAT"


@dataclass(frozen=True)
class OutgoingFrame:
    """A frame the core wants on the bus now. Report the outcome with on_sent / on_send_failed."""

    kind: FrameKind
    encoded: gp.EncodedFrame
    frame: gp.Frame
    command_seq: int | None = None


@dataclass(frozen=True)
class FirstSend:
    """When the bus took the first frame (GAIT_CMD or STOP) built from one command: the CAN leg of the latency."""

    command_seq: int
    frame_stamp_s: float | None
    """capture stamp of the frame the command was decided on (None: the source did not say)"""
    sent_s: float


RECENT_SENDS = 16
"""First sends kept for the snapshot: > 1.5 s of commands at 10 Hz status and 30 Hz commands (ring)."""


@dataclass(frozen=True)
class SentCommand:
    """The last GAIT_CMD or STOP actually accepted by the bus."""

    kind: FrameKind
    mode: str  # GaitMode name, or "STOP"
    forward_mps: float
    turn_radps: float
    speed_level: int
    stop_reason: str | None
    counter: int
    command_seq: int | None
    sent_s: float


CounterTable = dict[str, int | dict[str, int]]
"""A snapshot of :class:`DriverCounters`: name → count, or name → {reason: count} for the per-reason ones."""


@dataclass
class DriverCounters:
    """Every count the driver core keeps (monotonic since start; the runtime flattens them into DriverStatus)."""

    commands_accepted: int = 0
    commands_rejected: collections.Counter[str] = field(default_factory=collections.Counter)  # by CommandRejection
    commands_clamped: int = 0
    frames_sent: collections.Counter[str] = field(
        default_factory=lambda: collections.Counter({k.value: 0 for k in FrameKind})
    )
    send_failures: int = 0
    link_down_events: int = 0
    status_frames: int = 0
    status_rejected: collections.Counter[str] = field(default_factory=collections.Counter)  # by protocol error
    status_stale: int = 0
    status_lost: int = 0
    error_frames: int = 0
    bus_off_events: int = 0
    receive_errors: int = 0
    deadman_trips: int = 0
    heartbeat_losses: int = 0
    upstream_losses: int = 0  # the command source's liveliness token vanished (killed, exited, unreachable)

    def table(self) -> CounterTable:
        """A copy as plain dicts (the per-reason counters as ``{reason: n}``)."""
        out: CounterTable = {}
        for f in fields(self):
            value = getattr(self, f.name)
            out[f.name] = dict(value) if isinstance(value, collections.Counter) else int(value)
        return out


@dataclass(frozen=True)
class DriverSnapshot:
    """A snapshot for the runtime to publish. Ages in s (None: never); speeds in m/s and rad/s."""

    stamp_s: float
    state: str
    faults: tuple[str, ...]
    last_sent: SentCommand | None
    last_command_seq: int | None
    command_age_s: float | None
    heartbeat_age_s: float | None
    motor_state: str | None
    motor_active_gait: str | None
    motor_faults: tuple[str, ...]
    measured_forward_mps: float | None
    measured_turn_radps: float | None
    counters: CounterTable
    recent_sends: tuple[FirstSend, ...] = ()
    """the last :data:`RECENT_SENDS` first sends of a command, oldest first"""

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        if self.last_sent is not None:
            out["last_sent"]["kind"] = self.last_sent.kind.value
        return out


def _fault_names(flags: int, cls: type[gp.DriverFault] | type[gp.MotorFault]) -> tuple[str, ...]:
    return tuple(m.name for m in cls if m.value and flags & m.value and m.name)


# --------------------------------------------------------------------------------------------- core

_EPS = 1e-9  # s: periods are compared with this slack so that waking exactly at a deadline always fires


class GaitDriverCore:
    """The driver's state machine. All methods take ``now`` (monotonic s); nothing here does I/O."""

    def __init__(self, config: GaitDriverConfig, now: float) -> None:
        self.config = config
        # upstream commands
        self._last_cmd: GaitCommandInput | None = None
        self._last_cmd_rx_s: float | None = None
        self._quantised: QuantisedCommand | None = None
        self._fresh_until = -math.inf
        self._void_before_s = -math.inf  # commands stamped at or before this are from a source now gone
        self._last_seq: int | None = None
        # motor stack
        self._rx_counters = gp.CounterTracker()
        self._hb_rx_s: float | None = None
        self._motor: gp.MotorStatusFrame | None = None
        # faults
        self._bus_off = False
        self._bus_off_clear_at = math.inf  # bus-off ends only after send_fault_hold_s of hearing the motor stack
        self._error_times: collections.deque[float] = collections.deque()
        self._send_faults = gp.DriverFault.NONE
        self._send_fault_clear_at = math.inf
        self._consecutive_failures = 0
        self._retry_at = -math.inf
        self._recv_fault_until = -math.inf
        # transmit bookkeeping
        self._tx_counter: dict[int, int] = {}
        self._last_output: FrameKind | None = None  # STOP or GAIT_CMD, as last accepted by the bus
        self._last_gait_s = -math.inf
        self._last_change_s = -math.inf  # last GAIT_CMD whose payload differed: the rate limit counts only these
        self._last_gait_payload: tuple[gp.GaitMode, float, float] | None = None
        self._last_stop_s = -math.inf
        self._last_hb_s = -math.inf
        self._last_sent: SentCommand | None = None
        self._sends: collections.deque[FirstSend] = collections.deque(maxlen=RECENT_SENDS)
        self._state = gp.DriverState.IDLE
        self._heartbeat_ok = False
        self._counters = DriverCounters()

    # ------------------------------------------------------------------ inputs

    def on_command(self, cmd: GaitCommandInput, now: float) -> CommandVerdict:
        """Validate and take an upstream command; rejected commands are counted by reason."""
        verdict = self._validate(cmd, now)
        if verdict is not None:
            self._counters.commands_rejected[verdict.value] += 1
            return CommandVerdict(False, verdict)
        self._refresh(now)
        q = quantise_command(float(cmd.forward_mps), float(cmd.turn_radps), self.config)
        self._last_cmd = cmd
        self._last_cmd_rx_s = now
        self._quantised = q
        self._last_seq = cmd.seq
        origin = min(now, cmd.stamp_s) if self.config.use_source_stamp else now
        self._fresh_until = origin + self.config.timeout_s
        self._counters.commands_accepted += 1
        if q.clamped:
            self._counters.commands_clamped += 1
        self._refresh(now)
        return CommandVerdict(True, None, q.clamped)

    def on_upstream_lost(self, now: float) -> None:
        """The command source is gone — its liveliness token vanished (killed, exited, or cut off): the last
        command is void at once, so the stop does not wait for the deadman. The deadman still covers a source
        that hangs with its token alive."""
        self._counters.upstream_losses += 1
        self._fresh_until = min(self._fresh_until, now)
        self._void_before_s = now  # a command of the dead source still in flight must not walk the robot again
        self._refresh(now)

    def _validate(self, cmd: GaitCommandInput, now: float) -> CommandRejection | None:
        numbers = (cmd.forward_mps, cmd.turn_radps, cmd.stamp_s)
        if (
            not isinstance(cmd.stop, bool)
            or not isinstance(cmd.replayed, bool)
            or isinstance(cmd.seq, bool)
            or not isinstance(cmd.seq, int)
            or any(isinstance(v, bool) or not isinstance(v, int | float) for v in numbers)
        ):
            return CommandRejection.BAD_TYPE
        if not all(math.isfinite(v) for v in numbers):
            return CommandRejection.NON_FINITE
        if cmd.replayed and not self.config.accept_replayed:
            return CommandRejection.REPLAYED  # a replay must never drive a real robot: the deadman stops it
        if self.config.use_source_stamp:
            if cmd.stamp_s <= self._void_before_s:
                return CommandRejection.SOURCE_LOST
            if cmd.stamp_s > now + self.config.future_tolerance_s:
                return CommandRejection.FUTURE
            if cmd.stamp_s + self.config.timeout_s <= now:
                return CommandRejection.STALE
        stream_active = now < self._fresh_until
        if stream_active and self._last_seq is not None and cmd.seq <= self._last_seq:
            return CommandRejection.OUT_OF_ORDER
        return None

    def on_frame(self, frame: ReceivedFrame, now: float) -> None:
        """Take a received frame: MOTOR_STATUS feeds the heartbeat; error frames feed the bus faults."""
        if frame.is_error_frame:
            self._on_error_frame(frame, now)
            return
        if frame.is_extended_id or frame.is_remote_frame or frame.arbitration_id != gp.MOTOR_STATUS_ID:
            return  # our own frames (udp_multicast echoes them) and other traffic
        try:
            status = gp.decode(frame.arbitration_id, frame.data)
        except gp.ProtocolError as e:
            self._counters.status_rejected[type(e).__name__] += 1
            return
        assert isinstance(status, gp.MotorStatusFrame)
        check = self._rx_counters.check(frame.arbitration_id, status.counter)
        if not check.fresh:
            self._counters.status_stale += 1
            return
        self._counters.status_lost += check.lost
        self._counters.status_frames += 1
        self._hb_rx_s = now
        self._motor = status
        self._bus_back(now)  # we hear the motor stack again, so the controller is back on the bus
        self._refresh(now)

    def _on_error_frame(self, frame: ReceivedFrame, now: float) -> None:
        self._counters.error_frames += 1
        error_class = frame.arbitration_id & 0x1FFFFFFF
        if error_class & CAN_ERR_RESTARTED:
            self._bus_back(now)
        if error_class & CAN_ERR_BUSOFF:
            if not self._bus_off:
                self._counters.bus_off_events += 1
            self._bus_off = True
            self._bus_off_clear_at = math.inf
        self._error_times.append(now)
        self._refresh(now)

    def _bus_back(self, now: float) -> None:
        """The bus works again: BUS_OFF clears after a hold, so one bus-off is a real stop, not one STOP frame."""
        if self._bus_off and self._bus_off_clear_at == math.inf:
            self._bus_off_clear_at = now + self.config.send_fault_hold_s

    def on_receive_error(self, now: float) -> None:
        """The bus could not be read (the loop's reader thread hit a CanReceiveError)."""
        self._counters.receive_errors += 1
        self._recv_fault_until = now + self.config.recv_fault_hold_s
        self._refresh(now)

    # ------------------------------------------------------------------ outputs

    def poll(self, now: float) -> OutgoingFrame | None:
        """The frame due on the bus at ``now``, if any (call until None, reporting each outcome)."""
        self._refresh(now)
        if now < self._retry_at:
            return None
        state = self._state
        if state is not gp.DriverState.ACTIVE:
            if (
                self._last_output is not FrameKind.STOP
                or now - self._last_stop_s >= 1.0 / self.config.stop_repeat_hz - _EPS
            ):
                return self._make_stop(self._stop_reason(state, self._faults_now(now)))
        else:
            q = self._quantised
            assert q is not None
            payload = (q.mode, q.forward_mps, q.turn_radps)
            since = now - self._last_gait_s
            changed = self._last_output is not FrameKind.GAIT_CMD or payload != self._last_gait_payload
            # a refresh of an unchanged command must not delay the next change: the limit is change to change
            since_change = now - self._last_change_s
            if (changed and since_change >= 1.0 / self.config.command_rate_max_hz - _EPS) or (
                since >= 1.0 / self.config.command_refresh_hz - _EPS
            ):
                return self._make_gait(q)
        if now - self._last_hb_s >= 1.0 / self.config.driver_heartbeat_hz - _EPS:
            return self._make_heartbeat(now)
        return None

    def shutdown_frame(self) -> OutgoingFrame:
        """The STOP to send when the driver exits."""
        return self._make_stop(gp.StopReason.SHUTDOWN)

    def on_sent(self, out: OutgoingFrame, now: float) -> None:
        """The bus accepted ``out``."""
        self._tx_counter[out.encoded.arbitration_id] = gp.next_counter(self._counter_for(out.encoded.arbitration_id))
        self._counters.frames_sent[out.kind.value] += 1
        self._consecutive_failures = 0
        self._retry_at = -math.inf
        if self._send_faults and self._send_fault_clear_at == math.inf:
            self._send_fault_clear_at = now + self.config.send_fault_hold_s
        frame = out.frame
        cmd = self._last_cmd
        first = out.command_seq is not None and (not self._sends or self._sends[-1].command_seq != out.command_seq)
        decided = isinstance(frame, gp.GaitCommandFrame) or (
            isinstance(frame, gp.StopFrame) and frame.reason is gp.StopReason.COMMANDED
        )  # the frame the command asked for, not a STOP of the driver's own (deadman, fault, shutdown)
        if first and decided and cmd is not None and cmd.seq == out.command_seq:
            self._sends.append(FirstSend(cmd.seq, cmd.frame_stamp_s, now))
        if isinstance(frame, gp.GaitCommandFrame):
            q = self._quantised
            payload = (frame.mode, frame.forward_mps, frame.turn_radps)
            if self._last_output is not FrameKind.GAIT_CMD or payload != self._last_gait_payload:
                self._last_change_s = now
            self._last_output = FrameKind.GAIT_CMD
            self._last_gait_s = now
            self._last_gait_payload = payload
            self._last_sent = SentCommand(
                FrameKind.GAIT_CMD,
                frame.mode.name,
                frame.forward_mps,
                frame.turn_radps,
                q.speed_level if q else 0,
                None,
                frame.counter,
                out.command_seq,
                now,
            )
        elif isinstance(frame, gp.StopFrame):
            self._last_output = FrameKind.STOP
            self._last_stop_s = now
            self._last_sent = SentCommand(
                FrameKind.STOP, "STOP", 0.0, 0.0, 0, frame.reason.name, frame.counter, out.command_seq, now
            )
        else:
            self._last_hb_s = now
        self._refresh(now)

    def on_send_failed(self, out: OutgoingFrame, error: CanSendError, now: float) -> None:
        """The bus refused ``out``: fault, back off (bounded), and make STOP the next frame."""
        self._counters.send_failures += 1
        self._consecutive_failures += 1
        fault = gp.DriverFault.TX_BUFFER_FULL if isinstance(error, CanTxBufferFullError) else gp.DriverFault.SEND_FAILED
        self._send_faults |= fault
        self._send_fault_clear_at = math.inf
        if self._consecutive_failures > self.config.max_send_retries:
            if not self._send_faults & gp.DriverFault.LINK_DOWN:
                self._counters.link_down_events += 1
            self._send_faults |= gp.DriverFault.LINK_DOWN
            backoff = max(self.config.retry_max_s, 1.0 / self.config.stop_repeat_hz)
        else:
            backoff = min(self.config.retry_max_s, self.config.retry_initial_s * 2 ** (self._consecutive_failures - 1))
        self._retry_at = now + backoff
        if out.kind is not FrameKind.DRIVER_HEARTBEAT:
            # Whatever we last told the motor stack is no longer known to be current: resend STOP at once.
            self._last_output = None
        self._refresh(now)

    def next_deadline(self, now: float) -> float:
        """The latest monotonic time at which poll() must be called again (≥ now + 0.5 ms)."""
        c = self.config
        candidates = [self._last_hb_s + 1.0 / c.driver_heartbeat_hz]
        if now < self._retry_at:
            candidates.append(self._retry_at)
        if self._state is gp.DriverState.ACTIVE:
            candidates.append(self._fresh_until)
            q = self._quantised
            unchanged = (
                q is not None
                and self._last_output is FrameKind.GAIT_CMD
                and (q.mode, q.forward_mps, q.turn_radps) == self._last_gait_payload
            )
            if unchanged:
                candidates.append(self._last_gait_s + 1.0 / c.command_refresh_hz)
            else:
                candidates.append(self._last_change_s + 1.0 / c.command_rate_max_hz)
        else:
            candidates.append(self._last_stop_s + 1.0 / c.stop_repeat_hz)
            if now < self._fresh_until:
                candidates.append(self._fresh_until)
        if self._hb_rx_s is not None:
            candidates.append(self._hb_rx_s + c.heartbeat_timeout_s)
        if self._bus_off_clear_at != math.inf:
            candidates.append(self._bus_off_clear_at)
        if self._send_fault_clear_at != math.inf:
            candidates.append(self._send_fault_clear_at)
        if now < self._recv_fault_until:
            candidates.append(self._recv_fault_until)
        if self._error_times:
            candidates.append(self._error_times[0] + c.error_window_s)
        future = [t for t in candidates if t > now]
        return max(min(future, default=now + 0.05), now + 0.0005)

    # ------------------------------------------------------------------ state

    def faults(self, now: float) -> gp.DriverFault:
        self._refresh(now)
        return self._faults_now(now)

    def state(self, now: float) -> gp.DriverState:
        self._refresh(now)
        return self._state

    def _faults_now(self, now: float) -> gp.DriverFault:
        f = self._send_faults
        if self._hb_rx_s is None or now >= self._hb_rx_s + self.config.heartbeat_timeout_s:
            f |= gp.DriverFault.NO_HEARTBEAT
        if self._bus_off:
            f |= gp.DriverFault.BUS_OFF
        if len(self._error_times) > self.config.error_frame_limit:
            f |= gp.DriverFault.BUS_ERRORS
        if now < self._recv_fault_until:
            f |= gp.DriverFault.RECV_FAILED
        return f

    def _refresh(self, now: float) -> None:
        if self._bus_off and now >= self._bus_off_clear_at:
            self._bus_off = False
            self._bus_off_clear_at = math.inf
        while self._error_times and self._error_times[0] <= now - self.config.error_window_s:
            self._error_times.popleft()
        if now >= self._send_fault_clear_at:
            self._send_faults = gp.DriverFault.NONE
            self._send_fault_clear_at = math.inf
        faults = self._faults_now(now)
        if faults:
            state = gp.DriverState.FAULT
        elif self._last_cmd is None:
            state = gp.DriverState.IDLE
        elif now >= self._fresh_until:
            state = gp.DriverState.DEADMAN
        elif self._last_cmd.stop:
            state = gp.DriverState.STOPPED
        else:
            state = gp.DriverState.ACTIVE
        heartbeat_ok = not faults & gp.DriverFault.NO_HEARTBEAT
        if self._heartbeat_ok and not heartbeat_ok:
            self._counters.heartbeat_losses += 1
        self._heartbeat_ok = heartbeat_ok
        if state is not self._state:
            if state is gp.DriverState.DEADMAN:
                self._counters.deadman_trips += 1
            self._state = state

    def _stop_reason(self, state: gp.DriverState, faults: gp.DriverFault) -> gp.StopReason:
        if state is gp.DriverState.FAULT:
            if faults & gp.DriverFault.NO_HEARTBEAT:
                return gp.StopReason.HEARTBEAT_LOST
            return gp.StopReason.BUS_FAULT
        if state is gp.DriverState.IDLE:
            return gp.StopReason.STARTUP
        if state is gp.DriverState.DEADMAN:
            return gp.StopReason.DEADMAN
        return gp.StopReason.COMMANDED

    def _counter_for(self, arbitration_id: int) -> int:
        return self._tx_counter.get(arbitration_id, 0)

    def _make_stop(self, reason: gp.StopReason) -> OutgoingFrame:
        frame = gp.StopFrame(reason, self._counter_for(gp.STOP_ID))
        seq = self._last_seq
        return OutgoingFrame(FrameKind.STOP, gp.encode(frame), frame, seq)

    def _make_gait(self, q: QuantisedCommand) -> OutgoingFrame:
        frame = gp.GaitCommandFrame(q.mode, q.forward_mps, q.turn_radps, self._counter_for(gp.GAIT_CMD_ID))
        return OutgoingFrame(FrameKind.GAIT_CMD, gp.encode(frame), frame, self._last_seq)

    def _make_heartbeat(self, now: float) -> OutgoingFrame:
        age = 65.535 if self._last_cmd_rx_s is None else min(65.535, max(0.0, now - self._last_cmd_rx_s))
        frame = gp.DriverHeartbeatFrame(
            self._state, self._faults_now(now), age, self._counter_for(gp.DRIVER_HEARTBEAT_ID)
        )
        return OutgoingFrame(FrameKind.DRIVER_HEARTBEAT, gp.encode(frame), frame, None)

    def status(self, now: float) -> DriverSnapshot:
        self._refresh(now)
        motor = self._motor
        counters = self._counters.table()
        return DriverSnapshot(
            stamp_s=now,
            state=self._state.name,
            faults=_fault_names(self._faults_now(now), gp.DriverFault),
            last_sent=self._last_sent,
            last_command_seq=self._last_seq,
            command_age_s=None if self._last_cmd_rx_s is None else now - self._last_cmd_rx_s,
            heartbeat_age_s=None if self._hb_rx_s is None else now - self._hb_rx_s,
            motor_state=motor.state.name if motor else None,
            motor_active_gait=motor.active_gait.name if motor else None,
            motor_faults=_fault_names(motor.faults, gp.MotorFault) if motor else (),
            measured_forward_mps=motor.forward_mps if motor else None,
            measured_turn_radps=motor.turn_radps if motor else None,
            counters=counters,
            recent_sends=tuple(self._sends),
        )


# --------------------------------------------------------------------------------------------- loop


@dataclass(frozen=True)
class CommandEvent:
    """An upstream command handed to :meth:`GaitDriverLoop.submit`."""

    command: GaitCommandInput


@dataclass(frozen=True)
class FrameEvent:
    """A frame the reader thread received."""

    frame: ReceivedFrame


@dataclass(frozen=True)
class ReceiveErrorEvent:
    """The reader thread could not read the bus."""

    error: CanReceiveError


@dataclass(frozen=True)
class UpstreamLostEvent:
    """The command source's liveliness token vanished (:meth:`GaitDriverCore.on_upstream_lost`)."""


DriverEvent = CommandEvent | FrameEvent | ReceiveErrorEvent | UpstreamLostEvent
"""What the loop thread takes from its queue, in arrival order."""


class GaitDriverLoop:
    """The thin I/O loop around :class:`GaitDriverCore`.

    One thread runs :meth:`run`; a reader thread it starts turns received frames into events; any thread
    may call :meth:`submit`. ``status_sink`` receives a :class:`DriverSnapshot` at ``status_rate_hz`` and on
    every state change, from the loop thread.
    """

    def __init__(
        self,
        core: GaitDriverCore,
        link: CanLink,
        status_sink: Callable[[DriverSnapshot], None] | None = None,
        status_rate_hz: float = 10.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if status_rate_hz <= 0:
            raise DriverConfigError(f"status_rate_hz must be positive, got {status_rate_hz!r}")
        self.core = core
        self.link = link
        self._sink = status_sink
        self._status_period = 1.0 / status_rate_hz
        self._clock = clock
        self._events: queue.SimpleQueue[DriverEvent] = queue.SimpleQueue()
        self._lock = threading.Lock()
        self._latest: DriverSnapshot | None = None

    def submit(self, cmd: GaitCommandInput) -> None:
        """Hand a command to the loop (thread-safe, non-blocking)."""
        self._events.put(CommandEvent(cmd))

    def upstream_lost(self) -> None:
        """The command source is gone: stop now, not after the deadman (thread-safe, non-blocking)."""
        self._events.put(UpstreamLostEvent())

    def latest_status(self) -> DriverSnapshot | None:
        with self._lock:
            return self._latest

    def _reader(self, stop: threading.Event) -> None:
        while not stop.is_set():
            try:
                frame = self.link.recv(0.05)
            except CanReceiveError as e:
                self._events.put(ReceiveErrorEvent(e))
                stop.wait(0.05)
                continue
            if frame is not None:
                self._events.put(FrameEvent(frame))

    def _send(self, out: OutgoingFrame) -> bool:
        try:
            self.link.send(out.encoded.arbitration_id, out.encoded.data, self.core.config.send_timeout_s)
        except CanSendError as e:
            self.core.on_send_failed(out, e, self._clock())
            log.warning("send %s failed: %s", out.kind.value, e)
            return False
        self.core.on_sent(out, self._clock())
        return True

    def _publish(self, now: float) -> None:
        status = self.core.status(now)
        with self._lock:
            self._latest = status
        if self._sink is not None:
            self._sink(status)

    def run(self, stop_event: threading.Event, duration_s: float | None = None) -> DriverSnapshot:
        """Run until ``stop_event`` is set or ``duration_s`` has passed; sends STOP (SHUTDOWN) on exit."""
        start = self._clock()
        end = math.inf if duration_s is None else start + duration_s
        reader_stop = threading.Event()
        reader = threading.Thread(target=self._reader, args=(reader_stop,), name="can-reader", daemon=True)
        reader.start()
        next_status = start
        last_state = None
        try:
            while not stop_event.is_set():
                now = self._clock()
                if now >= end:
                    break
                for _ in range(8):  # bounded: at most a handful of frames are ever due at once
                    out = self.core.poll(now)
                    if out is None or not self._send(out):
                        break
                    now = self._clock()
                state = self.core.state(now)
                if now >= next_status or state is not last_state:
                    self._publish(now)
                    last_state = state
                    next_status = now + self._status_period
                wake = min(self.core.next_deadline(now), next_status, end)
                try:
                    event = self._events.get(timeout=max(0.0, wake - self._clock()))
                except queue.Empty:
                    continue
                while True:
                    self._handle(event)
                    try:
                        event = self._events.get_nowait()
                    except queue.Empty:
                        break
        finally:
            reader_stop.set()
            reader.join(timeout=1.0)
            self._shutdown_stop()
            self._publish(self._clock())
        status = self.latest_status()
        assert status is not None
        return status

    def _handle(self, event: DriverEvent) -> None:
        now = self._clock()
        match event:
            case CommandEvent(command):
                verdict = self.core.on_command(command, now)
                if not verdict.accepted:
                    log.info("command seq=%s rejected: %s", command.seq, verdict.reason)
            case FrameEvent(frame):
                self.core.on_frame(frame, now)
            case ReceiveErrorEvent(error):
                self.core.on_receive_error(now)
                log.warning("%s", error)
            case UpstreamLostEvent():
                self.core.on_upstream_lost(now)

    def _shutdown_stop(self) -> None:
        out = self.core.shutdown_frame()
        for attempt in range(3):
            if self._send(out):
                return
            time.sleep(self.core.config.retry_initial_s * 2**attempt)
