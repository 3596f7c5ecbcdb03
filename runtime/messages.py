"""Typed, versioned messages between rhex-servo processes: msgspec Structs over MessagePack.

Every message is a frozen :class:`Message` subclass, encoded as a MessagePack map whose ``type`` field names
the class. Each carries a header:

* ``version`` — :data:`SCHEMA_VERSION`; a receiver rejects any other value (``wrong_version``).
* ``source`` — the publishing process's name (``capture``, ``supervisor``, ...).
* ``epoch_ns`` — the source process's start time on its monotonic clock (ns). A larger value means the source
  restarted, so its sequence numbers start again.
* ``seq`` — the source's sequence number on this stream, +1 per message.
* ``stamp_ns`` — the source's ``time.monotonic_ns()`` when it published. On Linux ``CLOCK_MONOTONIC`` is
  shared by all processes of one host, so ages are meaningful between processes of one robot (not between
  hosts: a ground station must not judge freshness by it).

:func:`decode` validates everything a hostile or broken peer could send and raises :class:`MessageError`
with a :class:`Reject` reason code; :class:`Receiver` adds the per-stream checks (stale, from the future,
duplicated, out of order) and counts each reason. Units are in the field names (``_m``, ``_rad``, ``_ns``,
``_mps``).
"""

from __future__ import annotations

import enum
import math
import time
from collections import Counter, OrderedDict
from typing import Annotated, Any, ClassVar, Generic, Literal, TypeVar

import msgspec
from msgspec import Meta

SCHEMA_VERSION = 1
"""Version of every schema in this module. Bump it on any incompatible change."""

STATUS_OK = "OK"
"""The ``status`` of a Bearings or PoseEstimate that carries a usable value; anything else says why not.

Statuses are short identifiers, as vision.pipeline.Status spells them (``OK``, ``MISSING_BEACON``, ...)."""

Name = Annotated[str, Meta(pattern=r"^[A-Za-z0-9_.-]{1,64}$")]
Status = Annotated[str, Meta(pattern=r"^[A-Za-z0-9_]{1,32}$")]
Text = Annotated[str, Meta(max_length=256)]
U64 = Annotated[int, Meta(ge=0, le=2**63 - 1)]
Count = Annotated[int, Meta(ge=0, le=2**63 - 1)]
Counters = Annotated[dict[Annotated[str, Meta(max_length=64)], Count], Meta(max_length=256)]
Vec3 = tuple[float, float, float]
Pose3 = tuple[float, float, float]  # (x_m, y_m, theta_rad) in the world frame of docs/paper-corrections.md
Pixel = tuple[float, float]  # (u_px, v_px), OpenCV image coordinates


class Reject(enum.StrEnum):
    """Why a received payload was not accepted. Values are stable: they appear in counters and logs."""

    MALFORMED = "malformed"  # not MessagePack, not a map, or no type/version header
    TRUNCATED = "truncated"  # MessagePack that ends early
    OVERSIZED = "oversized"  # larger than the type's max_size
    WRONG_VERSION = "wrong_version"  # version != SCHEMA_VERSION
    WRONG_TYPE = "wrong_type"  # a type tag other than the stream's (or unknown)
    INVALID = "invalid"  # a field of the wrong type, out of range, unknown, or inconsistent
    NON_FINITE = "non_finite"  # NaN or ±inf in a float field
    STALE = "stale"  # older than the receiver's max age
    FUTURE = "future"  # stamped later than the receiver's clock (impossible on one host)
    DUPLICATE = "duplicate"  # same source, epoch and sequence number as an accepted message
    OUT_OF_ORDER = "out_of_order"  # lower sequence number, or an older epoch, than an accepted message


class MessageError(ValueError):
    """A payload that must not be used: ``reason`` is the :class:`Reject` code, ``detail`` says why."""

    def __init__(self, reason: Reject, detail: str) -> None:
        super().__init__(f"{reason.value}: {detail}")
        self.reason = reason
        self.detail = detail


class Message(
    msgspec.Struct,
    frozen=True,
    forbid_unknown_fields=True,
    kw_only=True,
    tag_field="type",
    tag=True,
):
    """Header shared by every message (see the module docstring). Subclasses add their payload fields."""

    max_size: ClassVar[int] = 1024
    """Largest encoded size in bytes accepted for this type; larger payloads are rejected unread."""

    source: Name
    seq: U64
    stamp_ns: U64
    epoch_ns: U64 = 0
    version: int = SCHEMA_VERSION

    def check(self) -> str | None:
        """Cross-field consistency beyond the per-field types; returns what is wrong, or None."""
        return None


class CameraFrame(Message, frozen=True, kw_only=True):
    """One camera image. ``data`` is row-major ``height × width × 3`` bytes in ``encoding`` (BGR, 8 bit)."""

    max_size: ClassVar[int] = 1920 * 1080 * 3 + 1024

    width: Annotated[int, Meta(ge=1, le=4096)]
    height: Annotated[int, Meta(ge=1, le=4096)]
    encoding: Literal["bgr8"] = "bgr8"
    capture_stamp_ns: U64
    """Monotonic time (ns) at which the frame was exposed (capture) or rendered (simulated camera)."""
    data: bytes
    replayed: bool = False
    """A recording played back (``capture --source replay``), not a capture of now: everything computed from
    it is marked replayed, and the gait driver refuses replayed commands unless its bus is simulated."""

    def check(self) -> str | None:
        expected = self.width * self.height * 3
        if len(self.data) != expected:
            return f"data: expected width*height*3 = {expected} bytes, got {len(self.data)}"
        return None


class Bearings(Message, frozen=True, kw_only=True):
    """Beacon bearings ζ = (ζ₁, ζ₂, ζ₃) in rad (body frame, CCW from body +x; straight ahead is π/2).

    ``status`` is :data:`STATUS_OK` exactly when ``zeta`` is present. ``centroids_px`` lists the blob
    centroids the vision pipeline used, beacons 1, 2, 3 first when identified. ``seen_zeta``: the bearing of
    each beacon whose blob was found (None for the others), also when ``status`` is not OK — what the
    supervisor's search turns by when only part of the landmark is in view; equal to ``zeta`` when OK.
    """

    max_size: ClassVar[int] = 8 * 1024

    status: Status
    zeta: Vec3 | None = None
    seen_zeta: tuple[float | None, float | None, float | None] = (None, None, None)
    roll_rad: float | None = None
    centroids_px: Annotated[tuple[Pixel, ...], Meta(max_length=32)] = ()
    frame_seq: U64
    frame_stamp_ns: U64
    """``capture_stamp_ns`` of the source frame (for latency tracing and staleness)."""
    replayed: bool = False
    """Computed from a replayed frame (:attr:`CameraFrame.replayed`)."""

    def check(self) -> str | None:
        if (self.status == STATUS_OK) != (self.zeta is not None):
            return f"zeta: must be present exactly when status is {STATUS_OK!r} (status {self.status!r})"
        return None


class PoseEstimate(Message, frozen=True, kw_only=True):
    """Pose inferred from bearings by the inverse camera map (world frame). Invalid poses carry no numbers."""

    max_size: ClassVar[int] = 1024

    valid: bool
    status: Status
    x_m: float | None = None
    y_m: float | None = None
    theta_rad: float | None = None
    bearings_seq: U64
    bearings_stamp_ns: U64
    frame_stamp_ns: U64
    replayed: bool = False
    """Computed from replayed bearings (:attr:`Bearings.replayed`)."""

    def check(self) -> str | None:
        present = [v is not None for v in (self.x_m, self.y_m, self.theta_rad)]
        if self.valid and not all(present):
            return "x_m/y_m/theta_rad: a valid pose needs all three"
        if not self.valid and any(present):
            return "x_m/y_m/theta_rad: an invalid pose must not carry numbers"
        if self.valid != (self.status == STATUS_OK):
            return f"status: must be {STATUS_OK!r} exactly when valid (status {self.status!r})"
        return None


class ControllerState(Message, frozen=True, kw_only=True):
    """The supervisor's state: hybrid mode, navigation value φ, ξ, σ, the input u it chose and the goal."""

    max_size: ClassVar[int] = 4096

    mode: Status
    """e.g. ``f1``, ``f2``, ``done``, ``hold`` (stale or invalid input), ``emergency_stop``, ``emergency_rotate``,
    ``recover`` (walking back into Q), ``failed`` (the search gave up), ``idle`` (no goal)."""
    reason: Text = ""
    """The state machine's reason for this step's decision, in words."""
    situation: Status | None = None
    """While searching: what the bearings show (control.search.Situation, e.g. ``TOO_FAR``)."""
    never_seen: Annotated[tuple[Annotated[int, Meta(ge=1, le=3)], ...], Meta(max_length=3)] = ()
    """Beacons (1, 2, 3) not seen in any frame since the goal."""
    search_s: Annotated[float, Meta(ge=0)] = 0.0
    """Time spent searching and recovering since the goal (s)."""
    tried: Annotated[tuple[Status, ...], Meta(max_length=16)] = ()
    """The search situations acted on since the goal, in order (the first 16)."""
    failure: Text | None = None
    """Why the search gave up (mode ``failed``), else None."""
    step_ns: U64 | None = None
    """The supervisor's clock reading the step ran at (monotonic ns): with ``pose_seq`` and ``bearings_seq``
    what ``rhex-servo replay`` needs to re-run the step exactly."""
    bearings_seq: U64 | None = None
    """``seq`` of the newest Bearings message the supervisor had taken in when it stepped."""
    planner: bool = False
    """The short controller's paths to the goal were in use at this step (they are built in the background
    after a goal; replay attaches them where the recording says)."""
    paths_built: bool = False
    """The goal's path build had finished by this step, with paths (``planner``) or without; the supervisor
    stands on F2 until then (replay builds them at the same step)."""
    path_answers: U64 = 0
    """Path queries the supervisor had answered by this step (each answered in the background, used no sooner
    than ``[supervisor] track_query_latency_s`` after it was asked; replay answers where the recording says)."""
    phi: float | None = None
    xi: float | None = None
    sigma: float | None = None
    u_forward_mps: float
    u_turn_radps: float
    goal: Pose3 | None = None
    zeta_goal: Vec3 | None = None
    switches: Count = 0
    pose_seq: U64 | None = None
    frame_stamp_ns: U64 | None = None
    """Capture stamp of the frame behind the pose used, if any (for end-to-end latency)."""


class GaitCommand(Message, frozen=True, kw_only=True):
    """What the supervisor asks the driver to do.

    ``speed_level`` indexes ``[gait] speeds_mps`` (0 = stand; a negative level walks backwards),
    ``forward_mps`` is the speed that level means, ``turn_radps`` the yaw rate (CCW positive). ``stop`` asks
    for an explicit STOP and requires level 0, zero speed and zero turn rate.
    """

    max_size: ClassVar[int] = 512

    speed_level: Annotated[int, Meta(ge=-16, le=16)]
    forward_mps: Annotated[float, Meta(ge=-5.0, le=5.0)]
    turn_radps: Annotated[float, Meta(ge=-10.0, le=10.0)]
    stop: bool = False
    frame_stamp_ns: U64 | None = None
    replayed: bool = False
    """Decided on a replayed pose (:attr:`PoseEstimate.replayed`): the driver refuses it unless its bus is the
    simulated backend, so a replay can never drive a real robot."""

    def check(self) -> str | None:
        if self.stop and (self.speed_level != 0 or self.forward_mps != 0.0 or self.turn_radps != 0.0):
            return "stop: a stop command must have speed_level 0, forward_mps 0 and turn_radps 0"
        if (self.speed_level == 0) != (self.forward_mps == 0.0):
            return "forward_mps: must be 0 exactly when speed_level is 0"
        if self.speed_level != 0 and (self.speed_level > 0) != (self.forward_mps > 0):
            return "forward_mps: sign must match speed_level"
        return None


class DriverStatus(Message, frozen=True, kw_only=True):
    """The driver's view of the CAN link and of what it really put on the bus."""

    max_size: ClassVar[int] = 8 * 1024

    state: Status
    """e.g. ``idle``, ``active``, ``stopped``, ``deadman``, ``fault`` (drivers.gait_protocol.DriverState)."""
    faults: Annotated[tuple[Annotated[str, Meta(max_length=64)], ...], Meta(max_length=32)] = ()
    last_command_seq: U64 | None = None
    last_sent_forward_mps: float = 0.0
    last_sent_turn_radps: float = 0.0
    last_sent_stop: bool = True
    command_age_s: Annotated[float, Meta(ge=0)] | None = None
    heartbeat_age_s: Annotated[float, Meta(ge=0)] | None = None
    """Age of the motor stack's last status frame; None if none was ever received."""
    counters: Counters = {}
    sends: Annotated[tuple[tuple[U64, U64, U64], ...], Meta(max_length=32)] = ()
    """The latest first puts on the bus of a command (its first GAIT_CMD or STOP), oldest first, as (command
    seq, capture stamp of the frame it was decided on, when the bus took it) in ns: the latency's CAN leg."""


class SimTruth(Message, frozen=True, kw_only=True):
    """Ground truth of the simulated robot. Only tests and telemetry may read it, never the control path."""

    max_size: ClassVar[int] = 1024

    x_m: float
    y_m: float
    theta_rad: float
    pitch_rad: float = 0.0
    roll_rad: float = 0.0
    forward_mps: float = 0.0
    turn_radps: float = 0.0
    visible: tuple[bool, bool, bool]
    """Per beacon: inside the camera's field of view (horizontal and vertical) at this pose and pitch."""
    sim_time_s: Annotated[float, Meta(ge=0)] = 0.0


class Health(Message, frozen=True, kw_only=True):
    """A process's periodic report of itself (published by :class:`runtime.node.Node`)."""

    max_size: ClassVar[int] = 16 * 1024

    process: Name
    state: Literal["starting", "running", "stalled", "stopping"]
    healthy: bool
    status: Text = ""
    counters: Counters = {}
    last_error: Text | None = None
    uptime_s: Annotated[float, Meta(ge=0)]
    loop_age_s: Annotated[float, Meta(ge=0)] | None = None
    """Time since the process's loop last reported (``Node.heartbeat``); None before the first report."""


class Goal(Message, frozen=True, kw_only=True):
    """A goal request to the supervisor: a world pose, or ``snapshot`` = the currently seen bearings (ζ*)."""

    max_size: ClassVar[int] = 1024

    kind: Literal["pose", "snapshot"]
    pose: Pose3 | None = None

    def check(self) -> str | None:
        if (self.kind == "pose") != (self.pose is not None):
            return f"pose: must be present exactly when kind is 'pose' (kind {self.kind!r})"
        return None


class GoalReply(Message, frozen=True, kw_only=True):
    """The supervisor's answer to a Goal query: the goal it adopted (pose and bearings ζ*), or why not."""

    max_size: ClassVar[int] = 1024

    accepted: bool
    reason: Text = ""
    pose: Pose3 | None = None
    zeta_goal: Vec3 | None = None


MESSAGE_TYPES: tuple[type[Message], ...] = (
    CameraFrame,
    Bearings,
    PoseEstimate,
    ControllerState,
    GaitCommand,
    DriverStatus,
    SimTruth,
    Health,
    Goal,
    GoalReply,
)
"""Every concrete message type, by tag."""

_BY_TAG: dict[str, type[Message]] = {t.__struct_config__.tag: t for t in MESSAGE_TYPES}  # type: ignore[misc]
_DECODERS: dict[type[Message], msgspec.msgpack.Decoder[Any]] = {t: msgspec.msgpack.Decoder(t) for t in MESSAGE_TYPES}
_ENCODER = msgspec.msgpack.Encoder()
MAX_MESSAGE_SIZE = max(t.max_size for t in MESSAGE_TYPES)

M = TypeVar("M", bound=Message)


class _Header(msgspec.Struct):
    """What is read first, ignoring all other fields: enough to route and to reject early."""

    type: str
    version: int


_HEADER_DECODER = msgspec.msgpack.Decoder(_Header)


def tag_of(message_type: type[Message]) -> str:
    """The ``type`` tag written for ``message_type`` (its class name)."""
    return str(message_type.__struct_config__.tag)


def message_type_for(tag: str) -> type[Message]:
    """The message class for a ``type`` tag. Raises MessageError(WRONG_TYPE) for an unknown tag."""
    try:
        return _BY_TAG[tag]
    except KeyError:
        raise MessageError(Reject.WRONG_TYPE, f"unknown message type {tag[:64]!r}") from None


def _non_finite(value: Any, path: str) -> str | None:
    if isinstance(value, float):
        return None if math.isfinite(value) else path
    if isinstance(value, (tuple, list)):
        for i, item in enumerate(value):
            found = _non_finite(item, f"{path}[{i}]")
            if found:
                return found
    elif isinstance(value, dict):
        for key, item in value.items():
            found = _non_finite(item, f"{path}.{key}")
            if found:
                return found
    return None


def validate(message: Message) -> None:
    """Raise MessageError unless every float is finite and the type's cross-field :meth:`check` passes."""
    for name in message.__struct_fields__:
        value = getattr(message, name)
        if isinstance(value, (bytes, str, int)):
            continue
        found = _non_finite(value, name)
        if found:
            raise MessageError(Reject.NON_FINITE, f"{tag_of(type(message))}.{found} is not finite")
    problem = message.check()
    if problem:
        raise MessageError(Reject.INVALID, f"{tag_of(type(message))}.{problem}")


def _decode_error(error: msgspec.DecodeError, what: str) -> MessageError:
    text = str(error)
    if isinstance(error, msgspec.ValidationError):
        return MessageError(Reject.INVALID, f"{what}: {text}")
    if "truncated" in text:
        return MessageError(Reject.TRUNCATED, f"{what}: {text}")
    return MessageError(Reject.MALFORMED, f"{what}: {text}")


def peek_type(payload: bytes | bytearray | memoryview) -> type[Message]:
    """Read only the header; return the message class or raise MessageError (malformed/version/type)."""
    try:
        header = _HEADER_DECODER.decode(payload)
    except RecursionError:
        raise MessageError(Reject.MALFORMED, "header: nested too deeply") from None
    except msgspec.ValidationError as e:
        raise MessageError(Reject.MALFORMED, f"header: {e}") from None
    except msgspec.DecodeError as e:
        raise _decode_error(e, "header") from None
    if header.version != SCHEMA_VERSION:
        raise MessageError(Reject.WRONG_VERSION, f"schema version {header.version}, this build speaks {SCHEMA_VERSION}")
    return message_type_for(header.type)


def decode(payload: bytes | bytearray | memoryview, expected: type[M]) -> M:
    """Decode and validate one payload as ``expected``. Raises MessageError with the first reason found.

    Order: size (before parsing), header (malformed, truncated, version, type), fields, finiteness,
    cross-field checks.
    """
    if len(payload) > expected.max_size:
        raise MessageError(Reject.OVERSIZED, f"{len(payload)} bytes > {tag_of(expected)}.max_size {expected.max_size}")
    try:
        found = peek_type(payload)
        if found is not expected:
            raise MessageError(Reject.WRONG_TYPE, f"got {tag_of(found)}, expected {tag_of(expected)}")
        try:
            message = _DECODERS[expected].decode(payload)
        except msgspec.ValidationError as e:
            # A NaN fails range constraints too; report it as what it is.
            try:
                found_nan = _non_finite(msgspec.msgpack.decode(payload), "")
            except msgspec.DecodeError:
                found_nan = None  # the bytes after the first bad field are not even MessagePack
            if found_nan:
                raise MessageError(Reject.NON_FINITE, f"{tag_of(expected)}{found_nan} is not finite") from None
            raise _decode_error(e, tag_of(expected)) from None
        except msgspec.DecodeError as e:
            raise _decode_error(e, tag_of(expected)) from None
    except RecursionError:
        raise MessageError(Reject.MALFORMED, f"{tag_of(expected)}: nested too deeply") from None
    validate(message)
    return message  # type: ignore[no-any-return]


def decode_any(payload: bytes | bytearray | memoryview) -> Message:
    """Decode a payload of any known type (for tools and telemetry); same checks as :func:`decode`."""
    if len(payload) > MAX_MESSAGE_SIZE:
        raise MessageError(Reject.OVERSIZED, f"{len(payload)} bytes > largest max_size {MAX_MESSAGE_SIZE}")
    return decode(payload, peek_type(payload))


def encode(message: Message) -> bytes:
    """Encode after the same validation a receiver applies, so a bad message fails at its source."""
    data = _ENCODER.encode(message)
    decode(data, type(message))
    return data


def encode_into(message: Message, buffer: bytearray) -> int:
    """Like :func:`encode` but into ``buffer`` (resized as needed); returns the encoded length."""
    _ENCODER.encode_into(message, buffer)
    decode(memoryview(buffer), type(message))
    return len(buffer)


def to_jsonable(message: Message, *, max_bytes: int = 64) -> dict[str, Any]:
    """Builtins view of a message for logs and ``rhex-servo echo``; long bytes become ``{"bytes": n}``."""
    out: dict[str, Any] = {"type": tag_of(type(message))}
    for name in message.__struct_fields__:
        value = getattr(message, name)
        if isinstance(value, (bytes, bytearray, memoryview)):
            out[name] = value.hex() if len(value) <= max_bytes else {"bytes": len(value)}
        else:
            out[name] = msgspec.to_builtins(value)
    return out


class Receiver(Generic[M]):
    """Per-stream acceptance: decode, then reject stale, future, duplicated and out-of-order messages.

    Sequence numbers are tracked per (key, source); a message with a larger ``epoch_ns`` than the last
    accepted one from its source starts a new sequence (the source restarted). ``counts`` holds
    ``accepted`` and one entry per :class:`Reject` reason seen; ``last_rejection`` the latest error.

    ``max_age_s=None`` disables the age checks (for hosts whose monotonic clocks are not comparable).
    Not thread-safe: use one Receiver per consuming thread.
    """

    MAX_TRACKED_SOURCES = 64

    def __init__(
        self,
        message_type: type[M] | None,
        *,
        max_age_s: float | None,
        future_tolerance_s: float = 0.001,
        clock_ns: Any = time.monotonic_ns,
    ) -> None:
        if max_age_s is not None and not (math.isfinite(max_age_s) and max_age_s > 0):
            raise ValueError(f"max_age_s must be a finite number > 0 or None, got {max_age_s!r}")
        self.message_type = message_type
        self.max_age_ns = None if max_age_s is None else int(max_age_s * 1e9)
        self.future_tolerance_ns = int(future_tolerance_s * 1e9)
        self.clock_ns = clock_ns
        self.counts: Counter[str] = Counter()
        self.last_rejection: MessageError | None = None
        self._last: OrderedDict[tuple[str, str], tuple[int, int]] = OrderedDict()

    def accept(self, payload: bytes | bytearray | memoryview, *, key: str = "", now_ns: int | None = None) -> M:
        """Return the message or raise MessageError; counts either outcome."""
        try:
            message = self._accept(payload, key, self.clock_ns() if now_ns is None else now_ns)
        except MessageError as e:
            self.counts[e.reason.value] += 1
            self.last_rejection = e
            raise
        self.counts["accepted"] += 1
        return message

    def offer(self, payload: bytes | bytearray | memoryview, *, key: str = "", now_ns: int | None = None) -> M | None:
        """Like :meth:`accept` but returns None on rejection (the reason is counted and kept)."""
        try:
            return self.accept(payload, key=key, now_ns=now_ns)
        except MessageError:
            return None

    def _accept(self, payload: bytes | bytearray | memoryview, key: str, now_ns: int) -> M:
        if self.message_type is None:
            message: M = decode_any(payload)  # type: ignore[assignment]
        else:
            message = decode(payload, self.message_type)
        if self.max_age_ns is not None:
            age_ns = now_ns - message.stamp_ns
            if age_ns > self.max_age_ns:
                raise MessageError(
                    Reject.STALE,
                    f"{message.source} seq {message.seq}: age {age_ns / 1e9:.3f} s > {self.max_age_ns / 1e9:.3f} s",
                )
            if -age_ns > self.future_tolerance_ns:
                raise MessageError(
                    Reject.FUTURE, f"{message.source} seq {message.seq}: stamped {-age_ns / 1e9:.3f} s ahead"
                )
        track = (key, message.source)
        last = self._last.get(track)
        if last is not None:
            epoch, seq = last
            if message.epoch_ns < epoch:
                raise MessageError(
                    Reject.OUT_OF_ORDER, f"{message.source}: epoch {message.epoch_ns} older than {epoch}"
                )
            if message.epoch_ns == epoch:
                if message.seq == seq:
                    raise MessageError(Reject.DUPLICATE, f"{message.source} seq {message.seq} seen before")
                if message.seq < seq:
                    raise MessageError(Reject.OUT_OF_ORDER, f"{message.source} seq {message.seq} after seq {seq}")
        self._last[track] = (message.epoch_ns, message.seq)
        self._last.move_to_end(track)
        while len(self._last) > self.MAX_TRACKED_SOURCES:
            self._last.popitem(last=False)
        return message
