"""The RHex gait CAN protocol: pure encode/decode of the frames laid out in ``drivers/rhex_gait.dbc``.

The DBC file is the source of truth for IDs, bit positions, scales and value ranges; this module loads it
once (through :mod:`importlib.resources`, so it works from an installed wheel), checks that the layout is
the one the code relies on, and converts between frozen dataclasses in SI units and 8-byte payloads.

Every frame carries a 4-bit rolling counter in bits 4-7 and a CRC-8/SAE-J1850 in byte 7, computed over
the 11-bit identifier (two little-endian bytes) followed by payload bytes 0-6, so a frame copied under
another ID fails its CRC.

* :func:`encode` clamps physical values to the DBC range, rounds them to the signal resolution and reports
  which signals it clamped (``EncodedFrame.clamped``). Non-finite values and bad counters raise.
* :func:`decode` checks length, ID, CRC, enumerations and DBC ranges, and raises a :class:`ProtocolError`
  subclass naming the message and signal. Counters are stateful per receiver: :class:`CounterTracker`.

No I/O and no python-can here; :mod:`drivers.can_bus` moves the bytes.
"""

from __future__ import annotations

import enum
import functools
import math
from dataclasses import dataclass
from importlib import resources
from typing import Any

import cantools
from cantools.database.can import Database, Message

DBC_PACKAGE = "drivers"
DBC_RESOURCE = "rhex_gait.dbc"
DBC_DISPLAY_PATH = "drivers/rhex_gait.dbc"

STOP_ID = 0x080
GAIT_CMD_ID = 0x100
DRIVER_HEARTBEAT_ID = 0x110
MOTOR_STATUS_ID = 0x200

FRAME_LENGTH = 8
COUNTER_MODULO = 16
CRC_BYTE = 7

#: RHex's discrete forward gait speeds in m/s (magnitudes, ascending, 0 = stand). See docs/can.md for why.
DEFAULT_GAIT_SPEEDS_MPS: tuple[float, ...] = (0.0, 0.1, 0.2, 0.3)


class GaitMode(enum.IntEnum):
    """GAIT_CMD_Mode / MOTOR_STATUS_ActiveGait."""

    STOP = 0
    STAND = 1
    WALK = 2


class StopReason(enum.IntEnum):
    """STOP_Reason."""

    COMMANDED = 0
    DEADMAN = 1
    HEARTBEAT_LOST = 2
    BUS_FAULT = 3
    STARTUP = 4
    SHUTDOWN = 5


class DriverState(enum.IntEnum):
    """DRIVER_HEARTBEAT_State: the driver's state machine (see drivers/gait_driver.py)."""

    IDLE = 0  # no valid command received yet
    ACTIVE = 1  # fresh commands, GAIT_CMD on the bus
    STOPPED = 2  # a fresh command asked for a stop
    DEADMAN = 3  # no fresh command for timeout_s
    FAULT = 4  # link or motor-stack heartbeat fault


class MotorState(enum.IntEnum):
    """MOTOR_STATUS_State."""

    BOOT = 0
    STANDING = 1
    WALKING = 2
    STOPPED = 3
    WATCHDOG = 4
    FAULT = 5


class DriverFault(enum.IntFlag):
    """DRIVER_HEARTBEAT_Faults bits."""

    NONE = 0
    NO_HEARTBEAT = 1
    BUS_ERRORS = 2
    BUS_OFF = 4
    TX_BUFFER_FULL = 8
    SEND_FAILED = 16
    LINK_DOWN = 32
    RECV_FAILED = 64


class MotorFault(enum.IntFlag):
    """MOTOR_STATUS_Faults bits."""

    NONE = 0
    WATCHDOG = 1
    BAD_CRC = 2
    BAD_COUNTER = 4
    OUT_OF_RANGE = 8
    MOTOR = 16
    ESTOP = 32


# --------------------------------------------------------------------------------------------- errors


class ProtocolError(ValueError):
    """A frame that cannot be encoded or decoded; the message names the DBC message and signal."""


class DbcLayoutError(ProtocolError):
    """drivers/rhex_gait.dbc does not have the layout this module relies on."""


class UnknownFrameError(ProtocolError):
    """An arbitration ID that is not in the DBC."""


class FrameFormatError(ProtocolError):
    """Wrong payload length."""


class CrcError(ProtocolError):
    """The CRC byte does not match the frame."""


class SignalRangeError(ProtocolError):
    """A decoded signal outside its DBC range or its enumeration."""


class EncodeValueError(ProtocolError):
    """A value that cannot be put on the bus (non-finite number, counter outside 0..15)."""


# --------------------------------------------------------------------------------------------- frames


@dataclass(frozen=True)
class StopFrame:
    """STOP (0x080), driver → motor stack."""

    reason: StopReason
    counter: int


@dataclass(frozen=True)
class GaitCommandFrame:
    """GAIT_CMD (0x100), driver → motor stack. Speeds in m/s along body +y and rad/s counter-clockwise."""

    mode: GaitMode
    forward_mps: float
    turn_radps: float
    counter: int


@dataclass(frozen=True)
class DriverHeartbeatFrame:
    """DRIVER_HEARTBEAT (0x110), driver → motor stack."""

    state: DriverState
    faults: DriverFault
    command_age_s: float
    counter: int


@dataclass(frozen=True)
class MotorStatusFrame:
    """MOTOR_STATUS (0x200), motor stack → driver; doubles as the motor stack's heartbeat."""

    state: MotorState
    active_gait: GaitMode
    forward_mps: float
    turn_radps: float
    faults: MotorFault
    counter: int


Frame = StopFrame | GaitCommandFrame | DriverHeartbeatFrame | MotorStatusFrame


@dataclass(frozen=True)
class EncodedFrame:
    """A payload ready for the bus. ``clamped`` names the signals whose value was clamped to the DBC range."""

    arbitration_id: int
    data: bytes
    name: str
    clamped: tuple[str, ...] = ()


# (attribute, signal suffix, type): type is an IntEnum/IntFlag class, float (scaled) or int (counter).
_FieldSpec = tuple[str, str, Any]


@dataclass(frozen=True)
class _MessageSpec:
    name: str
    frame_id: int
    cls: type[Frame]
    fields: tuple[_FieldSpec, ...]


_SPECS: tuple[_MessageSpec, ...] = (
    _MessageSpec("STOP", STOP_ID, StopFrame, (("reason", "Reason", StopReason), ("counter", "Counter", int))),
    _MessageSpec(
        "GAIT_CMD",
        GAIT_CMD_ID,
        GaitCommandFrame,
        (
            ("mode", "Mode", GaitMode),
            ("forward_mps", "ForwardSpeed", float),
            ("turn_radps", "TurnRate", float),
            ("counter", "Counter", int),
        ),
    ),
    _MessageSpec(
        "DRIVER_HEARTBEAT",
        DRIVER_HEARTBEAT_ID,
        DriverHeartbeatFrame,
        (
            ("state", "State", DriverState),
            ("faults", "Faults", DriverFault),
            ("command_age_s", "CommandAge", float),
            ("counter", "Counter", int),
        ),
    ),
    _MessageSpec(
        "MOTOR_STATUS",
        MOTOR_STATUS_ID,
        MotorStatusFrame,
        (
            ("state", "State", MotorState),
            ("active_gait", "ActiveGait", GaitMode),
            ("forward_mps", "ForwardSpeed", float),
            ("turn_radps", "TurnRate", float),
            ("faults", "Faults", MotorFault),
            ("counter", "Counter", int),
        ),
    ),
)
_SPEC_BY_ID = {s.frame_id: s for s in _SPECS}
_SPEC_BY_CLASS = {s.cls: s for s in _SPECS}


# --------------------------------------------------------------------------------------------- DBC


def dbc_text() -> str:
    """The DBC file's text, read from the installed ``drivers`` package."""
    return resources.files(DBC_PACKAGE).joinpath(DBC_RESOURCE).read_text(encoding="utf-8")


@functools.cache
def database() -> Database:
    """The parsed DBC, loaded once and checked against the layout this module relies on."""
    try:
        db = cantools.database.load_string(dbc_text(), database_format="dbc")
    except Exception as e:  # cantools raises several parser exception types
        raise DbcLayoutError(f"{DBC_DISPLAY_PATH}: cannot parse: {e}") from e
    assert isinstance(db, Database)
    _check_layout(db)
    return db


def _check_layout(db: Database) -> None:
    for spec in _SPECS:
        where = f"{DBC_DISPLAY_PATH}: message {spec.name}"
        try:
            msg = db.get_message_by_name(spec.name)
        except KeyError:
            raise DbcLayoutError(f"{where} is missing") from None
        if msg.frame_id != spec.frame_id or msg.is_extended_frame:
            raise DbcLayoutError(f"{where}: expected standard ID {spec.frame_id:#05x}, got {msg.frame_id:#x}")
        if msg.length != FRAME_LENGTH:
            raise DbcLayoutError(f"{where}: expected length {FRAME_LENGTH}, got {msg.length}")
        names = {s.name for s in msg.signals}
        for _attr, suffix, _kind in spec.fields:
            if f"{spec.name}_{suffix}" not in names:
                raise DbcLayoutError(f"{where}: signal {spec.name}_{suffix} is missing")
        counter = msg.get_signal_by_name(f"{spec.name}_Counter")
        crc = msg.get_signal_by_name(f"{spec.name}_CRC") if f"{spec.name}_CRC" in names else None
        if (counter.start, counter.length) != (4, 4):
            raise DbcLayoutError(f"{where}: {counter.name} must be bits 4-7")
        if crc is None or (crc.start, crc.length, crc.byte_order) != (56, 8, "little_endian"):
            raise DbcLayoutError(f"{where}: {spec.name}_CRC must be byte 7")


def message_name(arbitration_id: int) -> str:
    """The DBC message name for an ID, or ``0x…`` if unknown."""
    spec = _SPEC_BY_ID.get(arbitration_id)
    return spec.name if spec else f"{arbitration_id:#05x}"


# --------------------------------------------------------------------------------------------- CRC, counter


def _crc8_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC8_TABLE = _crc8_table(0x1D)


def crc8_sae_j1850(data: bytes) -> int:
    """CRC-8/SAE-J1850: poly 0x1D, init 0xFF, no reflection, xorout 0xFF (check 0x4B for b"123456789")."""
    crc = 0xFF
    for b in data:
        crc = _CRC8_TABLE[crc ^ b]
    return crc ^ 0xFF


def frame_crc(arbitration_id: int, data: bytes | bytearray) -> int:
    """The CRC byte for a frame: over the ID as two little-endian bytes, then payload bytes 0-6."""
    return crc8_sae_j1850(arbitration_id.to_bytes(2, "little") + bytes(data[:CRC_BYTE]))


def counter_gap(previous: int, current: int) -> int:
    """(current − previous) mod 16: 1 is the next frame, 0 a repeat, k > 1 means k − 1 frames lost."""
    return (current - previous) % COUNTER_MODULO


def next_counter(counter: int) -> int:
    """The rolling counter after ``counter``."""
    return (counter + 1) % COUNTER_MODULO


class CounterVerdict(enum.Enum):
    FIRST = "first"
    NEXT = "next"
    REPEATED = "repeated"
    GAP = "gap"


@dataclass(frozen=True)
class CounterCheck:
    verdict: CounterVerdict
    lost: int  # frames missing before this one (GAP only)

    @property
    def fresh(self) -> bool:
        """True unless the frame repeats the previous counter (a stale or duplicated frame)."""
        return self.verdict is not CounterVerdict.REPEATED


class CounterTracker:
    """Rolling-counter check per arbitration ID, for one receiver. Repeats are stale; gaps count losses."""

    def __init__(self) -> None:
        self._last: dict[int, int] = {}

    def check(self, arbitration_id: int, counter: int) -> CounterCheck:
        previous = self._last.get(arbitration_id)
        if previous is None:
            self._last[arbitration_id] = counter
            return CounterCheck(CounterVerdict.FIRST, 0)
        gap = counter_gap(previous, counter)
        if gap == 0:
            return CounterCheck(CounterVerdict.REPEATED, 0)
        self._last[arbitration_id] = counter
        if gap == 1:
            return CounterCheck(CounterVerdict.NEXT, 0)
        return CounterCheck(CounterVerdict.GAP, gap - 1)

    def reset(self, arbitration_id: int | None = None) -> None:
        """Forget one ID (or all): the next frame is FIRST again, e.g. after the sender restarted."""
        if arbitration_id is None:
            self._last.clear()
        else:
            self._last.pop(arbitration_id, None)


# ------------------------------------------------------------------------------------ encode / decode


def encode(frame: Frame) -> EncodedFrame:
    """Encode a frame dataclass; clamps floats to the DBC range and reports the clamped signal names.

    Raises :class:`EncodeValueError` for non-finite values, counters outside 0..15 and bad enum values.
    """
    spec = _SPEC_BY_CLASS.get(type(frame))
    if spec is None:
        raise EncodeValueError(f"cannot encode {type(frame).__name__}: not a gait protocol frame")
    msg = database().get_message_by_name(spec.name)
    values: dict[str, int | float] = {}
    clamped: list[str] = []
    for attr, suffix, kind in spec.fields:
        signal_name = f"{spec.name}_{suffix}"
        value = getattr(frame, attr)
        if kind is float:
            values[signal_name] = _encode_float(msg, signal_name, value, clamped)
        elif kind is int:
            if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < COUNTER_MODULO:
                raise EncodeValueError(f"{spec.name}.{signal_name}: counter must be an int in 0..15, got {value!r}")
            values[signal_name] = value
        else:
            try:
                member = kind(value)
            except (ValueError, TypeError):
                raise EncodeValueError(f"{spec.name}.{signal_name}: {value!r} is not a {kind.__name__}") from None
            # IntFlag keeps unknown bits (and maps -1 to all bits): refuse what decode() would refuse.
            if member != value or (issubclass(kind, enum.IntFlag) and int(member) & ~_all_bits(kind)):
                raise EncodeValueError(f"{spec.name}.{signal_name}: {value!r} is not a {kind.__name__}")
            values[signal_name] = int(member)
    values[f"{spec.name}_CRC"] = 0
    try:
        raw = bytearray(msg.encode(values, scaling=True, padding=False, strict=True))
    except Exception as e:  # cantools.database.errors.EncodeError and friends
        raise EncodeValueError(f"{spec.name}: {e}") from e
    raw[CRC_BYTE] = frame_crc(spec.frame_id, raw)
    return EncodedFrame(spec.frame_id, bytes(raw), spec.name, tuple(clamped))


def _encode_float(msg: Message, signal_name: str, value: float, clamped: list[str]) -> float:
    signal = msg.get_signal_by_name(signal_name)
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise EncodeValueError(f"{msg.name}.{signal_name}: {value!r} is not a number") from None
    if not math.isfinite(value):
        raise EncodeValueError(f"{msg.name}.{signal_name}: {value!r} is not finite")
    lo = signal.minimum if signal.minimum is not None else -math.inf
    hi = signal.maximum if signal.maximum is not None else math.inf
    if value < lo or value > hi:
        clamped.append(signal_name)
        value = min(max(value, lo), hi)
    # Round to the signal's resolution so that decode(encode(x)) is exactly the quantised value.
    return _quantise(value, signal.scale)


def _quantise(value: float, scale: float) -> float:
    """``value`` rounded to a multiple of ``scale``, as the nearest double to the decimal (−0.35, not
    −0.35000000000000003) when 1/scale is an integer, e.g. 0.001."""
    raw = round(value / scale)
    inverse = 1.0 / scale
    if abs(inverse - round(inverse)) < 1e-9:
        return raw / round(inverse)
    return raw * scale


def decode(arbitration_id: int, data: bytes) -> Frame:
    """Decode and check one payload. Raises a :class:`ProtocolError` subclass naming message and signal."""
    spec = _SPEC_BY_ID.get(arbitration_id)
    if spec is None:
        raise UnknownFrameError(f"{arbitration_id:#05x}: not a message of {DBC_DISPLAY_PATH}")
    data = bytes(data)
    if len(data) != FRAME_LENGTH:
        raise FrameFormatError(f"{spec.name}: expected {FRAME_LENGTH} bytes, got {len(data)}")
    expected = frame_crc(arbitration_id, data)
    if data[CRC_BYTE] != expected:
        raise CrcError(f"{spec.name}: CRC {data[CRC_BYTE]:#04x} does not match {expected:#04x}")
    msg = database().get_message_by_name(spec.name)
    signals = msg.decode(data, decode_choices=False, scaling=True)
    assert isinstance(signals, dict)
    kwargs: dict[str, Any] = {}
    for attr, suffix, kind in spec.fields:
        signal_name = f"{spec.name}_{suffix}"
        signal = msg.get_signal_by_name(signal_name)
        value = signals[signal_name]
        assert isinstance(value, int | float)  # decode_choices=False: every signal decodes to a number
        if kind is float:
            value = _quantise(float(value), signal.scale)
            if (signal.minimum is not None and value < signal.minimum) or (
                signal.maximum is not None and value > signal.maximum
            ):
                raise SignalRangeError(
                    f"{spec.name}.{signal_name}: {value} outside [{signal.minimum}, {signal.maximum}]"
                )
            kwargs[attr] = value
        elif kind is int:
            kwargs[attr] = int(value)
        else:
            try:
                kwargs[attr] = kind(int(value))
            except ValueError:
                raise SignalRangeError(f"{spec.name}.{signal_name}: {value} is not a {kind.__name__}") from None
            if issubclass(kind, enum.IntFlag) and int(value) & ~_all_bits(kind):
                raise SignalRangeError(f"{spec.name}.{signal_name}: unknown bits in {int(value):#04x}")
    return spec.cls(**kwargs)


def _all_bits(flag_cls: type[enum.IntFlag]) -> int:
    bits = 0
    for member in flag_cls:
        bits |= int(member)
    return bits


def describe(frame: Frame) -> dict[str, Any]:
    """A JSON-friendly dict of a decoded frame (enum names, floats in SI units)."""
    spec = _SPEC_BY_CLASS[type(frame)]
    out: dict[str, Any] = {"name": spec.name}
    for attr, _suffix, kind in spec.fields:
        value = getattr(frame, attr)
        if isinstance(kind, type) and issubclass(kind, enum.IntFlag):
            out[attr] = [m.name for m in kind if m.value and value & m.value]
        elif isinstance(kind, type) and issubclass(kind, enum.IntEnum):
            out[attr] = value.name
        else:
            out[attr] = value
    return out
