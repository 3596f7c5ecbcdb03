"""Messages (round trips and every rejection reason), the Receiver's per-stream checks, and the key layout."""

from __future__ import annotations

import math
import re
from pathlib import Path

import msgspec
import pytest

from runtime import keys
from runtime.messages import (
    MAX_MESSAGE_SIZE,
    MESSAGE_TYPES,
    SCHEMA_VERSION,
    Bearings,
    CameraFrame,
    ControllerState,
    GaitCommand,
    Goal,
    GoalReply,
    Message,
    MessageError,
    PoseEstimate,
    Receiver,
    Reject,
    SimTruth,
    decode,
    decode_any,
    encode,
    encode_into,
    tag_of,
    to_jsonable,
)
from tests.fixtures.message_samples import SAMPLES, H

REPO = Path(__file__).resolve().parents[2]


def _raw(message: Message, **changes: object) -> bytes:
    """The message as a builtins map with some fields changed or removed (None value with key '-x' removes)."""
    data = msgspec.to_builtins(message)
    data["type"] = tag_of(type(message))
    for k, v in changes.items():
        if k.startswith("-"):
            data.pop(k[1:])
        else:
            data[k] = v
    return msgspec.msgpack.encode(data)


def _reason(payload: bytes, expected: type[Message]) -> Reject:
    with pytest.raises(MessageError) as info:
        decode(payload, expected)
    return info.value.reason


@pytest.mark.parametrize("message", SAMPLES, ids=lambda m: f"{tag_of(type(m))}")
def test_round_trip(message: Message) -> None:
    data = encode(message)
    assert decode(data, type(message)) == message
    assert decode_any(data) == message
    buf = bytearray()
    assert encode_into(message, buf) == len(data) and bytes(buf) == data
    assert len(data) <= type(message).max_size


def test_every_type_is_sampled_and_tagged_by_class_name() -> None:
    assert {type(m) for m in SAMPLES} == set(MESSAGE_TYPES)
    for t in MESSAGE_TYPES:
        assert tag_of(t) == t.__name__
        assert t.__struct_config__.frozen and t.__struct_config__.forbid_unknown_fields
    assert MAX_MESSAGE_SIZE == CameraFrame.max_size


def test_header_is_on_every_message() -> None:
    data = msgspec.msgpack.decode(encode(SAMPLES[0]))
    assert {"type", "version", "source", "seq", "stamp_ns", "epoch_ns"} <= set(data)
    assert data["version"] == SCHEMA_VERSION


def test_frames_are_full_size() -> None:
    frame = CameraFrame(**H, width=640, height=480, capture_stamp_ns=1, data=bytes(640 * 480 * 3))
    assert decode(encode(frame), CameraFrame).data == frame.data


# --- rejection reasons ------------------------------------------------------------------------------------


def test_malformed() -> None:
    good = SAMPLES[6]
    assert _reason(b"", GaitCommand) == Reject.TRUNCATED
    assert _reason(b"\xc1", GaitCommand) == Reject.MALFORMED
    assert _reason(msgspec.msgpack.encode([1, 2, 3]), GaitCommand) == Reject.MALFORMED  # not a map
    assert _reason(_raw(good, **{"-type": None}), GaitCommand) == Reject.MALFORMED  # no type
    assert _reason(_raw(good, **{"-version": None}), GaitCommand) == Reject.MALFORMED  # no version
    assert _reason(encode(good) + b"\x00", GaitCommand) == Reject.MALFORMED  # trailing bytes


def test_truncated_at_every_length() -> None:
    data = encode(SAMPLES[1])
    reasons = {_reason(data[:n], Bearings) for n in range(len(data))}
    assert reasons <= {Reject.TRUNCATED, Reject.MALFORMED}
    assert Reject.TRUNCATED in reasons


def test_oversized_is_rejected_before_parsing() -> None:
    huge = b"\xc1" * (GaitCommand.max_size + 1)  # would be malformed if it were parsed
    assert _reason(huge, GaitCommand) == Reject.OVERSIZED
    big_frame = CameraFrame(**H, width=1920, height=1080, capture_stamp_ns=1, data=bytes(1920 * 1080 * 3))
    assert len(encode(big_frame)) <= CameraFrame.max_size  # the largest legal frame still fits
    with pytest.raises(MessageError) as info:
        decode_any(b"\x00" * (MAX_MESSAGE_SIZE + 1))
    assert info.value.reason == Reject.OVERSIZED


def test_wrong_version() -> None:
    for version in (0, SCHEMA_VERSION + 1, -1):
        assert _reason(_raw(SAMPLES[6], version=version), GaitCommand) == Reject.WRONG_VERSION
    # A future version may have fields we do not know: still reported as a version problem, not a field one.
    assert _reason(_raw(SAMPLES[6], version=SCHEMA_VERSION + 1, new_field=1), GaitCommand) == Reject.WRONG_VERSION


def test_wrong_type() -> None:
    assert _reason(encode(SAMPLES[10]), GaitCommand) == Reject.WRONG_TYPE  # a Health on the command key
    assert _reason(_raw(SAMPLES[6], type="Nope"), GaitCommand) == Reject.WRONG_TYPE
    with pytest.raises(MessageError) as info:
        decode_any(_raw(SAMPLES[6], type="Nope"))
    assert info.value.reason == Reject.WRONG_TYPE


@pytest.mark.parametrize(
    "changes",
    [
        {"speed_level": "fast"},  # wrong type
        {"speed_level": 99},  # out of range
        {"forward_mps": 7.0},  # out of range
        {"seq": -1},  # negative sequence
        {"source": "a/b"},  # not a name
        {"source": ""},
        {"extra": 1},  # unknown field
        {"-turn_radps": None},  # missing field
        {"stop": True},  # a stop must not move (cross-field)
        {"forward_mps": 0.0},  # level -2 with zero speed (cross-field)
        {"forward_mps": 0.2},  # sign mismatch (cross-field)
    ],
    ids=repr,
)
def test_invalid_fields(changes: dict[str, object]) -> None:
    assert _reason(_raw(SAMPLES[6], **changes), GaitCommand) == Reject.INVALID


def test_invalid_cross_field_rules_of_other_types() -> None:
    assert _reason(_raw(SAMPLES[2], zeta=[1.0, 0.5, 0.2]), Bearings) == Reject.INVALID  # numbers without ok
    assert _reason(_raw(SAMPLES[1], zeta=None), Bearings) == Reject.INVALID  # ok without numbers
    assert _reason(_raw(SAMPLES[4], x_m=1.0), PoseEstimate) == Reject.INVALID  # invalid pose with numbers
    assert _reason(_raw(SAMPLES[3], theta_rad=None), PoseEstimate) == Reject.INVALID
    assert _reason(_raw(SAMPLES[3], status="stale"), PoseEstimate) == Reject.INVALID  # valid but not ok
    assert _reason(_raw(SAMPLES[0], width=5), CameraFrame) == Reject.INVALID  # data length mismatch
    assert _reason(_raw(SAMPLES[0], encoding="rgb8"), CameraFrame) == Reject.INVALID
    assert _reason(_raw(SAMPLES[11], pose=None), Goal) == Reject.INVALID
    assert _reason(_raw(SAMPLES[1], centroids_px=[[1.0, 2.0]] * 33), Bearings) == Reject.INVALID  # too many


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_floats(bad: float) -> None:
    assert _reason(_raw(SAMPLES[6], turn_radps=bad), GaitCommand) == Reject.NON_FINITE  # range-constrained
    assert _reason(_raw(SAMPLES[1], zeta=[2.0, bad, 1.0]), Bearings) == Reject.NON_FINITE  # inside a tuple
    assert _reason(_raw(SAMPLES[1], centroids_px=[[1.0, bad]]), Bearings) == Reject.NON_FINITE  # nested
    assert _reason(_raw(SAMPLES[5], phi=bad), ControllerState) == Reject.NON_FINITE
    assert _reason(_raw(SAMPLES[9], x_m=bad), SimTruth) == Reject.NON_FINITE


def test_encode_refuses_what_a_receiver_would_reject() -> None:
    with pytest.raises(MessageError) as info:
        encode(GaitCommand(**H, speed_level=1, forward_mps=0.1, turn_radps=math.nan))
    assert info.value.reason == Reject.NON_FINITE
    with pytest.raises(MessageError) as info:
        encode(PoseEstimate(**H, valid=True, status="OK", bearings_seq=0, bearings_stamp_ns=0, frame_stamp_ns=0))
    assert info.value.reason == Reject.INVALID
    with pytest.raises(MessageError):
        encode(GaitCommand(**{**H, "source": "has space"}, speed_level=0, forward_mps=0.0, turn_radps=0.0))


def test_to_jsonable_shortens_frames() -> None:
    j = to_jsonable(CameraFrame(**H, width=640, height=480, capture_stamp_ns=1, data=bytes(640 * 480 * 3)))
    assert j["type"] == "CameraFrame" and j["data"] == {"bytes": 921600}
    assert to_jsonable(SAMPLES[6])["forward_mps"] == -0.2


# --- the Receiver -----------------------------------------------------------------------------------------


def _cmd(seq: int, stamp_ns: int, epoch_ns: int = 5, source: str = "supervisor") -> bytes:
    return encode(GaitCommand(source=source, seq=seq, stamp_ns=stamp_ns, epoch_ns=epoch_ns, speed_level=1,
                              forward_mps=0.1, turn_radps=0.0))


class Clock:
    def __init__(self, now_ns: int) -> None:
        self.now_ns = now_ns

    def __call__(self) -> int:
        return self.now_ns


def test_receiver_accepts_in_order_and_counts_each_reason() -> None:
    clock = Clock(10_000_000_000)
    r: Receiver[GaitCommand] = Receiver(GaitCommand, max_age_s=0.1, clock_ns=clock)
    t = clock.now_ns
    assert r.accept(_cmd(0, t - 1_000_000)).seq == 0
    assert r.accept(_cmd(2, t)).seq == 2  # a gap is fine (ring delivery drops)
    cases = [
        (_cmd(2, t), Reject.DUPLICATE),
        (_cmd(1, t), Reject.OUT_OF_ORDER),
        (_cmd(3, t - 200_000_000), Reject.STALE),
        (_cmd(3, t + 50_000_000), Reject.FUTURE),
        (_cmd(3, t, epoch_ns=4), Reject.OUT_OF_ORDER),  # an older incarnation of the source: a replay
        (b"\xc1", Reject.MALFORMED),
        (encode(SAMPLES[10]), Reject.WRONG_TYPE),
    ]
    for payload, reason in cases:
        with pytest.raises(MessageError) as info:
            r.accept(payload)
        assert info.value.reason == reason
        assert r.last_rejection is info.value
        assert r.offer(payload) is None
    assert r.counts == {
        "accepted": 2, "duplicate": 2, "out_of_order": 4, "stale": 2, "future": 2, "malformed": 2, "wrong_type": 2,
    }


def test_receiver_restarted_source_and_independent_sources() -> None:
    clock = Clock(10_000_000_000)
    r: Receiver[GaitCommand] = Receiver(GaitCommand, max_age_s=1.0, clock_ns=clock)
    t = clock.now_ns
    r.accept(_cmd(50, t, epoch_ns=5))
    assert r.accept(_cmd(0, t, epoch_ns=6)).seq == 0  # restarted: a newer epoch starts the sequence again
    assert r.accept(_cmd(0, t, epoch_ns=5, source="other")).seq == 0  # sources are tracked separately
    assert r.accept(_cmd(0, t, epoch_ns=6), key="rhex/x/other/key").seq == 0  # ... and so are keys
    r2: Receiver[GaitCommand] = Receiver(GaitCommand, max_age_s=None, clock_ns=clock)
    assert r2.accept(_cmd(0, 1)).seq == 0  # no age check across hosts


def test_receiver_tracks_a_bounded_number_of_sources() -> None:
    r: Receiver[GaitCommand] = Receiver(GaitCommand, max_age_s=None)
    for i in range(Receiver.MAX_TRACKED_SOURCES * 3):
        r.accept(_cmd(0, 1, source=f"s{i}"))
    assert len(r._last) == Receiver.MAX_TRACKED_SOURCES


def test_receiver_rejects_bad_max_age() -> None:
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError):
            Receiver(GaitCommand, max_age_s=bad)


def test_any_type_receiver() -> None:
    r: Receiver[Message] = Receiver(None, max_age_s=None)
    assert [type(r.accept(encode(m), key=f"k{i}")) for i, m in enumerate(SAMPLES)] == [type(m) for m in SAMPLES]


# --- keys -------------------------------------------------------------------------------------------------


def test_keys_are_rooted_per_robot() -> None:
    assert keys.POSE.key("rhex1") == "rhex/rhex1/pose/estimate"
    assert keys.HEALTH.key("rhex1", "vision") == "rhex/rhex1/health/vision"
    assert keys.alive_key("rhex1", "driver") == "rhex/rhex1/alive/driver"
    assert keys.process_of_alive_key("rhex1", "rhex/rhex1/alive/driver") == "driver"
    assert keys.process_of_alive_key("rhex1", "rhex/rhex2/alive/driver") is None
    for s in keys.STREAMS:
        assert s.key("r2", "p").startswith("rhex/r2/")
    for bad in ("", "a/b", "*", "**", "a$b", "x" * 33, "a b"):
        with pytest.raises(keys.KeyLayoutError):
            keys.robot_root(bad)
    with pytest.raises(keys.KeyLayoutError):
        keys.HEALTH.key("rhex1")


def test_the_brief_key_layout() -> None:
    suffixes = {s.suffix for s in keys.STREAMS}
    assert suffixes == {
        "camera/frame", "vision/bearings", "pose/estimate", "control/state", "control/goal", "drive/command",
        "drive/status", "sim/truth", "health/{process}",
    }
    assert keys.GOAL.queryable and keys.GOAL.reply is GoalReply


def test_every_subscribed_stream_has_a_publisher_and_every_output_a_consumer() -> None:
    for name, io in keys.PROCESSES.items():
        for stream in io.subscribes + io.queries:
            assert keys.publishers_of(stream), f"{name} subscribes to {stream.suffix}, which nobody publishes"
    wildcard = any(p.subscribes_all for p in keys.PROCESSES.values())
    for stream in keys.STREAMS:
        assert keys.publishers_of(stream), f"nobody publishes {stream.suffix}"
        assert keys.subscribers_of(stream) or (wildcard and not stream.queryable), f"nobody reads {stream.suffix}"


def test_delivery_choices_are_deliberate() -> None:
    # State that is only useful fresh: latest wins, bounded age.
    for s in (keys.CAMERA_FRAME, keys.BEARINGS, keys.POSE, keys.GAIT_COMMAND, keys.DRIVER_STATUS):
        assert (s.delivery, s.capacity) == ("ring", 1) and s.max_age_s is not None
    # Records where the consumer wants every message: in order, bounded.
    for s in (keys.SIM_TRUTH, keys.HEALTH):
        assert s.delivery == "fifo" and s.capacity > 1
    assert keys.CAMERA_FRAME.shm and keys.GAIT_COMMAND.express and keys.GAIT_COMMAND.priority == "real_time"


def test_docs_key_table_is_the_generated_one() -> None:
    doc = (REPO / "docs" / "runtime.md").read_text()
    table = keys.key_table()
    assert table in doc, "docs/runtime.md is out of date: paste the output of `python -m runtime.keys`"
    assert re.search(r"\| `rhex/<robot_id>/drive/command` \| GaitCommand \| supervisor \| driver", doc)
