"""Seed corpus of bench/fuzz.py, and the byte layouts of its structured targets.

Every seed is a real input, made by the product's own encoders and writers: one valid encoded message per
message type (:func:`runtime.messages.encode`), valid CAN frames (:func:`drivers.gait_protocol.encode`), the
embedded configuration ``runtime/defaults/robot.toml``, a colour table, a camera calibration and a landmark
written by :mod:`vision` and :mod:`runtime.config`, and small MCAP recordings written by
:class:`runtime.recording.Recorder`. The fuzzer starts from them, so it starts from valid structure.

Structured targets (CAN encode, colour-table fields, MCAP records) read their input with :class:`Reader`, a
sequence of fields that never runs out (an exhausted input reads as zeros); :class:`Writer` packs the same
fields, which is how the seeds of those targets are made from real values.
"""

from __future__ import annotations

import dataclasses
import math
import platform
import struct
import zipfile
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Literal, TypedDict

import numpy as np

if TYPE_CHECKING:
    from drivers import gait_protocol as gp

NOW_NS = 10**15
"""Stamp of every seed message (a monotonic-clock reading, ns)."""

SPECIAL_FLOATS = (math.nan, math.inf, -math.inf, -0.0, 0.0, 1e308, -1e308, 5e-324, 0.5, 1.0, -1.0, 2.0**53)
"""What :meth:`Reader.number` mode 2 picks from: the values decoders get wrong."""


# ---------------------------------------------------------------------------------------------------------
# byte layouts of the structured targets


class Reader:
    """Fields from fuzzer bytes: fixed-size little-endian numbers, length-prefixed blobs and texts.

    Reading past the end yields zeros (and empty blobs), so every input decodes to some value of the layout.
    """

    def __init__(self, data: bytes) -> None:
        self._data = data
        self._pos = 0

    @property
    def exhausted(self) -> bool:
        return self._pos >= len(self._data)

    def take(self, n: int) -> bytes:
        out = self._data[self._pos : self._pos + n]
        self._pos += n
        return out.ljust(n, b"\0")

    def u8(self) -> int:
        return self.take(1)[0]

    def u16(self) -> int:
        return int.from_bytes(self.take(2), "little")

    def i16(self) -> int:
        return int.from_bytes(self.take(2), "little", signed=True)

    def u32(self) -> int:
        return int.from_bytes(self.take(4), "little")

    def u64(self) -> int:
        return int.from_bytes(self.take(8), "little")

    def number(self) -> float:
        """Mode byte, then: 0 a raw double (8 bytes), 1 an int16 in thousandths, 2 one of SPECIAL_FLOATS
        (1 byte), 3 an int32."""
        mode = self.u8() % 4
        if mode == 0:
            value: float = struct.unpack("<d", self.take(8))[0]
            return value
        if mode == 1:
            return self.i16() / 1000
        if mode == 2:
            return SPECIAL_FLOATS[self.u8() % len(SPECIAL_FLOATS)]
        return float(int.from_bytes(self.take(4), "little", signed=True))

    def blob(self) -> bytes:
        """A u16 length, then that many bytes (fewer if the input ends first)."""
        n = self.u16()
        out = self._data[self._pos : self._pos + n]
        self._pos += n
        return out

    def text(self) -> str:
        """A blob as UTF-8 (invalid bytes replaced: the writers the targets feed take only valid text)."""
        return self.blob().decode("utf-8", errors="replace")


class Writer:
    """Packs the fields :class:`Reader` reads, in the same order."""

    def __init__(self) -> None:
        self._out = bytearray()

    def getvalue(self) -> bytes:
        return bytes(self._out)

    def u8(self, value: int) -> Writer:
        self._out += (value & 0xFF).to_bytes(1, "little")
        return self

    def u16(self, value: int) -> Writer:
        self._out += value.to_bytes(2, "little")
        return self

    def i16(self, value: int) -> Writer:
        self._out += value.to_bytes(2, "little", signed=True)
        return self

    def u32(self, value: int) -> Writer:
        self._out += value.to_bytes(4, "little")
        return self

    def u64(self, value: int) -> Writer:
        self._out += value.to_bytes(8, "little")
        return self

    def number(self, value: float) -> Writer:
        milli = value * 1000
        if math.isfinite(milli) and milli == round(milli) and -(2**15) <= milli < 2**15:
            return self.u8(1).i16(round(milli))
        return self.u8(0)._raw(struct.pack("<d", value))

    def blob(self, value: bytes) -> Writer:
        return self.u16(len(value))._raw(value)

    def text(self, value: str) -> Writer:
        return self.blob(value.encode("utf-8"))

    def _raw(self, value: bytes) -> Writer:
        self._out += value
        return self


# ---------------------------------------------------------------------------------------------------------
# messages


class _Header(TypedDict):
    seq: int
    stamp_ns: int
    epoch_ns: int


def messages() -> dict[str, list[bytes]]:
    """Valid encoded messages, by type tag: every type of runtime.messages.MESSAGE_TYPES, some twice."""
    from runtime import messages as m

    zeta = (1.0, 1.5707963267948966, 2.2)
    pose = (0.1, -1.2, 1.5)
    hdr = _Header(seq=3, stamp_ns=NOW_NS, epoch_ns=7)
    built: list[m.Message] = [
        m.CameraFrame(source="capture", **hdr, width=2, height=2, capture_stamp_ns=NOW_NS, data=bytes(range(12))),
        m.Bearings(
            source="vision", **hdr, status=m.STATUS_OK, zeta=zeta, seen_zeta=zeta, roll_rad=0.01,
            centroids_px=((120.5, 240.0), (320.0, 238.5), (520.0, 241.0)), frame_seq=9, frame_stamp_ns=NOW_NS,
        ),
        m.Bearings(
            source="vision", **hdr, status="MISSING_BEACON", seen_zeta=(1.0, None, 2.2), frame_seq=10,
            frame_stamp_ns=NOW_NS, replayed=True,
        ),
        m.PoseEstimate(
            source="pose", **hdr, valid=True, status=m.STATUS_OK, x_m=pose[0], y_m=pose[1], theta_rad=pose[2],
            bearings_seq=9, bearings_stamp_ns=NOW_NS, frame_stamp_ns=NOW_NS,
        ),
        m.PoseEstimate(
            source="pose", **hdr, valid=False, status="NO_BEARINGS", bearings_seq=10, bearings_stamp_ns=NOW_NS,
            frame_stamp_ns=NOW_NS,
        ),
        m.ControllerState(
            source="supervisor", **hdr, mode="f2", reason="regulating towards the goal", situation="TOO_FAR",
            never_seen=(3,), search_s=0.5, tried=("TOO_FAR",), step_ns=NOW_NS, bearings_seq=9, planner=True,
            phi=0.4, xi=0.1, sigma=-0.2, u_forward_mps=0.1, u_turn_radps=0.05, goal=pose, zeta_goal=zeta,
            switches=2, pose_seq=3, frame_stamp_ns=NOW_NS,
        ),
        m.GaitCommand(source="supervisor", **hdr, speed_level=1, forward_mps=0.1, turn_radps=-0.2,
                      frame_stamp_ns=NOW_NS),
        m.GaitCommand(source="supervisor", **hdr, speed_level=0, forward_mps=0.0, turn_radps=0.0, stop=True),
        m.DriverStatus(
            source="driver", **hdr, state="active", faults=("heartbeat",), last_command_seq=4,
            last_sent_forward_mps=0.1, last_sent_turn_radps=-0.2, last_sent_stop=False, command_age_s=0.01,
            heartbeat_age_s=0.02, counters={"sent": 10, "bad_crc": 0},
        ),
        m.SimTruth(source="sim_robot", **hdr, x_m=pose[0], y_m=pose[1], theta_rad=pose[2], pitch_rad=0.01,
                   forward_mps=0.1, visible=(True, True, False), sim_time_s=3.0),
        m.Health(source="vision", **hdr, process="vision", state="running", healthy=True, status="ok",
                 counters={"frames": 30, "rejected": 1}, uptime_s=10.0, loop_age_s=0.01),
        m.Goal(source="goal", **hdr, kind="pose", pose=pose),
        m.Goal(source="goal", **hdr, kind="snapshot"),
        m.GoalReply(source="supervisor", **hdr, accepted=True, pose=pose, zeta_goal=zeta),
    ]
    out: dict[str, list[bytes]] = {m.tag_of(t): [] for t in m.MESSAGE_TYPES}
    for message in built:
        out[m.tag_of(type(message))].append(m.encode(message))
    missing = [tag for tag, payloads in out.items() if not payloads]
    if missing:
        raise AssertionError(f"bench.fuzz_corpus.messages: no seed for {missing} (every type needs one)")
    return out


# ---------------------------------------------------------------------------------------------------------
# CAN


def frame_classes() -> list[type[gp.Frame]]:
    """The frame dataclasses of drivers.gait_protocol, in the order of the CAN encode target's class byte."""
    from drivers import gait_protocol as gp

    return [gp.StopFrame, gp.GaitCommandFrame, gp.DriverHeartbeatFrame, gp.MotorStatusFrame]


def is_float_field(field: dataclasses.Field[object]) -> bool:
    """A frame field holding a physical value (a float); the others hold integers (enums, flags, counter)."""
    return field.type in ("float", float)


def frames() -> list[gp.Frame]:
    """Valid frames of every message of drivers/rhex_gait.dbc."""
    from drivers import gait_protocol as gp

    return [
        gp.StopFrame(gp.StopReason.DEADMAN, 3),
        gp.GaitCommandFrame(gp.GaitMode.WALK, 0.2, -0.5, 7),
        gp.GaitCommandFrame(gp.GaitMode.STAND, 0.0, 0.0, 0),
        gp.DriverHeartbeatFrame(gp.DriverState.ACTIVE, gp.DriverFault.BUS_ERRORS, 0.05, 1),
        gp.MotorStatusFrame(gp.MotorState.WALKING, gp.GaitMode.WALK, 0.19, -0.48, gp.MotorFault.NONE, 15),
    ]


def can_frame_inputs() -> list[bytes]:
    """Inputs of the CAN decode targets: arbitration id (u16, low 11 bits), payload length (u8), payload."""
    from drivers import gait_protocol as gp

    out = []
    for frame in frames():
        encoded = gp.encode(frame)
        out.append(Writer().u16(encoded.arbitration_id).u8(len(encoded.data)).getvalue() + encoded.data)
    return out


def can_signal_inputs() -> list[bytes]:
    """Inputs of the CAN signals target: message index (u8, in the order of drivers.gait_protocol's IDs) and
    payload bytes 0-6 (the target computes the CRC byte)."""
    from drivers import gait_protocol as gp

    ids = [gp.STOP_ID, gp.GAIT_CMD_ID, gp.DRIVER_HEARTBEAT_ID, gp.MOTOR_STATUS_ID]
    out = []
    for frame in frames():
        encoded = gp.encode(frame)
        out.append(bytes([ids.index(encoded.arbitration_id)]) + encoded.data[: gp.CRC_BYTE])
    return out


def can_encode_inputs() -> list[bytes]:
    """Inputs of the CAN encode target: frame class (u8), then per field a type byte (0: as declared) and the
    value (:meth:`Reader.number` for a float field, an i16 for the others)."""
    classes = frame_classes()
    out = []
    for frame in frames():
        w = Writer().u8(classes.index(type(frame)))
        for field in dataclasses.fields(frame):
            value = getattr(frame, field.name)
            w.u8(0)
            if is_float_field(field):
                w.number(value)
            else:
                w.i16(int(value))
        out.append(w.getvalue())
    return out


# ---------------------------------------------------------------------------------------------------------
# configuration and landmark


def embedded_config() -> str:
    """The text of runtime/defaults/robot.toml as installed with the package."""
    return resources.files("runtime").joinpath("defaults/robot.toml").read_text(encoding="utf-8")


def config_sections(text: str) -> list[str]:
    """A TOML file cut before each ``[section]`` header: each piece is a valid file on its own."""
    pieces: list[list[str]] = [[]]
    for line in text.split("\n"):
        if line.startswith("[") and pieces[-1]:
            pieces.append([])
        pieces[-1].append(line)
    return ["\n".join(p) + "\n" for p in pieces if any(s.strip() and not s.startswith("#") for s in p)]


def config_inputs() -> list[bytes]:
    """The embedded configuration, whole and section by section."""
    text = embedded_config()
    return [text.encode(), *(s.encode() for s in config_sections(text))]


def override_inputs() -> list[bytes]:
    """``--set`` arguments, one per line: each a knob of the defaults file set to its default value."""
    from runtime import config

    out = []
    defaults = config.read_defaults()
    for section in ("supervisor", "driver", "gait", "zenoh", "camera"):
        table = defaults[section]
        lines = [f"{section}.{k}={config._show(v)}" for k, v in table.items() if not isinstance(v, dict)][:3]
        out.append("\n".join(lines).encode())
    return out


def landmark_inputs() -> list[bytes]:
    """The ``[landmark]`` section of the embedded configuration: a landmark file (load_landmark reads the
    ``landmark`` table of a TOML file), as is the same section with the header line dropped."""
    section = next(s for s in config_sections(embedded_config()) if s.startswith("[landmark]"))
    return [section.encode(), section.split("\n", 1)[1].encode()]


def landmark_spec_inputs() -> list[bytes]:
    """The paper's landmark as the inline ``rho1,rho2,alpha`` of ``--landmark``."""
    from control.camera_map import LINEAR_LANDMARK

    r1, r2, a = LINEAR_LANDMARK.rho1, LINEAR_LANDMARK.rho2, LINEAR_LANDMARK.alpha
    return [f"{r1},{r2},{a}".encode(), f"{r1:g},{r2:g},{a:.4f}".encode()]


# ---------------------------------------------------------------------------------------------------------
# vision files


def color_table_file(scratch: Path) -> Path:
    """A colour table learnt by vision.color_lut from three synthetic beacon samples and saved by it."""
    from vision import color_lut as cl

    rng = np.random.default_rng(0)
    samples = []
    for name, bgr in zip(cl.BEACON_CLASSES, ((40, 40, 220), (40, 200, 40), (210, 60, 30)), strict=True):
        base = np.tile(np.array(bgr, np.int16), (24, 24, 1))
        image = np.clip(base + rng.integers(-12, 13, base.shape), 0, 255).astype(np.uint8)
        mask = np.zeros((24, 24), np.uint8)
        mask[4:20, 4:20] = 255
        samples.append((image, mask, name))
    path = scratch / "colours.npz"
    cl.save_color_table(path, cl.build_color_table(samples))
    return path


def color_table_members(path: Path) -> dict[str, bytes]:
    """The ``.npy`` members of a colour table file, by field name."""
    with zipfile.ZipFile(path) as z:
        return {name.removesuffix(".npy"): z.read(name) for name in z.namelist()}


COLOR_FIELDS = ("format", "class_names", "quant_shift", "table", "summaries")
"""The fields of a colour table file, in the order of the colour-fields target's layout."""


def color_fields_inputs(path: Path) -> list[bytes]:
    """Inputs of the colour-fields target: the real table (every field mode 1), then each small real member
    given as raw ``.npy`` bytes (mode 3) with the others real."""
    members = color_table_members(path)

    def one(raw_field: str | None, expected: int) -> bytes:
        w = Writer().u8(expected)
        for name in COLOR_FIELDS:
            if name == raw_field:
                w.u8(3).blob(members[name])
            else:
                w.u8(1)
        return w.u8(0).getvalue()  # no extra member

    small = [n for n in COLOR_FIELDS if len(members[n]) < 4096]
    return [one(None, 0), one(None, 1), *(one(n, 0) for n in small)]


def calibration_files(scratch: Path) -> list[Path]:
    """A camera calibration saved by vision.calibration_io as YAML, XML and JSON (OpenCV FileStorage)."""
    from vision.calibration_io import CameraCalibration, save_camera_calibration

    k = np.array([[612.5, 0.0, 319.5], [0.0, 611.0, 239.5], [0.0, 0.0, 1.0]])
    d = np.array([[-0.21, 0.05, 0.001, -0.0005, 0.0]])
    calib = CameraCalibration(640, 480, k, d)
    out = []
    for suffix in ("yaml", "xml", "json"):
        path = scratch / f"camera.{suffix}"
        save_camera_calibration(path, calib, rms_px=0.31, n_frames=24, board=(9, 6), square_m=0.025)
        out.append(path)
    return out


# ---------------------------------------------------------------------------------------------------------
# recordings


def seed_provenance() -> dict[str, object]:
    """The caller's part of a provenance record, as runtime.recording.provenance() builds it (without running
    git or hashing files: the fuzzer's seeds must not depend on the checkout)."""
    return {
        "package_version": None,
        "git_revision": None,
        "git_dirty": None,
        "hostname": "fuzz-seed",
        "python_version": platform.python_version(),
        "platform": platform.platform(),
        "command": ["rhex-servo", "bench", "fuzz"],
        "configs": {"fuzz": {"seed": True}},
    }


RECORDED_TYPES: tuple[tuple[Literal["none", "zstd", "lz4"], tuple[str, ...]], ...] = (
    ("none", ("GaitCommand", "Goal")),
    ("zstd", ("PoseEstimate",)),
    ("lz4", ("Health",)),
)
"""(compression, message types) of each seed recording: few types each, as every type adds its schema."""


def recordings(scratch: Path) -> list[Path]:
    """Small recordings written by runtime.recording.Recorder: each of RECORDED_TYPES, every seed message of
    its types, on one key per type."""
    from runtime import keys
    from runtime import messages as m
    from runtime.recording import Recorder

    payloads = messages()
    out = []
    for compression, tags in RECORDED_TYPES:
        path = scratch / f"recording-{compression}.mcap"
        with Recorder(path, provenance=seed_provenance(), force=True, compression=compression,
                      chunk_size=4096) as rec:
            for i, (tag, encoded) in enumerate((t, e) for t in tags for e in payloads[t]):
                message = m.decode(encoded, m.message_type_for(tag))
                rec.record(keys.key("fuzz", f"seed/{tag}"), message, log_time_ns=NOW_NS + i)
        out.append(path)
    return out


@dataclass(frozen=True)
class McapRecord:
    """One record of the mcap-records target's layout: a message (with its channel and schema) or metadata."""

    topic: str = ""
    schema_name: str = ""
    schema_encoding: str = ""
    schema_data: bytes = b""
    message_encoding: str = ""
    data: bytes = b""
    log_time: int = 0
    publish_time: int = 0
    sequence: int = 0
    metadata_name: str | None = None
    metadata: tuple[tuple[str, str], ...] = ()


def pack_mcap_records(records: list[McapRecord], compression: int = 0) -> bytes:
    """The mcap-records layout: compression (u8), then per record a kind (u8: 0 message, 1 metadata) and
    its fields; see :func:`read_mcap_records`."""
    w = Writer().u8(compression)
    for r in records:
        if r.metadata_name is None:
            w.u8(0).text(r.topic).text(r.schema_name).text(r.schema_encoding).blob(r.schema_data)
            w.text(r.message_encoding).blob(r.data).u64(r.log_time).u64(r.publish_time).u32(r.sequence)
        else:
            w.u8(1).text(r.metadata_name).u8(len(r.metadata))
            for k, v in r.metadata:
                w.text(k).text(v)
    return w.getvalue()


def read_mcap_records(data: bytes) -> tuple[int, list[McapRecord]]:
    """Inverse of :func:`pack_mcap_records`: (compression, records), at most 64 records."""
    r = Reader(data)
    compression = r.u8()
    out: list[McapRecord] = []
    while not r.exhausted and len(out) < 64:
        if r.u8() % 2 == 0:
            out.append(McapRecord(r.text(), r.text(), r.text(), r.blob(), r.text(), r.blob(), r.u64(), r.u64(),
                                  r.u32()))
        else:
            name = r.text()
            out.append(McapRecord(metadata_name=name, metadata=tuple((r.text(), r.text()) for _ in range(r.u8()))))
    return compression, out


def mcap_records_of(path: Path) -> list[McapRecord]:
    """The records of an MCAP file, in file order (messages with their channel and schema, then metadata)."""
    from mcap.reader import make_reader

    out: list[McapRecord] = []
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            out.append(McapRecord(
                channel.topic, schema.name if schema else "", schema.encoding if schema else "",
                schema.data if schema else b"", channel.message_encoding, message.data, message.log_time,
                message.publish_time, message.sequence,
            ))
        for meta in reader.iter_metadata():
            out.append(McapRecord(metadata_name=meta.name, metadata=tuple(meta.metadata.items())))
    return out


def mcap_record_inputs(scratch: Path) -> list[bytes]:
    """Each seed recording's records in the mcap-records layout."""
    return [pack_mcap_records(mcap_records_of(p), i) for i, p in enumerate(recordings(scratch))]
