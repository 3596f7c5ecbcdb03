"""Coverage-guided fuzzing of every decoder the robot exposes: ``rhex-servo bench fuzz [--runs N] [--target T]``.

Each target is a function of one input (bytes) around one decoder: every Zenoh message type
(:func:`runtime.messages.decode` with the type, and :func:`~runtime.messages.decode_any`), CAN frames both
ways (:func:`drivers.gait_protocol.decode` on arbitrary 11-bit IDs and 0-8-byte payloads, the same with a
correct CRC, cantools' decoding of ``drivers/rhex_gait.dbc``, encode → decode round trips, the CRC and the
rolling counters), the configuration loader (a file's text and ``--set`` arguments), the colour table (a
file's bytes, and its fields), camera calibration and landmark loaders, and the MCAP recording reader (a
file's bytes, and its records). Inputs are mutated by libFuzzer through atheris, guided by the coverage of
the decoder's modules (listed per target: atheris instruments their Python bytecode; C code such as
msgspec, OpenCV's FileStorage parser and zlib is exercised but not measured), starting from a seed corpus of
real inputs (bench/fuzz_corpus.py).

An input is *accepted* (the decoder returned; the target then checks what the decoder promises, e.g. that
an accepted message passes validation and survives a round trip), *rejected* with a documented error
(counted per type, e.g. ``MessageError[truncated]``, ``CrcError``, ``ConfigError``), or a *crash*: any other
exception, including a broken promise (:class:`PropertyError`), or the fuzzing process dying (a signal,
libFuzzer's out-of-memory limit). A call that takes longer than :data:`HANG_S` is a *hang* if it does again
when timed at once (so that a passing load on the machine is not one; libFuzzer's ``-timeout`` kills a call
that never returns, also a hang). Each crash's input is saved under
``--artifacts`` and reproduces with ``python -m bench.fuzz --replay TARGET FILE``.

Every target runs in its own process (``python -m bench.fuzz --worker TARGET``: atheris.Fuzz ends the
process); this parent runs them one after another (``--jobs`` for more at once), restarts one that died on
an input (without it) for its remaining runs, and prints a table: inputs tried, executions per second,
coverage (libFuzzer's ``cov``: edges of the instrumented code reached, and ``ft``: features, edges with hit
counts), corpus size, accepted, crashes, hangs, and the rejections by type. ``--json FILE`` writes every
figure. tests/unit/test_fuzz_smoke.py runs every target briefly (CI's smoke run).
"""

from __future__ import annotations

import argparse
import collections
import concurrent.futures
import dataclasses
import gc
import hashlib
import json
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
import traceback
import types
import zipfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bench import fuzz_corpus as corpus
from bench.fuzz_corpus import Reader

DEFAULT_RUNS = 100_000
HANG_S = 1.0
"""An input whose call takes longer than this is a hang."""
KILL_TIMEOUT_S = 20
"""libFuzzer's ``-timeout``: an input still running after this long kills the process (then: a hang)."""
RSS_LIMIT_MB = 2048
MAX_RESTARTS = 5
REPO = Path(__file__).resolve().parents[1]
PRODUCT_DIRS = ("runtime", "drivers", "vision", "control", "sim_backend")
MESSAGE_TAGS = ("CameraFrame", "Bearings", "PoseEstimate", "ControllerState", "GaitCommand", "DriverStatus",
                "SimTruth", "Health", "Goal", "GoalReply")  # fmt: skip
"""runtime.messages.MESSAGE_TYPES by tag (checked against it when a message target starts)."""


class PropertyError(AssertionError):
    """A decoder accepted an input but broke a promise about the result (a crash, not a rejection)."""


def _type_label(error: BaseException) -> str:
    return type(error).__name__


@dataclass(frozen=True)
class Prepared:
    """A target ready to run: the one-input function, the documented rejections, how to label them."""

    run: Callable[[bytes], None]
    rejects: tuple[type[BaseException], ...]
    label: Callable[[BaseException], str] = _type_label
    max_len: int = 4096
    """libFuzzer's ``-max_len`` (the longest input it generates)."""


@dataclass(frozen=True)
class Target:
    name: str
    decoder: str
    """What is fuzzed and how the input is read, in one line (for the report)."""
    instrument: tuple[str, ...]
    """Modules (and their submodules) whose Python code is instrumented for coverage."""
    prepare: Callable[[Path], Prepared]
    """Imports the decoder and builds the one-input function; its argument is a scratch directory."""
    seeds: Callable[[Path], list[bytes]]
    """The seed corpus (real inputs, see bench/fuzz_corpus.py); its argument is a scratch directory."""
    selftest: bool = False
    """A deliberately broken target that checks the harness itself (not run by default)."""


# ---------------------------------------------------------------------------------------------------------
# messages


def _message_label(error: BaseException) -> str:
    reason = getattr(error, "reason", None)
    return f"{type(error).__name__}[{getattr(reason, 'value', reason)}]"


def _message_target(tag: str | None) -> Target:
    def prepare(scratch: Path) -> Prepared:
        import msgspec

        from runtime import messages as m

        if tuple(m.tag_of(t) for t in m.MESSAGE_TYPES) != MESSAGE_TAGS:
            raise RuntimeError("bench.fuzz.MESSAGE_TAGS differs from runtime.messages.MESSAGE_TYPES: update it")
        expected = None if tag is None else m.message_type_for(tag)

        def run(data: bytes) -> None:
            message = m.decode_any(data) if expected is None else m.decode(data, expected)
            if type(message) not in m.MESSAGE_TYPES or (expected is not None and type(message) is not expected):
                raise PropertyError(f"decoded a {type(message).__name__}, expected {tag or 'a message type'}")
            try:
                m.validate(message)
            except m.MessageError as e:
                raise PropertyError(f"accepted, but validate() rejects it: {e}") from e
            again = msgspec.msgpack.decode(msgspec.msgpack.encode(message), type=type(message))
            if again != message:
                raise PropertyError(f"accepted, but a MessagePack round trip changes it: {message!r}")

        size = m.MAX_MESSAGE_SIZE if expected is None else expected.max_size
        return Prepared(run, (m.MessageError,), _message_label, max_len=min(size + 64, 16 * 1024 + 64))

    def seeds(scratch: Path) -> list[bytes]:
        payloads = corpus.messages()
        return payloads[tag] if tag else [p for group in payloads.values() for p in group]

    what = f"runtime.messages.decode(payload, {tag})" if tag else "runtime.messages.decode_any(payload)"
    return Target(f"msg-{tag or 'any'}", f"{what}; accepted: validate() and a round trip",
                  ("runtime.messages",), prepare, seeds)


# ---------------------------------------------------------------------------------------------------------
# CAN

_MCAP_READ = ("runtime.recording", "runtime.messages", "mcap.reader", "mcap.stream_reader", "mcap.records",
              "mcap.data_stream", "mcap.summary", "mcap.decoder", "mcap._message_queue", "mcap.exceptions")  # fmt: skip
"""The recording reader and the mcap package's reading side (not its Writer: that is the harness's)."""
_CANTOOLS_DECODE = ("cantools.database.can.message", "cantools.database.can.signal", "cantools.database.utils",
                    "cantools.database.conversion")  # fmt: skip


def _can_roundtrip(gp: Any, arbitration_id: int, frame: Any) -> None:
    """A decoded frame encodes (nothing clamped) to a payload that decodes to the same frame."""
    try:
        encoded = gp.encode(frame)
        again = gp.decode(encoded.arbitration_id, encoded.data)
    except gp.ProtocolError as e:
        raise PropertyError(f"decoded {frame!r} from {arbitration_id:#05x}, but it does not re-encode: {e}") from e
    if encoded.arbitration_id != arbitration_id or encoded.clamped or again != frame:
        raise PropertyError(f"{frame!r} re-encodes to {encoded!r}, which decodes to {again!r}")


def _prepare_can_decode(scratch: Path) -> Prepared:
    from drivers import gait_protocol as gp

    def run(data: bytes) -> None:
        r = Reader(data)
        arbitration_id = r.u16() & 0x7FF
        n = r.u8() % 9
        payload = data[3 : 3 + n]
        _can_roundtrip(gp, arbitration_id, gp.decode(arbitration_id, payload))

    return Prepared(run, (gp.ProtocolError,), max_len=64)


def _prepare_can_signals(scratch: Path) -> Prepared:
    from drivers import gait_protocol as gp

    ids = (gp.STOP_ID, gp.GAIT_CMD_ID, gp.DRIVER_HEARTBEAT_ID, gp.MOTOR_STATUS_ID)

    def run(data: bytes) -> None:
        r = Reader(data)
        arbitration_id = ids[r.u8() % len(ids)]
        body = r.take(gp.CRC_BYTE)
        payload = body + bytes([gp.frame_crc(arbitration_id, body)])
        _can_roundtrip(gp, arbitration_id, gp.decode(arbitration_id, payload))

    return Prepared(run, (gp.ProtocolError,), max_len=64)


def _prepare_can_dbc(scratch: Path) -> Prepared:
    from cantools.database.errors import DecodeError

    from drivers import gait_protocol as gp

    db = gp.database()

    def run(data: bytes) -> None:
        r = Reader(data)
        arbitration_id = r.u16() & 0x7FF
        n = r.u8() % 9
        flags = r.u8()
        payload = data[4 : 4 + n]
        truncated = bool(flags & 4)
        signals = db.decode_message(arbitration_id, payload, decode_choices=bool(flags & 1), scaling=bool(flags & 2),
                                    allow_truncated=truncated)
        assert isinstance(signals, dict)
        names = {s.name for s in db.get_message_by_frame_id(arbitration_id).signals}
        if not (set(signals) <= names if truncated else set(signals) == names):
            raise PropertyError(f"{arbitration_id:#05x}: signals {sorted(signals)}, DBC has {sorted(names)}")

    # KeyError: an arbitration ID that is not in the DBC (cantools looks the ID up in a dict).
    return Prepared(run, (DecodeError, KeyError), max_len=64)


def _prepare_can_encode(scratch: Path) -> Prepared:
    from drivers import gait_protocol as gp

    classes = corpus.frame_classes()
    db = gp.database()

    def value(r: Reader, f: dataclasses.Field[object]) -> object:
        kind = r.u8() % 8
        v: float | int = r.number() if corpus.is_float_field(f) else r.i16()
        if kind == 5:
            return None
        if kind == 6:
            return str(v)
        if kind == 7:
            return bool(v)
        return v

    def run(data: bytes) -> None:
        r = Reader(data)
        cls = classes[r.u8() % len(classes)]
        values = {f.name: value(r, f) for f in dataclasses.fields(cls)}
        frame = cls(**values)  # type: ignore[arg-type]
        encoded = gp.encode(frame)
        try:
            decoded = gp.decode(encoded.arbitration_id, encoded.data)
        except gp.ProtocolError as e:
            raise PropertyError(f"{frame!r} encodes to {encoded!r}, which does not decode: {e}") from e
        msg = db.get_message_by_frame_id(encoded.arbitration_id)
        for f in dataclasses.fields(cls):
            sent, got = values[f.name], getattr(decoded, f.name)
            if corpus.is_float_field(f):
                signal = next(s for s in msg.signals if s.name.endswith(_signal_suffix(f.name)))
                lo = -math.inf if signal.minimum is None else signal.minimum
                hi = math.inf if signal.maximum is None else signal.maximum
                want = min(max(float(sent), lo), hi)  # type: ignore[arg-type]
                if abs(got - want) > signal.scale / 2 + 1e-9:
                    raise PropertyError(f"{frame!r}: {f.name} {sent!r} came back as {got!r}")
            elif int(got) != int(sent):  # type: ignore[call-overload]
                raise PropertyError(f"{frame!r}: {f.name} {sent!r} came back as {got!r}")
        if gp.encode(decoded).data != encoded.data:
            raise PropertyError(f"{frame!r}: decoding and re-encoding changes the payload")

    return Prepared(run, (gp.EncodeValueError,), max_len=128)


def _signal_suffix(attribute: str) -> str:
    return {"forward_mps": "_ForwardSpeed", "turn_radps": "_TurnRate", "command_age_s": "_CommandAge"}[attribute]


def _prepare_can_crc_counters(scratch: Path) -> Prepared:
    from drivers import gait_protocol as gp

    ids = (gp.STOP_ID, gp.GAIT_CMD_ID, gp.DRIVER_HEARTBEAT_ID, gp.MOTOR_STATUS_ID)

    def run(data: bytes) -> None:
        if data:
            crc = gp.crc8_sae_j1850(data)
            bit = data[0] % (8 * len(data))
            flipped = bytearray(data)
            flipped[bit // 8] ^= 1 << (bit % 8)
            if not 0 <= crc <= 255 or gp.crc8_sae_j1850(bytes(flipped)) == crc:
                raise PropertyError(f"CRC {crc:#04x} misses a flip of bit {bit} of {data.hex()}")
            arbitration_id = int.from_bytes(data[:2].ljust(2, b"\0"), "little") & 0x7FF
            if gp.frame_crc(arbitration_id, data) != gp.crc8_sae_j1850(arbitration_id.to_bytes(2, "little") + data[:7]):
                raise PropertyError(f"frame_crc({arbitration_id:#05x}, {data.hex()}) is not the documented CRC")
        tracker = gp.CounterTracker()
        last: dict[int, int] = {}
        for b in data:
            arbitration_id, counter = ids[(b >> 4) & 3], b & 0x0F
            if b >> 6 == 3 and counter == 0x0F:
                tracker.reset(arbitration_id)
                last.pop(arbitration_id, None)
                continue
            check = tracker.check(arbitration_id, counter)
            previous = last.get(arbitration_id)
            step = None if previous is None else (counter - previous) % 16
            want = (gp.CounterVerdict.FIRST if step is None else gp.CounterVerdict.REPEATED if step == 0
                    else gp.CounterVerdict.NEXT if step == 1 else gp.CounterVerdict.GAP)  # fmt: skip
            lost = step - 1 if want is gp.CounterVerdict.GAP and step is not None else 0
            if (check.verdict, check.lost, check.fresh) != (want, lost, want is not gp.CounterVerdict.REPEATED):
                raise PropertyError(f"counter {previous} → {counter}: {check}, expected {want} losing {lost}")
            if step != 0:
                last[arbitration_id] = counter
            if gp.next_counter(counter) != (counter + 1) % 16 or gp.counter_gap(counter, gp.next_counter(counter)) != 1:
                raise PropertyError(f"next_counter/counter_gap disagree at {counter}")

    return Prepared(run, (), max_len=256)


# ---------------------------------------------------------------------------------------------------------
# configuration and landmark


class _Once:
    """Keys already checked: a round trip is deterministic, so each distinct result is checked once."""

    def __init__(self, limit: int = 100_000) -> None:
        self._seen: set[bytes] = set()
        self._limit = limit

    def first(self, *parts: bytes) -> bool:
        key = hashlib.sha1(b"\0".join(parts)).digest()
        if key in self._seen:
            return False
        if len(self._seen) < self._limit:
            self._seen.add(key)
        return True


def _config_roundtrip(c: Any, cfg: Any, once: _Once) -> None:
    """A loaded configuration written by config_toml (``rhex-servo config show``) loads back equal."""
    import msgspec

    if not once.first(msgspec.json.encode(cfg)):
        return
    text = c.config_toml(cfg)
    try:
        again = c.load_config_text(text, "config_toml output")
    except c.ConfigError as e:
        raise PropertyError(f"config_toml wrote a file load_config refuses: {e}") from e
    if again != cfg:
        raise PropertyError("config_toml → load_config changes the configuration")


def _prepare_config_file(scratch: Path) -> Prepared:
    from runtime import config as c

    path = scratch / "robot.toml"
    once = _Once()

    def run(data: bytes) -> None:
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError:
            path.write_bytes(data)  # the file path is the only one that sees undecodable bytes
            c.load_config(path)
            raise PropertyError("load_config accepted a file that is not UTF-8") from None
        _config_roundtrip(c, c.load_config_text(text, "robot.toml"), once)

    return Prepared(run, (c.ConfigError,), max_len=4096)


def _prepare_config_override(scratch: Path) -> Prepared:
    from runtime import config as c

    once = _Once()

    def run(data: bytes) -> None:
        # Arguments come from argv: undecodable bytes arrive as lone surrogates, as Python decodes argv.
        overrides = data.decode("utf-8", errors="surrogateescape").split("\n")[:4]
        _config_roundtrip(c, c.load_config(None, overrides), once)

    return Prepared(run, (c.ConfigError,), max_len=512)


def _prepare_landmark_file(scratch: Path) -> Prepared:
    from vision.errors import LandmarkFileError
    from vision.landmark_io import load_landmark

    path = scratch / "landmark.toml"

    def run(data: bytes) -> None:
        path.write_bytes(data)
        lm = load_landmark(path)
        if load_landmark(f"{lm.rho1!r},{lm.rho2!r},{lm.alpha!r}") != lm:
            raise PropertyError(f"{lm!r} does not survive its inline form")

    return Prepared(run, (LandmarkFileError,), max_len=4096)


def _prepare_landmark_spec(scratch: Path) -> Prepared:
    from vision.errors import LandmarkFileError
    from vision.landmark_io import load_landmark

    def run(data: bytes) -> None:
        spec = data.decode("utf-8", errors="surrogateescape")  # as Python decodes argv (--landmark SPEC)
        lm = load_landmark(spec)  # the worker runs in an empty directory: a relative name is never a file
        if not (lm.rho1 > 0 and lm.rho2 > 0 and 0 < lm.alpha < math.pi):
            raise PropertyError(f"{spec!r} gave {lm!r}, outside the landmark's ranges")

    return Prepared(run, (LandmarkFileError,), max_len=256)


# ---------------------------------------------------------------------------------------------------------
# vision files


def _color_roundtrip(cl: Any, table: Any, scratch: Path, once: _Once) -> None:
    """A loaded table saved by save_color_table loads back equal."""
    if not once.first("\0".join(table.class_names).encode("utf-8", "surrogatepass"), table.table.tobytes()):
        return
    copy = scratch / "saved.npz"
    cl.save_color_table(copy, table)
    again = cl.load_color_table(copy, expected_classes=None)
    if again.class_names != table.class_names or not (again.table == table.table).all():
        raise PropertyError("save_color_table → load_color_table changes the table")


def _prepare_color_file(scratch: Path) -> Prepared:
    from vision import color_lut as cl
    from vision.errors import ColorTableError

    path = scratch / "colours.npz"
    once = _Once()

    def run(data: bytes) -> None:
        path.write_bytes(data)
        _color_roundtrip(cl, cl.load_color_table(path), scratch, once)

    return Prepared(run, (ColorTableError,), max_len=8192)


_SHAPES: tuple[tuple[int, ...], ...] = ((), (1,), (3,), (2, 2), (64, 64, 64), (64, 64), (0,), (64, 64, 64, 1))
_DTYPES = ("u1", "i8", "f8", "?", "U", "S", "i1", "c16", "<u2", ">f4")


def fuzz_array(r: Reader) -> Any:
    """An array of a dtype and shape chosen by the input (u8 each), filled by tiling a blob."""
    import numpy as np

    dtype = np.dtype(_DTYPES[r.u8() % len(_DTYPES)])
    shape = _SHAPES[r.u8() % len(_SHAPES)]
    raw = r.blob()
    if dtype.kind in "US":
        items: list[Any] = raw.decode("utf-8", "replace").split(",") if dtype.kind == "U" else raw.split(b",")
        return np.array(items if shape else items[0], dtype=dtype.kind)
    n = max(1, math.prod(shape))
    raw = raw[: n * dtype.itemsize] or b"\0"
    values = np.frombuffer(raw.ljust(-(-len(raw) // dtype.itemsize) * dtype.itemsize, b"\0"), dtype=dtype)
    return np.resize(values, shape)


def _prepare_color_fields(scratch: Path) -> Prepared:
    from vision import color_lut as cl
    from vision.errors import ColorTableError

    real = corpus.color_table_members(corpus.color_table_file(scratch))
    path = scratch / "fields.npz"
    once = _Once()

    def run(data: bytes) -> None:
        r = Reader(data)
        expected = cl.BEACON_CLASSES if r.u8() % 2 == 0 else None
        members: dict[str, bytes] = {}
        for name in corpus.COLOR_FIELDS:
            mode = r.u8() % 4
            if mode == 1:
                members[name] = real[name]
            elif mode == 2:
                members[name] = _npy(fuzz_array(r))
            elif mode == 3:
                members[name] = r.blob()
        if r.u8() % 2:  # an extra member, its name reduced to what a zip member name can be
            members[re.sub(r"[^A-Za-z0-9_]", "", r.text())[:32] or "extra"] = r.blob()
        with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as z:
            for name, member in members.items():
                z.writestr(f"{name}.npy", member)
        _color_roundtrip(cl, cl.load_color_table(path, expected_classes=expected), scratch, once)

    return Prepared(run, (ColorTableError,), max_len=4096)


def _npy(array: Any) -> bytes:
    import io

    import numpy as np

    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    return buf.getvalue()


def _prepare_calibration(scratch: Path) -> Prepared:
    import numpy as np

    from vision.calibration_io import load_camera_calibration, save_camera_calibration
    from vision.errors import CalibrationFileError

    path, copy = scratch / "camera.yaml", scratch / "saved.yaml"

    def run(data: bytes) -> None:
        path.write_bytes(data)
        calib = load_camera_calibration(path)
        save_camera_calibration(copy, calib)
        again = load_camera_calibration(copy)
        if again.size != calib.size or not (np.array_equal(again.camera_matrix, calib.camera_matrix)
                                            and np.array_equal(again.dist_coeffs, calib.dist_coeffs)):
            raise PropertyError("save_camera_calibration → load_camera_calibration changes the calibration")

    return Prepared(run, (CalibrationFileError,), max_len=4096)


# ---------------------------------------------------------------------------------------------------------
# recordings


def _read_back(rr: Any, path: Path) -> None:
    """Open, then validate (every message decoded and checked, counts against the statistics)."""
    recording = rr.read_recording(path)
    counts = recording.validate()
    if not isinstance(counts, dict) or any(k == rr.PROVENANCE_KEY for k in counts):
        raise PropertyError(f"validate() returned {counts!r}")


def _prepare_mcap_file(scratch: Path) -> Prepared:
    from runtime import recording as rr

    path = scratch / "recording.mcap"

    def run(data: bytes) -> None:
        path.write_bytes(data)
        _read_back(rr, path)

    return Prepared(run, (rr.RecordingError,), max_len=16 * 1024)


def _prepare_mcap_records(scratch: Path) -> Prepared:
    from mcap.writer import CompressionType
    from mcap.writer import Writer as McapWriter

    from runtime import recording as rr

    path = scratch / "records.mcap"
    compressions = (CompressionType.NONE, CompressionType.ZSTD, CompressionType.LZ4)

    def run(data: bytes) -> None:
        compression, records = corpus.read_mcap_records(data)
        with open(path, "wb") as f:
            w = McapWriter(f, compression=compressions[compression % 3], chunk_size=1024 << (compression % 5))
            w.start(profile="", library="bench.fuzz")
            schemas: dict[tuple[str, str, bytes], int] = {}
            channels: dict[tuple[str, str, int], int] = {}
            for rec in records:
                if rec.metadata_name is not None:
                    w.add_metadata(rec.metadata_name, dict(rec.metadata))
                    continue
                key = (rec.schema_name, rec.schema_encoding, rec.schema_data)
                if key not in schemas:  # schema id 0: a channel without a schema
                    schemas[key] = 0 if key == ("", "", b"") else w.register_schema(*key)
                channel = (rec.topic, rec.message_encoding, schemas[key])
                if channel not in channels:
                    channels[channel] = w.register_channel(*channel)
                w.add_message(channels[channel], log_time=rec.log_time, data=rec.data,
                              publish_time=rec.publish_time, sequence=rec.sequence)
            w.finish()  # type: ignore[no-untyped-call]  # mcap leaves Writer.finish() unannotated
        _read_back(rr, path)

    return Prepared(run, (rr.RecordingError,), max_len=16 * 1024)


def _files(make: Callable[[Path], list[Path]]) -> Callable[[Path], list[bytes]]:
    return lambda scratch: [p.read_bytes() for p in make(scratch)]


# ---------------------------------------------------------------------------------------------------------
# self-test targets: deliberately broken, to show the harness reports what it must


def _prepare_selftest_crash(scratch: Path) -> Prepared:
    def run(data: bytes) -> None:
        if b"!" in data:
            raise KeyError("an undocumented exception")
        raise ValueError("the documented rejection")

    return Prepared(run, (ValueError,), max_len=16)


def _prepare_selftest_hang(scratch: Path) -> Prepared:
    def run(data: bytes) -> None:
        if data == b"slow":
            time.sleep(HANG_S + 0.2)

    return Prepared(run, (), max_len=16)


def _prepare_selftest_abort(scratch: Path) -> Prepared:
    def run(data: bytes) -> None:
        if data == b"abort":
            os.abort()  # the process dies on this input, as a crash in C code would kill it

    return Prepared(run, (), max_len=16)


def _targets() -> dict[str, Target]:
    out = [_message_target(tag) for tag in MESSAGE_TAGS]
    out += [
        _message_target(None),
        Target("can-decode", "drivers.gait_protocol.decode(id, payload): u16 id (11 bits), u8 length 0-8, payload; "
               "accepted: re-encodes to the same frame", ("drivers.gait_protocol", *_CANTOOLS_DECODE),
               _prepare_can_decode, lambda _s: corpus.can_frame_inputs()),
        Target("can-signals", "drivers.gait_protocol.decode with a correct CRC: u8 message, bytes 0-6 (the signals)",
               ("drivers.gait_protocol", *_CANTOOLS_DECODE), _prepare_can_signals,
               lambda _s: corpus.can_signal_inputs()),
        Target("can-dbc", "cantools decode_message of drivers/rhex_gait.dbc: u16 id, u8 length, u8 flags "
               "(choices, scaling, truncated), payload", ("cantools.database.can.database", *_CANTOOLS_DECODE),
               _prepare_can_dbc, lambda _s: [b[:3] + b"\x02" + b[3:] for b in corpus.can_frame_inputs()]),
        Target("can-encode", "drivers.gait_protocol.encode of any field values (wrong types too) → decode: "
               "equal up to clamping and resolution", ("drivers.gait_protocol", *_CANTOOLS_DECODE),
               _prepare_can_encode, lambda _s: corpus.can_encode_inputs()),
        Target("can-crc-counters", "CRC-8/SAE-J1850 (bit flips detected, frame_crc) and CounterTracker on byte "
               "streams, against a model", ("drivers.gait_protocol",), _prepare_can_crc_counters,
               lambda _s: [e[3:] for e in corpus.can_frame_inputs()]),
        Target("config-file", "runtime.config.load_config_text (load_config for undecodable bytes) of a TOML file; "
               "accepted: config_toml round trip", ("runtime.config", "tomllib"), _prepare_config_file,
               lambda _s: corpus.config_inputs()),
        Target("config-override", "runtime.config.load_config(None, overrides): up to 4 --set lines, argv-decoded",
               ("runtime.config", "tomllib"), _prepare_config_override, lambda _s: corpus.override_inputs()),
        Target("colour-file", "vision.color_lut.load_color_table of a file's bytes (.npz); accepted: save/load "
               "round trip", ("vision.color_lut", "numpy.lib._npyio_impl", "numpy.lib._format_impl", "zipfile"),
               _prepare_color_file, lambda s: [corpus.color_table_file(s).read_bytes()]),
        Target("colour-fields", "vision.color_lut.load_color_table of an .npz whose members the input chooses: "
               "real, built (dtype, shape, data) or raw .npy bytes (the harness writes the zip)",
               ("vision.color_lut", "numpy.lib._npyio_impl", "numpy.lib._format_impl"),
               _prepare_color_fields, lambda s: corpus.color_fields_inputs(corpus.color_table_file(s))),
        Target("calibration", "vision.calibration_io.load_camera_calibration of a file's bytes (YAML, XML or JSON "
               "as OpenCV's FileStorage writes them); accepted: save/load round trip", ("vision.calibration_io",),
               _prepare_calibration, _files(corpus.calibration_files)),
        Target("landmark-file", "vision.landmark_io.load_landmark of a TOML file's bytes; accepted: inline form "
               "round trip", ("vision.landmark_io", "control.camera_map", "tomllib"), _prepare_landmark_file,
               lambda _s: corpus.landmark_inputs()),
        Target("landmark-spec", "vision.landmark_io.load_landmark of an inline 'rho1,rho2,alpha' (argv-decoded)",
               ("vision.landmark_io", "control.camera_map"), _prepare_landmark_spec,
               lambda _s: corpus.landmark_spec_inputs()),
        Target("mcap-file", "runtime.recording.read_recording(file).validate() of a file's bytes",
               _MCAP_READ, _prepare_mcap_file,
               _files(corpus.recordings)),
        Target("mcap-records", "runtime.recording.read_recording of an MCAP written from input records (topic, "
               "schema, encodings, data, times; metadata) by the mcap Writer",
               _MCAP_READ, _prepare_mcap_records, corpus.mcap_record_inputs),
        Target("selftest-crash", "raises KeyError (undocumented) on an input with '!', else ValueError (documented)",
               (), _prepare_selftest_crash, lambda _s: [b"ok", b"!"], selftest=True),
        Target("selftest-hang", f"sleeps {HANG_S + 0.2} s on the input 'slow'", (), _prepare_selftest_hang,
               lambda _s: [b"fast", b"slow"], selftest=True),
        Target("selftest-abort", "kills its process (abort) on the input 'abort'", (), _prepare_selftest_abort,
               lambda _s: [b"fine", b"abort"], selftest=True),
    ]
    return {t.name: t for t in out}


TARGETS = _targets()
DEFAULT_TARGETS = tuple(name for name, t in TARGETS.items() if not t.selftest)


# ---------------------------------------------------------------------------------------------------------
# the worker: one target under libFuzzer, in this process


def _instrument(prefixes: Sequence[str]) -> int:
    """Instrument (atheris) every Python function defined in the modules named by ``prefixes``."""
    import atheris  # type: ignore[import-untyped]

    def wanted(module: object) -> bool:
        return isinstance(module, str) and any(module == p or module.startswith(p + ".") for p in prefixes)

    n = 0
    for obj in gc.get_objects():
        if isinstance(obj, types.FunctionType) and wanted(getattr(obj, "__module__", None)):
            atheris.instrument_func(obj)
            n += 1
    return n


def _where(frame: traceback.FrameSummary) -> str:
    path = Path(frame.filename)
    try:
        shown = str(path.resolve().relative_to(REPO))
    except ValueError:
        parts = path.parts
        shown = "/".join(parts[parts.index("site-packages") + 1 :]) if "site-packages" in parts else str(path)
    return f"{shown}:{frame.lineno} ({frame.name})"


class _Tally:
    """Counts every input's outcome and writes the figures to ``stats`` (at least once a second)."""

    def __init__(self, prepared: Prepared, runs: int, stats: Path, crash_dir: Path, seeds: dict[bytes, str]) -> None:
        self.prepared = prepared
        self.seeds = seeds
        self.seed_outcomes: dict[str, str] = {}
        self.runs = runs
        self.stats = stats
        self.crash_dir = crash_dir
        self.inputs = 0
        self.accepted = 0
        self.rejections: collections.Counter[str] = collections.Counter()
        self.crashes: dict[str, dict[str, Any]] = {}
        self.hangs: list[dict[str, Any]] = []
        self.slow: list[dict[str, Any]] = []
        """Inputs slower than HANG_S once but not when timed again (reported, not hangs)."""
        self.slowest_s = 0.0
        self.busy_s = 0.0
        self.first: float | None = None
        self.last = 0.0
        self.written = 0.0

    def one_input(self, data: bytes) -> None:
        t0 = time.perf_counter()
        if self.first is None:
            self.first = t0
        try:
            self.prepared.run(data)
            self.accepted += 1
            outcome = "accepted"
        except self.prepared.rejects as e:
            outcome = f"rejected {self.prepared.label(e)}"
            self.rejections[self.prepared.label(e)] += 1
        except (Exception, SystemExit) as e:
            outcome = f"crashed {type(e).__name__}"
            self._crash(data, e)
        t1 = time.perf_counter()
        seed = self.seeds.get(data)
        if seed is not None:
            self.seed_outcomes.setdefault(seed, outcome)
        self.inputs += 1
        self.busy_s += t1 - t0
        self.last = t1
        if t1 - t0 > self.slowest_s:
            self.slowest_s = t1 - t0
        if t1 - t0 > HANG_S:  # timed again: a hang is slow twice in a row, not once under a passing load
            again = self._time(data)
            entry = {"seconds": round(t1 - t0, 3), "again_s": round(again, 3), "input": str(self._save(data, "slow"))}
            (self.hangs if again > HANG_S else self.slow).append(entry)
        if self.inputs >= self.runs or t1 - self.written >= 1.0:
            self.write()

    def _time(self, data: bytes) -> float:
        t0 = time.perf_counter()
        try:
            self.prepared.run(data)
        except (Exception, SystemExit):
            pass  # its outcome is already counted
        return time.perf_counter() - t0

    def _save(self, data: bytes, kind: str) -> Path:
        self.crash_dir.mkdir(parents=True, exist_ok=True)
        path = self.crash_dir / f"{kind}-{hashlib.sha1(data).hexdigest()[:16]}"
        path.write_bytes(data)
        return path

    def _crash(self, data: bytes, error: BaseException) -> None:
        frames = traceback.extract_tb(error.__traceback__)
        ours = [f for f in frames if Path(f.filename).resolve().is_relative_to(REPO)
                and Path(f.filename).resolve().parts[len(REPO.parts)] in PRODUCT_DIRS]  # fmt: skip
        raised_at = _where(frames[-1]) if frames else "?"
        key = f"{type(error).__name__} at {raised_at}"
        seen = self.crashes.get(key)
        if seen is not None:
            seen["count"] += 1
            return
        self.crashes[key] = {
            "type": type(error).__name__,
            "message": " ".join(str(error).split())[:300],
            "raised_at": raised_at,
            "product_frame": _where(ours[-1]) if ours else None,
            "count": 1,
            "input": str(self._save(data, "crash")),
            "traceback": "".join(traceback.format_exception(error, limit=-12))[-3000:],
        }

    def write(self) -> None:
        self.written = time.perf_counter()
        figures = {
            "inputs": self.inputs,
            "accepted": self.accepted,
            "rejections": dict(self.rejections),
            "crashes": list(self.crashes.values()),
            "hangs": self.hangs,
            "slow": self.slow,
            "slowest_s": self.slowest_s,
            "busy_s": self.busy_s,
            "fuzz_wall_s": 0.0 if self.first is None else self.last - self.first,
            "seeds": self.seed_outcomes,
        }
        tmp = self.stats.with_suffix(".tmp")
        tmp.write_text(json.dumps(figures))
        os.replace(tmp, self.stats)


def worker(name: str, runs: int, work: Path, seed: int, max_time_s: float | None) -> int:
    """Fuzz one target under libFuzzer (does not return: libFuzzer ends the process)."""
    import atheris

    target = TARGETS[name]
    scratch, corpus_dir, stats = work / "scratch", work / "corpus", work / f"stats-{seed}.json"
    scratch.mkdir(parents=True, exist_ok=True)
    corpus_dir.mkdir(parents=True, exist_ok=True)
    os.chdir(scratch)  # relative names the decoders see resolve here, among the target's own files only
    prepared = target.prepare(scratch)
    if not any(corpus_dir.iterdir()):
        seed_inputs = target.seeds(scratch)
        for i, s in enumerate(seed_inputs):
            (corpus_dir / f"seed-{i:02d}").write_bytes(s)
        (work / "seeds.json").write_text(json.dumps({"count": len(seed_inputs)}))
    seeds = {p.read_bytes(): p.name for p in sorted(corpus_dir.glob("seed-*"))}
    instrumented = _instrument(target.instrument)
    (work / "instrumented.json").write_text(json.dumps({"functions": instrumented, "modules": target.instrument}))
    tally = _Tally(prepared, runs, stats, work / "crashes", seeds)
    tally.write()
    argv = [sys.argv[0], f"-runs={runs}", f"-seed={seed}", f"-timeout={KILL_TIMEOUT_S}",
            f"-rss_limit_mb={RSS_LIMIT_MB}", f"-max_len={prepared.max_len}", f"-artifact_prefix={work}/artifact-",
            "-print_final_stats=1", "-reload=0"]  # fmt: skip
    if max_time_s is not None:
        argv.append(f"-max_total_time={max(1, math.ceil(max_time_s))}")
    atheris.Setup([*argv, str(corpus_dir)], tally.one_input)
    atheris.Fuzz()
    return 0


def replay(name: str, path: Path) -> int:
    """Run one saved input through a target, without libFuzzer: the outcome, or the crash's traceback."""
    target = TARGETS[name]
    with tempfile.TemporaryDirectory(prefix="rhex-fuzz-replay-") as tmp:
        os.chdir(tmp)
        prepared = target.prepare(Path(tmp))
        try:
            prepared.run(path.read_bytes())
        except prepared.rejects as e:
            print(f"{name}: rejected, {prepared.label(e)}: {e}")
            return 0
        print(f"{name}: accepted")
    return 0


# ---------------------------------------------------------------------------------------------------------
# the parent: every target in its own process, results aggregated


@dataclass
class TargetResult:
    name: str
    decoder: str
    instrumented: dict[str, Any] = field(default_factory=dict)
    runs_asked: int = 0
    inputs: int = 0
    accepted: int = 0
    rejections: collections.Counter[str] = field(default_factory=collections.Counter)
    crashes: list[dict[str, Any]] = field(default_factory=list)
    hangs: list[dict[str, Any]] = field(default_factory=list)
    slow: list[dict[str, Any]] = field(default_factory=list)
    deaths: list[dict[str, Any]] = field(default_factory=list)
    seeds: int = 0
    seed_outcomes: dict[str, str] = field(default_factory=dict)
    """Outcome of each seed, the first time it ran (a seed longer than max_len is run truncated: not listed)."""
    cov_seeds: int | None = None
    """libFuzzer's ``cov`` once the seed corpus has run (INITED): what fuzzing added is ``cov - cov_seeds``."""
    cov: int | None = None
    ft: int | None = None
    corpus: int | None = None
    slowest_s: float = 0.0
    fuzz_wall_s: float = 0.0
    wall_s: float = 0.0
    restarts: int = 0
    complete: bool = False

    @property
    def exec_per_s(self) -> float:
        return self.inputs / self.fuzz_wall_s if self.fuzz_wall_s > 0 else math.nan

    @property
    def n_crashes(self) -> int:
        return sum(int(c["count"]) for c in self.crashes) + sum(1 for d in self.deaths if not _is_timeout(d))

    @property
    def n_hangs(self) -> int:
        return len(self.hangs) + sum(1 for d in self.deaths if _is_timeout(d))

    def as_json(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["rejections"] = dict(self.rejections.most_common())
        out.update(exec_per_s=round(self.exec_per_s, 1), n_crashes=self.n_crashes, n_hangs=self.n_hangs,
                   rejected=sum(self.rejections.values()))
        return out


def _is_timeout(death: dict[str, Any]) -> bool:
    """libFuzzer killed the process on an input that ran longer than KILL_TIMEOUT_S: a hang, not a crash."""
    return str(death["kind"]).startswith("timeout")


_STATUS = re.compile(r"^#(\d+)\s+(\w+)\s+cov: (\d+) ft: (\d+) corp: (\d+)/")
_DEATH = re.compile(r"==\d+== ERROR: libFuzzer: ([\w -]+)")
_UNIT = re.compile(r"Test unit written to (\S+)")


def run_target(name: str, runs: int, *, seed: int = 1, artifacts: Path, max_time_s: float | None = None,
               workdir: Path | None = None) -> TargetResult:
    """Fuzz one target for ``runs`` inputs in worker processes (restarted after a fatal input)."""
    target = TARGETS[name]
    result = TargetResult(name, target.decoder, runs_asked=runs)
    t_start = time.monotonic()
    deadline = None if max_time_s is None else t_start + max_time_s
    with tempfile.TemporaryDirectory(prefix=f"rhex-fuzz-{name}-", dir=workdir) as tmp:
        work = Path(tmp)
        attempt = 0
        while True:
            remaining = runs - result.inputs
            log = work / f"worker-{attempt}.log"
            budget = None if deadline is None else deadline - time.monotonic()
            cmd = [sys.executable, "-m", "bench.fuzz", "--worker", name, "--runs", str(remaining), "--work", str(work),
                   "--seed", str(seed + attempt)]  # fmt: skip
            if budget is not None:
                cmd += ["--max-time", f"{max(budget, 1.0):.1f}"]
            with open(log, "wb") as out:
                done = subprocess.run(cmd, stdout=out, stderr=subprocess.STDOUT, cwd=REPO, check=False)
            _collect(result, work, seed + attempt, log.read_text(errors="replace"), done.returncode, artifacts)
            out_of_time = deadline is not None and time.monotonic() >= deadline - 1
            finished = result.inputs >= runs or out_of_time
            if done.returncode == 0 or finished or attempt >= MAX_RESTARTS:
                result.complete = done.returncode == 0 or result.inputs >= runs
                break
            attempt += 1
            result.restarts = attempt
        seeds_file, instr_file = work / "seeds.json", work / "instrumented.json"
        result.seeds = json.loads(seeds_file.read_text())["count"] if seeds_file.exists() else 0
        result.instrumented = json.loads(instr_file.read_text()) if instr_file.exists() else {}
        corpus_dir = work / "corpus"
        if corpus_dir.exists() and result.corpus is None:
            result.corpus = sum(1 for _ in corpus_dir.iterdir())
    result.wall_s = time.monotonic() - t_start
    return result


def _collect(result: TargetResult, work: Path, seed: int, log: str, returncode: int, artifacts: Path) -> None:
    stats_file = work / f"stats-{seed}.json"
    if stats_file.exists():
        s = json.loads(stats_file.read_text())
        result.inputs += s["inputs"]
        result.accepted += s["accepted"]
        result.rejections.update(s["rejections"])
        result.slowest_s = max(result.slowest_s, s["slowest_s"])
        result.fuzz_wall_s += s["fuzz_wall_s"]
        for k, v in s["seeds"].items():
            result.seed_outcomes.setdefault(k, v)
        for c in s["crashes"]:
            c["input"] = _keep(Path(c["input"]), artifacts, result.name)
            result.crashes.append(c)
        for h in s["hangs"]:
            h["input"] = _keep(Path(h["input"]), artifacts, result.name)
            result.hangs.append(h)
        result.slow += s["slow"]
    status = [m for m in (_STATUS.match(line) for line in log.splitlines()) if m]
    inited = [m for m in status if m.group(2) == "INITED"]
    if inited and result.cov_seeds is None:
        result.cov_seeds = int(inited[0].group(3))
    if status:
        last = status[-1]
        result.cov, result.ft, result.corpus = int(last.group(3)), int(last.group(4)), int(last.group(5))
    if returncode != 0:
        death = _DEATH.search(log)
        unit = _UNIT.search(log)
        kind = death.group(1).strip() if death else ("uncaught Python exception" if "Uncaught Python exception"
                                                     in log else f"exit code {returncode}")  # fmt: skip
        entry: dict[str, Any] = {"kind": kind, "returncode": returncode, "log_tail": log.splitlines()[-25:]}
        if unit:
            unit_path = Path(unit.group(1))
            if unit_path.exists():
                data = unit_path.read_bytes()
                entry["input"] = _keep(unit_path, artifacts, result.name)
                for p in (work / "corpus").iterdir():  # never start again from the input that killed it
                    if p.read_bytes() == data:
                        p.unlink()
        result.deaths.append(entry)


def _keep(path: Path, artifacts: Path, name: str) -> str:
    artifacts.mkdir(parents=True, exist_ok=True)
    dest = artifacts / f"{name}-{path.name}"
    shutil.copy(path, dest)
    return str(dest)


# ---------------------------------------------------------------------------------------------------------
# report


def _n(x: int | None) -> str:
    return "—" if x is None else f"{x:,}"


def report(results: Sequence[TargetResult], *, runs: int, where: str, command: str, atheris_version: str) -> str:
    lines = [
        f"# Coverage-guided fuzzing of the decoders: {runs:,} inputs per target (atheris {atheris_version}, "
        "libFuzzer)",
        "",
        f"Command: `{command}`  ",
        f"Machine: {where}  ",
        "Coverage: libFuzzer's `cov` (edges of the instrumented Python code reached; `seeds`: after the seed "
        "corpus ran) and `ft` (features: edges with hit-count buckets) at the end; instrumented modules per target "
        "below. exec/s: inputs over the time from the first input to the last (process start-up excluded). A crash "
        "is any exception but the target's documented rejections, or a broken promise on an accepted input; a hang "
        f"is a call > {HANG_S:g} s, twice in a row (or one libFuzzer kills after {KILL_TIMEOUT_S} s).",
        "",
        "| target | inputs | exec/s | cov seeds | cov | ft | corpus | accepted | rejected | crashes | hangs | "
        "slowest s |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in results:
        flag = "" if r.complete else " (incomplete)"
        lines.append(
            f"| {r.name}{flag} | {r.inputs:,} | {r.exec_per_s:,.0f} | {_n(r.cov_seeds)} | {_n(r.cov)} | {_n(r.ft)} | "
            f"{_n(r.corpus)} | "
            f"{r.accepted:,} | {sum(r.rejections.values()):,} | {r.n_crashes} | {r.n_hangs} | {r.slowest_s:.3f} |"
        )
    total_inputs = sum(r.inputs for r in results)
    lines += [
        f"| **all {len(results)}** | {total_inputs:,} | | | | | | {sum(r.accepted for r in results):,} | "
        f"{sum(sum(r.rejections.values()) for r in results):,} | {sum(r.n_crashes for r in results)} | "
        f"{sum(r.n_hangs for r in results)} | {max((r.slowest_s for r in results), default=0):.3f} |",
        "",
        "## Rejections by type",
        "",
    ]
    for r in results:
        rej = ", ".join(f"{k} {v:,}" for k, v in r.rejections.most_common()) or "none"
        lines.append(f"- **{r.name}**: {rej}")
    lines += ["", "## Targets", ""]
    for r in results:
        counted = collections.Counter(r.seed_outcomes.values())
        if len(r.seed_outcomes) < r.seeds:
            counted["not recorded (cut to max_len, or the process died on it)"] = r.seeds - len(r.seed_outcomes)
        outcome = ", ".join(f"{k} {v}" for k, v in sorted(counted.items()))
        modules = ", ".join(r.instrumented.get("modules", ())) or "none"
        lines.append(f"- **{r.name}**: {r.decoder}. Seeds: {r.seeds} ({outcome}). Instrumented: {modules} "
                     f"({r.instrumented.get('functions', 0)} functions). Wall {r.wall_s:.1f} s"
                     + (f", {r.restarts} restarts" if r.restarts else "") + ".")
    lines += ["", "## Crashes and hangs", ""]
    if not any(r.crashes or r.deaths or r.hangs for r in results):
        lines.append("None.")
    for r in results:
        for c in r.crashes:
            lines.append(f"- **{r.name}**: {c['type']} ×{c['count']}: {c['message']} — raised at {c['raised_at']}, "
                         f"product frame {c['product_frame']}; input {c['input']}")
        for d in r.deaths:
            said = next((line for line in d["log_tail"] if "ERROR: libFuzzer" in line), "")
            lines.append(f"- **{r.name}**: the process died ({d['kind']}, exit code {d['returncode']}) {said}; "
                         f"input {d.get('input')}")
        for h in r.hangs:
            lines.append(f"- **{r.name}**: hang, {h['seconds']} s, again {h['again_s']} s; input {h['input']}")
    slow = [(r.name, h) for r in results for h in r.slow]
    if slow:
        lines += ["", f"Slower than {HANG_S:g} s once but not when timed again (the machine's load; not hangs):", ""]
        lines += [f"- {name}: {h['seconds']} s, then {h['again_s']} s" for name, h in slow]
    return "\n".join(lines) + "\n"


def run_all(names: Sequence[str], runs: int, *, seed: int = 1, jobs: int = 1, artifacts: Path,
            max_time_s: float | None = None, workdir: Path | None = None, progress: bool = True) -> list[TargetResult]:
    """Fuzz each target (in worker processes, ``jobs`` at once); results in the order of ``names``."""

    def one(name: str) -> TargetResult:
        r = run_target(name, runs, seed=seed, artifacts=artifacts, max_time_s=max_time_s, workdir=workdir)
        if progress:
            print(f"bench.fuzz: {name}: {r.inputs:,} inputs in {r.wall_s:.1f} s, cov {r.cov}, "
                  f"{r.n_crashes} crashes, {r.n_hangs} hangs", file=sys.stderr, flush=True)
        return r

    with concurrent.futures.ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        return list(pool.map(one, names))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="rhex-servo bench fuzz", description=__doc__.splitlines()[0])
    parser.add_argument("--target", action="append", choices=sorted(TARGETS), metavar="NAME",
                        help=f"fuzz only this target (repeatable); default: all of {', '.join(DEFAULT_TARGETS)}")
    parser.add_argument("--runs", type=int, default=DEFAULT_RUNS, help=f"inputs per target (default {DEFAULT_RUNS})")
    parser.add_argument("--max-time", type=float, default=None, metavar="S",
                        help="also stop each target after S seconds (libFuzzer -max_total_time)")
    parser.add_argument("--seed", type=int, default=1, help="libFuzzer's random seed (default 1)")
    parser.add_argument("--jobs", type=int, default=1, help="targets fuzzed at once (default 1)")
    parser.add_argument("--json", type=Path, default=None, help="also write every figure to this file")
    parser.add_argument("--artifacts", type=Path, default=Path(tempfile.gettempdir()) / "rhex-fuzz-artifacts",
                        help="where the inputs of crashes and hangs are saved (default: %(default)s)")
    parser.add_argument("--workdir", type=Path, default=None,
                        help="where each target's corpus and per-input files live (default: the system temp "
                        "directory; a RAM disk makes the file targets faster)")
    parser.add_argument("--list", action="store_true", help="list the targets and exit")
    parser.add_argument("--replay", nargs=2, metavar=("TARGET", "FILE"), help="run one saved input and exit")
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    parser.add_argument("--work", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        return worker(args.worker, args.runs, args.work, args.seed, args.max_time)
    if args.list:
        for name, t in TARGETS.items():
            print(f"{name:18} {t.decoder}{' [self-test]' if t.selftest else ''}")
        return 0
    if args.replay:
        return replay(args.replay[0], Path(args.replay[1]))
    try:
        from importlib.metadata import version

        import atheris  # noqa: F401  (the workers need it)

        atheris_version = version("atheris")
    except ImportError:
        print("bench.fuzz: atheris is not installed (pip install atheris)", file=sys.stderr)
        return 2
    from runtime.figures import machine

    where = machine()
    names = args.target or list(DEFAULT_TARGETS)
    results = run_all(names, args.runs, seed=args.seed, jobs=args.jobs, artifacts=args.artifacts,
                      max_time_s=args.max_time, workdir=args.workdir)
    command = "rhex-servo bench fuzz " + " ".join(sys.argv[1:] if argv is None else argv)
    text = report(results, runs=args.runs, where=where, command=command.strip(), atheris_version=atheris_version)
    print(text, end="")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({
            "machine": where, "command": command.strip(), "atheris": atheris_version, "runs_per_target": args.runs,
            "hang_s": HANG_S, "coverage": "libFuzzer cov (edges) and ft (features) of the instrumented modules",
            "targets": [r.as_json() for r in results],
        }, indent=1))
    bad = sum(r.n_crashes + r.n_hangs for r in results)
    return 1 if bad or not all(r.complete for r in results) else 0


if __name__ == "__main__":
    sys.exit(main())
