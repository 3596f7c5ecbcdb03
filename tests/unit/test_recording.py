"""The MCAP flight recorder: round trips of every message type, frames policy, provenance, validation, errors.

Files are written to pytest's tmp_path; hand-made files use the mcap package's own Writer, and the
``mcap`` package's reader is used as an independent client of what the Recorder writes.
"""

from __future__ import annotations

import base64
import hashlib
import importlib.metadata
import io
import json
import platform
import socket
import threading
from pathlib import Path
from typing import Any

import msgspec
import pytest
from mcap.exceptions import EndOfFile
from mcap.reader import NonSeekingReader, make_reader
from mcap.writer import CompressionType, Writer

from runtime import keys
from runtime.config import config_to_dict, default_config
from runtime.messages import (
    MESSAGE_TYPES,
    SCHEMA_VERSION,
    CameraFrame,
    ControllerState,
    GaitCommand,
    Message,
    MessageError,
    PoseEstimate,
    SimTruth,
    tag_of,
)
from runtime.recording import (
    FORMAT,
    FORMAT_VERSION,
    PROVENANCE_KEY,
    PROVENANCE_SCHEMA_NAME,
    Recorder,
    RecordingError,
    RecordingExistsError,
    file_sha256,
    git_state,
    is_replay,
    parse_frames_policy,
    provenance,
    read_recording,
    schema_bytes,
)
from tests.fixtures.message_samples import H, keyed_samples

REPO = Path(__file__).resolve().parents[2]
ROBOT = "rhex1"
FRAME_KEY = keys.CAMERA_FRAME.key(ROBOT)


def _frame(seq: int, stamp_ns: int = 2_000_000_000) -> CameraFrame:
    return CameraFrame(
        **{**H, "seq": seq, "stamp_ns": stamp_ns + seq},
        width=4,
        height=2,
        capture_stamp_ns=stamp_ns - 1,
        data=bytes((seq + i) % 256 for i in range(24)),
    )


# One valid instance (more for types with alternatives) of every message type, each with the key it travels on.
SAMPLES: list[tuple[str, Message]] = keyed_samples(ROBOT)


def _prov(**kwargs: Any) -> dict[str, Any]:
    return provenance(**kwargs)


def _record_samples(path: Path, **recorder_args: Any) -> list[tuple[str, Message, int, int]]:
    """Write SAMPLES with distinct stamps, in reverse log-time order; return what should read back, in order."""
    expected = []
    with Recorder(path, provenance=_prov(), **recorder_args) as recorder:
        for i, (key, message) in reversed(list(enumerate(SAMPLES))):
            stamped = msgspec.structs.replace(message, seq=i, stamp_ns=1_000_000_000 + 10 * i)
            log_time = None if i % 2 else 5_000_000_000 + 10 * i  # half logged at their stamp
            recorder.record(key, stamped, log_time)
            expected.append((key, stamped, stamped.stamp_ns, stamped.stamp_ns if log_time is None else log_time))
    return sorted(expected, key=lambda e: e[3])


def _first_line_names(error: pytest.ExceptionInfo[RecordingError], path: Path) -> str:
    text = str(error.value)
    assert "\n" not in text and str(path) in text, text
    return text


def _provenance_data(tmp_path: Path, **changes: Any) -> bytes:
    """The provenance JSON of a real recording, with some fields changed."""
    source = tmp_path / "source.mcap"
    if not source.exists():
        Recorder(source, provenance=_prov()).close()
    with open(source, "rb") as f:
        ((_, _, message),) = make_reader(f).iter_messages(topics=[PROVENANCE_KEY])
    return json.dumps({**json.loads(message.data), **changes}).encode()


def _hand_written(path: Path, records: list[tuple[str, str, bytes, bytes]]) -> None:
    """An MCAP file written with the mcap package: (topic, schema name, schema data, message data) in order."""
    with open(path, "wb") as f:
        writer = Writer(f, compression=CompressionType.NONE)
        writer.start()
        channels: dict[tuple[str, str, bytes], int] = {}
        for i, (topic, name, schema, data) in enumerate(records):
            if (topic, name, schema) not in channels:
                schema_id = writer.register_schema(name, "jsonschema", schema)
                channels[(topic, name, schema)] = writer.register_channel(topic, "json", schema_id)
            writer.add_message(channels[(topic, name, schema)], log_time=100 + i, data=data, publish_time=100 + i)
        writer.finish()


def _with_provenance(tmp_path: Path, path: Path, records: list[tuple[str, str, bytes, bytes]]) -> None:
    prov = (PROVENANCE_KEY, PROVENANCE_SCHEMA_NAME, _provenance_schema(), _provenance_data(tmp_path))
    _hand_written(path, [prov, *records])


def _provenance_schema() -> bytes:
    from runtime.recording import Provenance

    return schema_bytes(Provenance)


# --- round trip ---------------------------------------------------------------------------------------------


def test_samples_cover_every_message_type() -> None:
    assert {type(m) for _, m in SAMPLES} == set(MESSAGE_TYPES)


def test_round_trip_of_every_message_type_in_log_time_order(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    expected = _record_samples(path)
    recording = read_recording(path)
    got = [tuple(m) for m in recording.messages()]
    assert got == expected
    assert all(type(m.message) is type(e[1]) for m, e in zip(recording.messages(), expected, strict=True))
    counts: dict[str, int] = {}
    for key, _ in SAMPLES:
        counts[key] = counts.get(key, 0) + 1
    assert recording.validate() == counts
    assert recording.counts() == counts
    assert recording.summary is not None and recording.summary["messages"] == counts
    assert recording.channels[keys.GOAL.key(ROBOT)] == ["Goal", "GoalReply"]  # two types on one key
    only_pose = [m.message for m in recording.messages(keys=[keys.POSE.key(ROBOT)])]
    assert [type(m) for m in only_pose] == [PoseEstimate, PoseEstimate]


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_full_size_frame_and_compressions(tmp_path: Path, compression: Any) -> None:
    path = tmp_path / f"{compression}.mcap"
    frame = CameraFrame(**H, width=640, height=480, capture_stamp_ns=1, data=bytes(range(256)) * 3600)
    with Recorder(path, provenance=_prov(), compression=compression) as recorder:
        recorder.record(FRAME_KEY, frame, 7)
    ((key, message, publish, log),) = read_recording(path).messages()
    assert (key, message, publish, log) == (FRAME_KEY, frame, frame.stamp_ns, 7)


# --- frames policy --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("policy", "kept_seqs"),
    [("all", [0, 1, 2, 3, 4, 5, 6]), ("every:1", [0, 1, 2, 3, 4, 5, 6]), ("every:3", [0, 3, 6]), ("none", [])],
)
def test_frames_policy_keeps_every_kth_frame_per_key(tmp_path: Path, policy: str, kept_seqs: list[int]) -> None:
    path = tmp_path / "frames.mcap"
    other_key = keys.key("rhex2", "camera/frame")
    pose_key, pose = SAMPLES[3]
    with Recorder(path, provenance=_prov(), frames_policy=policy) as recorder:
        for seq in range(7):
            assert recorder.record(FRAME_KEY, _frame(seq)) == (seq in kept_seqs)
            recorder.record(pose_key, msgspec.structs.replace(pose, seq=seq))  # never skipped
        for seq in range(2):
            recorder.record(other_key, _frame(seq))
        skipped = {FRAME_KEY: 7 - len(kept_seqs), other_key: 2 - len([s for s in kept_seqs if s < 2])}
        assert recorder.summary()["frames_skipped"] == {k: n for k, n in skipped.items() if n}
    recording = read_recording(path)
    assert [m.message.seq for m in recording.messages(keys=[FRAME_KEY])] == kept_seqs
    assert len(list(recording.messages(keys=[pose_key]))) == 7
    assert recording.summary is not None
    assert recording.summary["frames_skipped"].get(FRAME_KEY, 0) == 7 - len(kept_seqs)
    assert recording.summary["frames_policy"] == policy
    assert recording.provenance["frames_policy"] == policy


@pytest.mark.parametrize("policy", ["every:0", "every:-1", "every:x", "every", "some", "", "every:1.5"])
def test_bad_frames_policy(policy: str, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="frames policy"):
        parse_frames_policy(policy)
    with pytest.raises(ValueError, match="frames policy"):
        Recorder(tmp_path / "x.mcap", provenance=_prov(), frames_policy=policy)
    assert not (tmp_path / "x.mcap").exists()


# --- provenance -------------------------------------------------------------------------------------------


def test_provenance_is_first_and_hashes_are_right(tmp_path: Path) -> None:
    calibration = tmp_path / "camera.toml"
    calibration.write_text("fx = 500.0\n")
    colours = tmp_path / "colours.npy"
    colours.write_bytes(bytes(range(256)) * 1000)
    prov = provenance(
        {"camera.calibration": calibration, "vision.colours": str(colours)},
        {"vision": {"threshold": 0.5, "table": colours}, "supervisor": default_config()},
    )
    prov["operator_note"] = "bench run"  # anything the caller adds is kept
    path = tmp_path / "run.mcap"
    with Recorder(path, provenance=prov) as recorder:
        key, message = SAMPLES[6]
        recorder.record(key, message, 1)  # earlier log time than the provenance: still first in the file
    with open(path, "rb") as f:
        first_schema, first_channel, first = next(iter(make_reader(f).iter_messages(log_time_order=False)))
    assert first_channel.topic == PROVENANCE_KEY and first_schema is not None
    assert first_schema.name == PROVENANCE_SCHEMA_NAME and first_schema.encoding == "jsonschema"

    got = read_recording(path).provenance
    assert got == json.loads(first.data)
    assert got["files"]["camera.calibration"] == {
        "path": str(calibration.resolve()),
        "sha256": hashlib.sha256(b"fx = 500.0\n").hexdigest(),
        "size_bytes": 11,
    }
    assert got["files"]["vision.colours"]["sha256"] == hashlib.sha256(colours.read_bytes()).hexdigest()
    assert file_sha256(colours) == got["files"]["vision.colours"]["sha256"]
    assert got["configs"]["vision"] == {"threshold": 0.5, "table": str(colours)}
    assert got["configs"]["supervisor"] == json.loads(json.dumps(config_to_dict(default_config())))
    assert got["operator_note"] == "bench run"
    assert got["format"] == FORMAT and got["format_version"] == FORMAT_VERSION
    assert got["schema_version"] == SCHEMA_VERSION
    assert got["package_version"] == importlib.metadata.version("rhex-servo")
    assert got["hostname"] == socket.gethostname()
    assert got["python_version"] == platform.python_version()
    assert got["replayed"] is False and got["replay_of"] is None
    assert got["started_unix_ns"] > 1_600_000_000 * 10**9 and got["started_monotonic_ns"] > 0
    assert first.log_time == got["started_monotonic_ns"]
    revision, dirty = git_state()
    assert got["git_revision"] == revision and got["git_dirty"] == dirty
    if revision is not None:
        assert len(revision) == 40 and int(revision, 16) >= 0 and isinstance(dirty, bool)


def test_git_state_outside_a_checkout_top(tmp_path: Path) -> None:
    assert git_state(tmp_path) == (None, None)  # not a repository
    assert git_state(REPO / "runtime") == (None, None)  # inside one, but not its top: not "run from a checkout"


def test_provenance_rejects_what_json_cannot_carry_and_missing_files(tmp_path: Path) -> None:
    with pytest.raises(TypeError, match="configs"):
        provenance(configs={"vision": {"bad": object()}})
    with pytest.raises(FileNotFoundError):
        provenance({"calibration": tmp_path / "missing.toml"})


def test_recorder_owns_its_fields_and_needs_a_full_provenance(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    with pytest.raises(ValueError, match="frames_policy"):
        Recorder(path, provenance={**_prov(), "frames_policy": "all"})
    with pytest.raises(ValueError, match="provenance"):
        Recorder(path, provenance={"files": {}})
    assert not path.exists()


def test_replays_are_marked(tmp_path: Path) -> None:
    live = tmp_path / "live.mcap"
    _record_samples(live)
    replay = tmp_path / "replay.mcap"
    with Recorder(replay, provenance=provenance(replay_of=live)) as recorder:
        key, message = SAMPLES[3]
        recorder.record(key, message)
    assert is_replay(replay) and not is_replay(live)
    recording = read_recording(replay)
    assert recording.replayed
    assert recording.provenance["replay_of"]["sha256"] == file_sha256(live)
    assert read_recording(tmp_path / "live.mcap").provenance["replayed"] is False
    assert provenance(replayed=True)["replayed"] is True


# --- validation -----------------------------------------------------------------------------------------------


def _gait_record(data: dict[str, Any], key: str = keys.GAIT_COMMAND.key(ROBOT)) -> tuple[str, str, bytes, bytes]:
    message = {
        "type": "GaitCommand",
        "source": "test",
        "seq": 1,
        "stamp_ns": 5,
        "epoch_ns": 0,
        "version": SCHEMA_VERSION,
        "speed_level": 1,
        "forward_mps": 0.1,
        "turn_radps": 0.0,
        "stop": False,
        "frame_stamp_ns": None,
        **data,
    }
    return key, "GaitCommand", schema_bytes(GaitCommand), json.dumps(message).encode()


def test_hand_written_valid_file_reads(tmp_path: Path) -> None:
    path = tmp_path / "hand.mcap"
    _with_provenance(tmp_path, path, [_gait_record({}), _gait_record({"seq": 2})])
    recording = read_recording(path)
    assert recording.validate() == {keys.GAIT_COMMAND.key(ROBOT): 2}
    assert [m.message.seq for m in recording.messages()] == [1, 2]


@pytest.mark.parametrize(
    ("change", "words"),
    [
        ({"speed_level": 99}, "speed_level"),  # out of the schema's range
        ({"source": "bad/name"}, "source"),  # pattern
        ({"extra": 1}, "extra"),  # additionalProperties: false
        ({"type": "Goal"}, "GaitCommand"),  # another type on the channel
        ({"forward_mps": "fast"}, "forward_mps"),  # wrong JSON type
        ({"stop": True}, "stop"),  # a cross-field rule JSON Schema cannot state
    ],
)
def test_validation_catches_a_message_that_does_not_match_its_schema(
    tmp_path: Path, change: dict[str, Any], words: str
) -> None:
    path = tmp_path / "bad.mcap"
    _with_provenance(tmp_path, path, [_gait_record({}), _gait_record({"seq": 2, **change})])
    recording = read_recording(path)  # opening only reads the provenance
    with pytest.raises(RecordingError) as error:
        recording.validate()
    text = _first_line_names(error, path)
    assert "GaitCommand" in text and words in text and keys.GAIT_COMMAND.key(ROBOT) in text
    with pytest.raises(RecordingError):
        list(recording.messages())


def test_missing_required_field_and_wrong_version_are_caught(tmp_path: Path) -> None:
    path = tmp_path / "missing.mcap"
    key, name, schema, data = _gait_record({})
    body = json.loads(data)
    del body["speed_level"]
    _with_provenance(tmp_path, path, [(key, name, schema, json.dumps(body).encode())])
    with pytest.raises(RecordingError, match="speed_level"):
        read_recording(path).validate()
    old = tmp_path / "old.mcap"
    _with_provenance(tmp_path, old, [_gait_record({"version": SCHEMA_VERSION + 1})])
    with pytest.raises(RecordingError, match="version"):
        read_recording(old).validate()


def test_validation_catches_a_schema_that_differs_from_this_build(tmp_path: Path) -> None:
    path = tmp_path / "schema.mcap"
    key, name, schema, data = _gait_record({})
    loose = json.loads(schema)
    loose["properties"]["speed_level"]["maximum"] = 100
    _with_provenance(tmp_path, path, [(key, name, json.dumps(loose).encode(), data)])
    with pytest.raises(RecordingError, match="differs"):
        read_recording(path).validate()


def test_unknown_schema_name_is_an_error(tmp_path: Path) -> None:
    path = tmp_path / "unknown.mcap"
    _with_provenance(tmp_path, path, [("rhex/rhex1/odd", "Odometry", b'{"type": "object"}', b"{}")])
    with pytest.raises(RecordingError, match="Odometry"):
        read_recording(path).validate()


def test_record_validates_before_writing(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    key, pose = SAMPLES[3]
    with Recorder(path, provenance=_prov()) as recorder:
        with pytest.raises(MessageError):
            recorder.record(key, msgspec.structs.replace(pose, x_m=float("nan")))  # JSON would make it null
        with pytest.raises(ValueError, match="reserved"):
            recorder.record(PROVENANCE_KEY, pose)
        with pytest.raises(TypeError):
            recorder.record(key, {"type": "PoseEstimate"})  # type: ignore[arg-type]
        with pytest.raises(ValueError, match="log_time"):
            recorder.record(key, pose, -1)
    with pytest.raises(RecordingError, match="closed"):
        recorder.record(key, pose)
    recorder.close()  # idempotent
    assert read_recording(path).validate() == {}


def test_closes_cleanly_when_the_block_raises(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    key, pose = SAMPLES[3]
    with pytest.raises(RuntimeError, match="boom"), Recorder(path, provenance=_prov()) as recorder:
        recorder.record(key, pose)
        raise RuntimeError("boom")
    assert read_recording(path).validate() == {key: 1}


def test_record_from_several_threads(tmp_path: Path) -> None:
    path = tmp_path / "threads.mcap"
    key, pose = SAMPLES[3]
    with Recorder(path, provenance=_prov(), chunk_size=2048) as recorder:

        def work(source: str) -> None:
            for seq in range(150):
                recorder.record(f"{key}/{source}", msgspec.structs.replace(pose, source=source, seq=seq))
                if seq % 50 == 0:
                    recorder.flush()

        threads = [threading.Thread(target=work, args=(f"s{i}",)) for i in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    counts = read_recording(path).validate()
    assert counts == {f"{key}/s{i}": 150 for i in range(4)}


# --- errors -----------------------------------------------------------------------------------------------------


def test_truncated_file_is_an_error(tmp_path: Path) -> None:
    path = tmp_path / "full.mcap"
    _record_samples(path, compression="none", chunk_size=512)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    for length in (len(data) - 1, len(data) - 30, len(data) // 2, 200, 20, 9, 8, 3, 0):
        cut.write_bytes(data[:length])
        with pytest.raises(RecordingError) as error:
            read_recording(cut)
        text = _first_line_names(error, cut)
        assert ("truncated" in text) if length >= 8 else ("not an MCAP" in text), (length, text)


def test_corrupt_chunk_is_an_error(tmp_path: Path) -> None:
    path = tmp_path / "full.mcap"
    _record_samples(path, compression="none", chunk_size=512)
    data = bytearray(path.read_bytes())
    at = data.index(b'"GaitCommand"')  # inside a chunk's message data: the chunk CRC no longer matches
    data[at + 2] ^= 0x20
    path.write_bytes(bytes(data))
    with pytest.raises(RecordingError) as error:
        read_recording(path).validate()
    assert "corrupt" in _first_line_names(error, path)


def test_foreign_files_are_errors(tmp_path: Path) -> None:
    text = tmp_path / "notes.mcap"
    text.write_text("this is not an MCAP file\n" * 10)
    missing = tmp_path / "missing.mcap"
    for path, words in ((text, "not an MCAP"), (missing, "no such file")):
        with pytest.raises(RecordingError) as error:
            read_recording(path)
        assert words in _first_line_names(error, path)

    other = tmp_path / "other.mcap"  # a valid MCAP file from someone else
    _hand_written(other, [("/odom", "Odometry", b'{"type": "object"}', b'{"x": 1}')])
    with open(other, "rb") as f:
        assert len(list(make_reader(f).iter_messages())) == 1  # the mcap package reads it
    with pytest.raises(RecordingError) as error:
        read_recording(other)
    assert PROVENANCE_KEY in _first_line_names(error, other)


@pytest.mark.parametrize(
    ("changes", "words"),
    [
        ({"schema_version": SCHEMA_VERSION + 1}, "schema version"),
        ({"format_version": FORMAT_VERSION + 1}, "format version"),
        ({"format": "something-else"}, "not a rhex-servo recording"),
        ({"hostname": 5}, "invalid provenance"),
    ],
)
def test_provenance_of_another_version_or_kind_is_an_error(tmp_path: Path, changes: dict[str, Any], words: str) -> None:
    path = tmp_path / "v.mcap"
    prov = (PROVENANCE_KEY, PROVENANCE_SCHEMA_NAME, _provenance_schema(), _provenance_data(tmp_path, **changes))
    _hand_written(path, [prov, _gait_record({})])
    with pytest.raises(RecordingError) as error:
        read_recording(path)
    assert words in _first_line_names(error, path)


def test_provenance_must_come_first_and_once(tmp_path: Path) -> None:
    prov = (PROVENANCE_KEY, PROVENANCE_SCHEMA_NAME, _provenance_schema(), _provenance_data(tmp_path))
    late = tmp_path / "late.mcap"
    _hand_written(late, [_gait_record({}), prov])
    with pytest.raises(RecordingError, match="first message"):
        read_recording(late)
    twice = tmp_path / "twice.mcap"
    _hand_written(twice, [prov, prov])
    with pytest.raises(RecordingError, match="2 provenance messages"):
        read_recording(twice)


def test_never_overwrites_without_force(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    path.write_bytes(b"precious")
    with pytest.raises(RecordingExistsError) as error:
        Recorder(path, provenance=_prov())
    assert isinstance(error.value, FileExistsError) and isinstance(error.value, RecordingError)
    _first_line_names(error, path)
    assert path.read_bytes() == b"precious"
    with Recorder(path, provenance=_prov(), force=True) as recorder:
        key, message = SAMPLES[0]
        recorder.record(key, message)
    assert read_recording(path).validate() == {key: 1}


# --- an independent client ----------------------------------------------------------------------------------


def test_the_mcap_packages_reader_reads_the_file(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    expected = _record_samples(path)
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == len(SAMPLES) + 1
        records = list(reader.iter_messages())
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert "rhex-servo/summary" in metadata
    assert {c.topic for _, c, _ in records} == {k for k, _ in SAMPLES} | {PROVENANCE_KEY}
    ours = [(c.topic, s, m) for s, c, m in records if c.topic != PROVENANCE_KEY]
    assert [(t, m.publish_time, m.log_time) for t, _, m in ours] == [(e[0], e[2], e[3]) for e in expected]
    for (topic, schema, message), (_, original, _, _) in zip(ours, expected, strict=True):
        assert schema is not None and schema.encoding == "jsonschema" and schema.name == tag_of(type(original))
        document = json.loads(message.data)
        schema_doc = json.loads(schema.data)
        assert schema_doc["type"] == "object"  # Foxglove wants an object schema at the root
        assert set(schema_doc["required"]) <= set(document) <= set(schema_doc["properties"])
        assert document["type"] == tag_of(type(original)) and document["seq"] == original.seq
        assert message.sequence == original.seq
        if isinstance(original, CameraFrame):
            assert schema_doc["properties"]["data"] == {"type": "string", "contentEncoding": "base64"}
            assert base64.b64decode(document["data"]) == original.data
        assert topic.startswith("rhex/rhex1/")
    # A linear (non-seeking) read with CRC checks sees the same messages in file order.
    linear = list(
        NonSeekingReader(io.BytesIO(path.read_bytes()), validate_crcs=True).iter_messages(log_time_order=False)
    )
    assert linear[0][1].topic == PROVENANCE_KEY and len(linear) == len(records)


def test_a_recorder_killed_before_close_leaves_a_truncated_file(tmp_path: Path) -> None:
    path = tmp_path / "live.mcap"
    snapshot = tmp_path / "killed.mcap"
    key, pose = SAMPLES[3]
    with Recorder(path, provenance=_prov()) as recorder:
        for seq in range(20):
            recorder.record(key, msgspec.structs.replace(pose, seq=seq))
        recorder.flush()
        snapshot.write_bytes(path.read_bytes())  # what a SIGKILL now would leave on disk
    with pytest.raises(RecordingError) as error:
        read_recording(snapshot)
    assert "truncated" in _first_line_names(error, snapshot)
    read = 0
    with open(snapshot, "rb") as f, pytest.raises(EndOfFile):  # the flushed chunk is complete on disk
        for _ in NonSeekingReader(f).iter_messages(log_time_order=False):
            read += 1
    assert read == 21  # the provenance and the 20 messages: what `mcap recover` would salvage
    assert read_recording(path).validate() == {key: 20}


# --- Foxglove-schema channels -----------------------------------------------------------------------------------


def _foxglove_inputs() -> list[tuple[str, Message, int]]:
    """A 3 s run at 20 Hz: frames (64 × 48), truth walking along its heading, poses (every 7th invalid), a goal."""
    import numpy as np

    u, v = np.meshgrid(np.arange(64), np.arange(48))
    image = np.stack([4 * u % 256, 5 * v % 256, (2 * u + 3 * v) % 256], axis=-1).astype(np.uint8).tobytes()
    out: list[tuple[str, Message, int]] = []
    for i in range(60):
        t = 3_000_000_000 + i * 50_000_000
        h: dict[str, Any] = {**H, "seq": i, "stamp_ns": t}
        theta = 0.3 + 0.01 * i
        x, y = -0.4 - 0.002 * i, -2.0 + 0.006 * i
        frame = CameraFrame(**h, width=64, height=48, capture_stamp_ns=t - 1000, data=image)
        out.append((FRAME_KEY, frame, t + 1))
        truth = SimTruth(**h, x_m=x, y_m=y, theta_rad=theta, visible=(True, True, True))
        out.append((keys.SIM_TRUTH.key(ROBOT), truth, t + 2))
        pose = (
            PoseEstimate(**h, valid=False, status="MISSING_BEACON", bearings_seq=i, bearings_stamp_ns=t,
                         frame_stamp_ns=t - 1000)
            if i % 7 == 3
            else PoseEstimate(**h, valid=True, status="OK", x_m=x + 0.01, y_m=y, theta_rad=theta + 0.02,
                              bearings_seq=i, bearings_stamp_ns=t, frame_stamp_ns=t - 1000)
        )  # fmt: skip
        out.append((keys.POSE.key(ROBOT), pose, t + 3))
        if i == 40:
            state = ControllerState(**h, mode="f2", u_forward_mps=0.1, u_turn_radps=0.0, goal=(0.2, -1.4, 0.5))
            out.append((keys.CONTROL_STATE.key(ROBOT), state, t + 4))
    return out


def _record_foxglove_inputs(path: Path, **recorder_args: Any) -> list[tuple[str, Message, int]]:
    inputs = _foxglove_inputs()
    with Recorder(path, provenance=_prov(), **recorder_args) as recorder:
        for key, message, log_time in inputs:
            recorder.record(key, message, log_time)
    return inputs


def _rotate(q: dict[str, float], v: tuple[float, float, float]) -> tuple[float, float, float]:
    """q v q* written out as a rotation matrix (independently of runtime.foxglove.rotate)."""
    x, y, z, w = q["x"], q["y"], q["z"], q["w"]
    m = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    return (sum(m[0][i] * v[i] for i in range(3)), sum(m[1][i] * v[i] for i in range(3)),
            sum(m[2][i] * v[i] for i in range(3)))  # fmt: skip


def test_foxglove_channels_open_as_images_transforms_and_scene(tmp_path: Path) -> None:
    import itertools
    import math

    import cv2
    import numpy as np

    from runtime import foxglove as fg

    cfg = default_config()
    path = tmp_path / "foxglove.mcap"
    inputs = _record_foxglove_inputs(path, frames_policy="every:10", foxglove=True, foxglove_scene=fg.scene_for(cfg))
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None
        records = [(s, c, m) for s, c, m in reader.iter_messages() if c.topic.startswith("/foxglove/")]
    topics = {c.topic: (s.name, s.encoding, c.message_encoding) for s, c, _ in records if s is not None}
    assert topics == {
        "/foxglove/camera/image": ("foxglove.CompressedImage", "jsonschema", "json"),
        "/foxglove/pose/estimate": ("foxglove.FrameTransform", "jsonschema", "json"),
        "/foxglove/pose/truth": ("foxglove.FrameTransform", "jsonschema", "json"),
        "/foxglove/scene/landmark": ("foxglove.SceneUpdate", "jsonschema", "json"),
        "/foxglove/scene/robot": ("foxglove.SceneUpdate", "jsonschema", "json"),
        "/foxglove/scene/trajectory": ("foxglove.SceneUpdate", "jsonschema", "json"),
    }
    by_topic: dict[str, list[tuple[dict[str, Any], int]]] = {}
    for schema, channel, message in records:
        assert schema is not None and schema.data == fg.schema_data(schema.name)  # Foxglove's published schema
        document = json.loads(message.data)
        fg.validate(document, json.loads(schema.data), complete=True)  # the channel's own schema, every field set
        by_topic.setdefault(channel.topic, []).append((document, message.log_time))

    frames = [m for k, m, _ in inputs if k == FRAME_KEY]
    images = by_topic["/foxglove/camera/image"]
    assert len(images) == len(frames[::10]) == 6  # the frames the policy keeps, no others
    for (document, _), frame in zip(images, frames[::10], strict=True):
        assert isinstance(frame, CameraFrame)
        decoded = cv2.imdecode(np.frombuffer(base64.b64decode(document["data"]), np.uint8), cv2.IMREAD_COLOR)
        assert decoded is not None and decoded.shape == (frame.height, frame.width, 3)
        assert np.abs(decoded.astype(float) - np.frombuffer(frame.data, np.uint8).reshape(48, 64, 3)).mean() < 6
        assert document["timestamp"] == {"sec": frame.capture_stamp_ns // 10**9, "nsec": frame.capture_stamp_ns % 10**9}

    for topic, key, child in (
        ("/foxglove/pose/estimate", keys.POSE.key(ROBOT), "base_estimate"),
        ("/foxglove/pose/truth", keys.SIM_TRUTH.key(ROBOT), "base_truth"),
    ):
        sources = [(m, t) for k, m, t in inputs if k == key and getattr(m, "valid", True)]
        transforms = by_topic[topic]
        assert len(transforms) == len(sources) and len(sources) > 40
        for (document, log_time), (source, source_log_time) in zip(transforms, sources, strict=True):
            assert isinstance(source, PoseEstimate | SimTruth) and source.theta_rad is not None
            assert log_time == source_log_time
            assert document["parent_frame_id"] == "world" and document["child_frame_id"] == child
            assert (document["translation"]["x"], document["translation"]["y"]) == (source.x_m, source.y_m)
            forward = _rotate(document["rotation"], (0.0, 1.0, 0.0))  # body +y: where the robot walks
            theta = source.theta_rad
            assert forward == pytest.approx((-math.sin(theta), math.cos(theta), 0.0), abs=1e-12)

    landmarks = [d for d, _ in by_topic["/foxglove/scene/landmark"]]
    assert len(landmarks) == 2  # with the first message, then the goal the supervisor reported
    beacons = {e["id"]: e for e in landmarks[0]["entities"]}["beacons"]["cylinders"]
    assert len(beacons) == 3 and beacons[1]["pose"]["position"] == {"x": 0.0, "y": 0.0, "z": 0.25}
    goal = {e["id"]: e for e in landmarks[1]["entities"]}["goal"]["arrows"][0]
    assert goal["pose"]["position"] == {"x": 0.2, "y": -1.4, "z": 0.0}
    assert _rotate(goal["pose"]["orientation"], (1.0, 0.0, 0.0)) == pytest.approx(
        (-math.sin(0.5), math.cos(0.5), 0.0), abs=1e-12
    )
    trajectory_times = [t for _, t in by_topic["/foxglove/scene/trajectory"]]
    assert 3 <= len(trajectory_times) <= 4  # ≤ 1 Hz over 3 s, and the last one written on close
    assert all(b - a >= 10**9 for a, b in itertools.pairwise(trajectory_times[:-1]))  # the last: on close
    last = {e["id"]: e for e in by_topic["/foxglove/scene/trajectory"][-1][0]["entities"]}
    truth_points = last["trajectory/truth"]["lines"][0]["points"]
    assert len(truth_points) == 60 and truth_points[-1]["y"] == pytest.approx(-2.0 + 0.006 * 59)

    recording = read_recording(path)
    counts = recording.validate()  # also checks the Foxglove channels against their schemas
    assert not any(k.startswith("/foxglove/") for k in counts)
    assert all(k.startswith("rhex/") for k in recording.channels)
    assert recording.foxglove_channels == {t: name for t, (name, _, _) in topics.items()}
    fox_counts = {t: len(v) for t, v in by_topic.items()}
    assert recording.validate_foxglove() == recording.foxglove_counts() == fox_counts
    assert recording.summary is not None and recording.summary["foxglove_messages"] == fox_counts
    assert [t for t, _, _, _ in recording.foxglove_messages()] == [c.topic for _, c, _ in records]


def test_foxglove_channels_leave_the_recorders_own_channels_as_they_were(tmp_path: Path) -> None:
    plain, with_foxglove = tmp_path / "plain.mcap", tmp_path / "foxglove.mcap"
    _record_foxglove_inputs(plain, frames_policy="every:10")
    _record_foxglove_inputs(with_foxglove, frames_policy="every:10", foxglove=True)

    def own(path: Path) -> list[tuple[str, str, bytes, int, int, int]]:
        with open(path, "rb") as f:
            return [(c.topic, s.name if s else "", m.data, m.log_time, m.publish_time, m.sequence)
                    for s, c, m in make_reader(f).iter_messages() if c.topic.startswith("rhex/rhex1/")]  # fmt: skip

    assert own(plain) == own(with_foxglove) and len(own(plain)) > 100
    a, b = read_recording(plain), read_recording(with_foxglove)
    assert list(a.messages()) == list(b.messages())
    assert a.validate() == b.validate() and a.counts() == b.counts() and a.channels == b.channels
    assert a.foxglove_channels == {} and a.validate_foxglove() == {}
    assert b.summary is not None and b.summary["messages"] == a.counts()


def test_a_foxglove_message_that_does_not_match_its_schema_is_caught(tmp_path: Path) -> None:
    from runtime import foxglove as fg

    good = fg.frame_transform(0.1, 0.2, 0.3, 5, "base_truth")
    bad = {**good, "timestamp": {"sec": 0, "nsec": 2_000_000_000}}
    schema = fg.schema_data(fg.FRAME_TRANSFORM)
    path = tmp_path / "bad-foxglove.mcap"
    records = [("/foxglove/pose/truth", fg.FRAME_TRANSFORM, schema, json.dumps(d).encode()) for d in (good, bad)]
    _with_provenance(tmp_path, path, [_gait_record({}), *records])
    recording = read_recording(path)
    assert recording.foxglove_channels == {"/foxglove/pose/truth": fg.FRAME_TRANSFORM}
    assert [m.message.seq for m in recording.messages()] == [1]  # the rhex-servo messages still read
    with pytest.raises(RecordingError) as error:
        recording.validate()
    text = _first_line_names(error, path)
    assert "/foxglove/pose/truth" in text and "nsec" in text and "maximum" in text


def test_foxglove_scene_needs_foxglove_and_format_1_still_reads(tmp_path: Path) -> None:
    from runtime import foxglove as fg

    with pytest.raises(ValueError, match="foxglove"):
        Recorder(tmp_path / "x.mcap", provenance=_prov(), foxglove_scene=fg.Scene(goal=(0.0, 0.0, 0.0)))
    assert not (tmp_path / "x.mcap").exists()
    old = tmp_path / "v1.mcap"
    prov = (PROVENANCE_KEY, PROVENANCE_SCHEMA_NAME, _provenance_schema(), _provenance_data(tmp_path, format_version=1))
    _hand_written(old, [prov, _gait_record({})])
    assert read_recording(old).validate() == {keys.GAIT_COMMAND.key(ROBOT): 1}
