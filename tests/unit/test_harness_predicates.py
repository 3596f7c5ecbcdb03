"""The process-level tests' CAN frame predicates (runtime/harness/graph.py), on frames built here."""

from __future__ import annotations

from drivers import gait_protocol as gp
from drivers.can_bus import ReceivedFrame
from runtime.harness.graph import decoded, is_gait_cmd, is_stop, is_walk_cmd, motor_state


def _received(frame: gp.Frame, *, error: bool = False) -> ReceivedFrame:
    enc = gp.encode(frame)
    return ReceivedFrame(enc.arbitration_id, enc.data, is_error_frame=error)


STOP = _received(gp.StopFrame(gp.StopReason.DEADMAN, 3))
STATUS = _received(gp.MotorStatusFrame(gp.MotorState.WALKING, gp.GaitMode.WALK, 0.2, 0.0, gp.MotorFault.NONE, 7))
WALK = _received(gp.GaitCommandFrame(gp.GaitMode.WALK, 0.2, 0.1, 1))


def test_decoded_gives_the_frame_of_that_id_only() -> None:
    assert decoded(STOP, gp.STOP_ID) == gp.StopFrame(gp.StopReason.DEADMAN, 3)
    assert decoded(STOP, gp.MOTOR_STATUS_ID) is None  # another id
    assert decoded(ReceivedFrame(gp.STOP_ID, STOP.data, is_error_frame=True), gp.STOP_ID) is None
    assert decoded(ReceivedFrame(gp.STOP_ID, b"\x01"), gp.STOP_ID) is None  # too short to decode


def test_stop_and_motor_state_predicates() -> None:
    assert is_stop()(STOP) and is_stop(gp.StopReason.DEADMAN)(STOP)
    assert not is_stop(gp.StopReason.HEARTBEAT_LOST)(STOP)
    assert not is_stop()(STATUS) and not is_stop()(ReceivedFrame(gp.STOP_ID, b""))
    assert motor_state(STATUS) is gp.MotorState.WALKING
    assert motor_state(STOP) is None and motor_state(ReceivedFrame(gp.MOTOR_STATUS_ID, b"")) is None
    assert is_gait_cmd(WALK) and is_walk_cmd(WALK) and not is_walk_cmd(STOP)
