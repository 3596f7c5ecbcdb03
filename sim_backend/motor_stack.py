"""The simulated RHex motor stack: listens on the CAN bus where the real one would, and moves a RobotModel.

It speaks only the robot's own wire format (drivers/rhex_gait.dbc):

* GAIT_CMD (checked: CRC, rolling counter) sets the gait: STOP / STAND stand still; WALK walks at the
  nearest of the robot's discrete gait speeds (flagging OUT_OF_RANGE when the request was not one) with
  the yaw rate clamped to ``max_turn_radps``;
* STOP stands the robot still at once (not latching: the next valid GAIT_CMD resumes);
* its own **watchdog**: with no valid GAIT_CMD or STOP for ``watchdog_s`` while standing or walking, it
  stops by itself (state WATCHDOG, fault bit WATCHDOG) until a valid command arrives;
* MOTOR_STATUS at ``status_rate_hz``: state, active gait, measured gait speeds, fault bits, counter.

:class:`MotorStackCore` is that logic without I/O (frames and time in, leg command and status frames out);
:class:`MotorStackTwin` is the loop that owns a CanLink and a RobotModel, steps the physics at a fixed rate
and hands the true state to a sink (the runtime publishes it and renders the camera from it).

``python -m sim_backend.motor_stack`` runs the twin and prints the truth as JSON lines on stdout.
"""

from __future__ import annotations

import argparse
import itertools
import json
import logging
import math
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

from control.checks import check_numbers
from drivers import gait_protocol as gp
from drivers.can_bus import (
    CanLink,
    CanLinkError,
    CanSendError,
    ReceivedFrame,
    add_bus_arguments,
    bus_config_from_args,
)
from sim_backend.robot_model import RobotCommand, RobotModel, RobotModelConfig, RobotState

log = logging.getLogger(__name__)


class MotorStackConfigError(ValueError):
    """An invalid motor-stack parameter; the message names the field."""


@dataclass(frozen=True)
class MotorStackConfig:
    """Twin parameters (s, Hz, m/s, rad/s).

    watchdog_s: the motor stack's own watchdog (0.25 s: the usual robot-stack default, and 5 refresh
        periods of the driver's 20 Hz GAIT_CMD).
    status_rate_hz: MOTOR_STATUS rate. physics_rate_hz: fixed physics step rate. truth_rate_hz: rate of
        truth samples handed to the sink. fault_hold_s: how long transient fault bits stay set.
    """

    watchdog_s: float = 0.25
    status_rate_hz: float = 50.0
    physics_rate_hz: float = 200.0
    truth_rate_hz: float = 50.0
    gait_speeds_mps: tuple[float, ...] = gp.DEFAULT_GAIT_SPEEDS_MPS
    max_turn_radps: float = 1.5
    fault_hold_s: float = 0.5

    def __post_init__(self) -> None:
        check_numbers(self, nonnegative=("fault_hold_s",), error=MotorStackConfigError,
                      positive=("watchdog_s", "status_rate_hz", "physics_rate_hz", "truth_rate_hz", "max_turn_radps"))
        speeds = tuple(self.gait_speeds_mps)
        if not speeds or speeds[0] != 0 or any(b <= a for a, b in itertools.pairwise(speeds)):
            raise MotorStackConfigError(
                f"MotorStackConfig.gait_speeds_mps must start at 0 and increase strictly, got {list(speeds)}"
            )
        object.__setattr__(self, "gait_speeds_mps", speeds)


def snap_to_gait(forward_mps: float, speeds: tuple[float, ...]) -> float:
    """The gait speed (signed) nearest to ``forward_mps``; ties go to the slower one."""
    magnitude = abs(forward_mps)
    best = min(speeds, key=lambda s: (abs(s - magnitude), s))
    return math.copysign(best, forward_mps) if best else 0.0


class MotorStackCore:
    """The motor stack's logic, I/O-free. Times are monotonic seconds."""

    def __init__(self, config: MotorStackConfig, now: float) -> None:
        self.config = config
        self._state = gp.MotorState.BOOT
        self._gait = gp.GaitMode.STOP
        self._command = RobotCommand()
        self._last_valid_s: float | None = None
        self._counters = gp.CounterTracker()
        self._fault_until: dict[gp.MotorFault, float] = {}
        self._tx_counter = 0
        self._driver_heartbeat_s: float | None = None
        self.frames_accepted = 0
        self.frames_rejected: dict[str, int] = {}
        self.watchdog_trips = 0

    @property
    def state(self) -> gp.MotorState:
        return self._state

    @property
    def command(self) -> RobotCommand:
        """What the legs are asked for now."""
        return self._command

    def _reject(self, reason: str, fault: gp.MotorFault, now: float) -> None:
        self.frames_rejected[reason] = self.frames_rejected.get(reason, 0) + 1
        self._fault_until[fault] = now + self.config.fault_hold_s

    def on_frame(self, frame: ReceivedFrame, now: float) -> None:
        if frame.is_error_frame or frame.is_extended_id or frame.is_remote_frame:
            return
        if frame.arbitration_id not in (gp.GAIT_CMD_ID, gp.STOP_ID, gp.DRIVER_HEARTBEAT_ID):
            return  # our own MOTOR_STATUS echoed back, or other traffic
        try:
            decoded = gp.decode(frame.arbitration_id, frame.data)
        except gp.CrcError:
            self._reject("bad_crc", gp.MotorFault.BAD_CRC, now)
            return
        except gp.ProtocolError:
            self._reject("malformed", gp.MotorFault.OUT_OF_RANGE, now)
            return
        if not self._counters.check(frame.arbitration_id, decoded.counter).fresh:
            self._reject("repeated_counter", gp.MotorFault.BAD_COUNTER, now)
            return
        if isinstance(decoded, gp.DriverHeartbeatFrame):
            self._driver_heartbeat_s = now
            return
        self.frames_accepted += 1
        self._last_valid_s = now
        if isinstance(decoded, gp.StopFrame):
            self._set(gp.MotorState.STOPPED, gp.GaitMode.STOP, RobotCommand())
            return
        assert isinstance(decoded, gp.GaitCommandFrame)
        if decoded.mode is gp.GaitMode.STOP:
            self._set(gp.MotorState.STOPPED, gp.GaitMode.STOP, RobotCommand())
        elif decoded.mode is gp.GaitMode.STAND:
            self._set(gp.MotorState.STANDING, gp.GaitMode.STAND, RobotCommand())
        else:
            forward = snap_to_gait(decoded.forward_mps, self.config.gait_speeds_mps)
            turn = max(-self.config.max_turn_radps, min(self.config.max_turn_radps, decoded.turn_radps))
            if abs(forward - decoded.forward_mps) > 5e-4 or turn != decoded.turn_radps:
                self._fault_until[gp.MotorFault.OUT_OF_RANGE] = now + self.config.fault_hold_s
            self._set(gp.MotorState.WALKING, gp.GaitMode.WALK, RobotCommand(forward, turn))

    def _set(self, state: gp.MotorState, gait: gp.GaitMode, command: RobotCommand) -> None:
        self._state, self._gait, self._command = state, gait, command

    def tick(self, now: float) -> None:
        """Run the watchdog."""
        if (
            self._state in (gp.MotorState.STANDING, gp.MotorState.WALKING)
            and self._last_valid_s is not None
            and now - self._last_valid_s > self.config.watchdog_s
        ):
            self.watchdog_trips += 1
            self._set(gp.MotorState.WATCHDOG, gp.GaitMode.STOP, RobotCommand())

    def faults(self, now: float) -> gp.MotorFault:
        f = gp.MotorFault.NONE
        for fault, until in self._fault_until.items():
            if now < until:
                f |= fault
        if self._state is gp.MotorState.WATCHDOG:
            f |= gp.MotorFault.WATCHDOG
        return f

    def status_frame(self, now: float, measured: RobotState) -> gp.EncodedFrame:
        """The next MOTOR_STATUS (call once per frame actually sent; the counter advances)."""
        frame = gp.MotorStatusFrame(
            self._state,
            self._gait,
            measured.forward_mps,
            measured.turn_radps,
            self.faults(now),
            self._tx_counter,
        )
        self._tx_counter = gp.next_counter(self._tx_counter)
        return gp.encode(frame)

    def driver_heartbeat_age_s(self, now: float) -> float | None:
        return None if self._driver_heartbeat_s is None else now - self._driver_heartbeat_s


@dataclass(frozen=True)
class TruthSample:
    """The twin's ground truth at ``stamp_s`` (monotonic): body state, motor state, leg command."""

    stamp_s: float
    robot: RobotState
    motor_state: str
    command: RobotCommand

    def to_dict(self) -> dict[str, object]:
        return {
            "stamp_s": self.stamp_s,
            "motor_state": self.motor_state,
            **asdict(self.robot),
            "cmd_forward_mps": self.command.forward_mps,
            "cmd_turn_radps": self.command.turn_radps,
        }


class MotorStackTwin:
    """The twin's loop: CAN in/out, fixed-step physics, truth out. Single-threaded; call :meth:`run`."""

    MAX_CATCH_UP_S = 0.5  # if the loop falls further behind than this, physics skips ahead (and logs)

    def __init__(
        self,
        link: CanLink,
        config: MotorStackConfig | None = None,
        model: RobotModel | None = None,
        truth_sink: Callable[[TruthSample], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.link = link
        self.config = config or MotorStackConfig()
        self.model = model or RobotModel()
        self._sink = truth_sink
        self._clock = clock
        self.core = MotorStackCore(self.config, clock())
        self.send_failures = 0
        self._lock = threading.Lock()
        self._latest: TruthSample | None = None

    def latest_truth(self) -> TruthSample | None:
        with self._lock:
            return self._latest

    def run(self, stop_event: threading.Event, duration_s: float | None = None) -> None:
        c = self.config
        dt = 1.0 / c.physics_rate_hz
        start = self._clock()
        end = math.inf if duration_s is None else start + duration_s
        next_physics = start + dt
        next_status = start
        next_truth = start
        while not stop_event.is_set():
            now = self._clock()
            if now >= end:
                break
            if now - next_physics > self.MAX_CATCH_UP_S:
                log.warning("physics fell %.3f s behind; skipping ahead", now - next_physics)
                next_physics = now
            while now >= next_physics:
                self.core.tick(next_physics)
                self.model.step(dt, self.core.command)
                next_physics += dt
            if now >= next_status:
                self._send_status(now)
                next_status = max(next_status + 1.0 / c.status_rate_hz, now)
            if now >= next_truth:
                self._emit_truth(now)
                next_truth = max(next_truth + 1.0 / c.truth_rate_hz, now)
            wait = min(next_physics, next_status, next_truth, end) - self._clock()
            try:
                frame = self.link.recv(max(0.0, wait))
            except CanLinkError as e:
                log.warning("%s", e)
                stop_event.wait(0.01)
                continue
            if frame is not None:
                self.core.on_frame(frame, self._clock())

    def _send_status(self, now: float) -> None:
        encoded = self.core.status_frame(now, self.model.state)
        try:
            self.link.send(encoded.arbitration_id, encoded.data, 0.005)
        except CanSendError as e:
            self.send_failures += 1
            log.warning("%s", e)

    def _emit_truth(self, now: float) -> None:
        sample = TruthSample(now, self.model.state, self.core.state.name, self.core.command)
        with self._lock:
            self._latest = sample
        if self._sink is not None:
            self._sink(sample)


def main(argv: list[str] | None = None) -> int:
    """Run the motor-stack twin on a CAN bus; print truth samples as JSON lines on stdout."""
    parser = argparse.ArgumentParser(prog="python -m sim_backend.motor_stack", description=main.__doc__)
    add_bus_arguments(parser)
    parser.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--start", type=float, nargs=3, default=(0.0, 0.0, 0.0), metavar=("X", "Y", "THETA"))
    parser.add_argument("--watchdog-s", type=float, default=MotorStackConfig.watchdog_s)
    parser.add_argument("--truth-rate-hz", type=float, default=MotorStackConfig.truth_rate_hz)
    parser.add_argument("--noiseless", action="store_true", help="no slip or heading noise")
    args = parser.parse_args(argv)
    try:
        config = MotorStackConfig(watchdog_s=args.watchdog_s, truth_rate_hz=args.truth_rate_hz)
        link = CanLink.open(bus_config_from_args(args))
    except (MotorStackConfigError, CanLinkError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    body = RobotModelConfig.noiseless() if args.noiseless else RobotModelConfig()
    model = RobotModel(body, tuple(args.start), seed=args.seed)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())

    def sink(sample: TruthSample) -> None:
        print(json.dumps(sample.to_dict()), flush=True)

    twin = MotorStackTwin(link, config, model, sink)
    try:
        twin.run(stop, args.duration)
    finally:
        link.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
