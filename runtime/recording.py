"""The flight recorder: rhex-servo messages in an MCAP file, readable by Foxglove and the ``mcap`` tools.

A recording is one MCAP file (https://mcap.dev, the rosbag2/Foxglove container). Every channel's topic is a
zenoh key (``rhex/<robot_id>/...``), its schema is the JSON Schema of the key's message type (schema
encoding ``jsonschema``, schema name = the type tag, e.g. ``PoseEstimate``) and its messages are JSON
(message encoding ``json``; bytes such as ``CameraFrame.data`` are base64 strings). The first message of the
file, on the channel ``rhex/provenance``, says what produced the recording: package version, git revision,
host, Python, start time, the sha256 of every file the processes loaded, their effective configuration,
the frames policy, and whether it is a replay. With ``foxglove=True`` the recorder also writes channels in
Foxglove's own schemas (``foxglove.CompressedImage``, ``foxglove.FrameTransform``, ``foxglove.SceneUpdate``,
topics ``/foxglove/...``; :mod:`runtime.foxglove`) so that Foxglove shows images and a 3D scene; they are
derived from the recorded messages and the reader keeps them apart. docs/recording.md describes the format.

* :class:`Recorder` writes a recording (a context manager; never overwrites a file unless ``force=True``).
* :func:`provenance` builds the caller's part of the provenance record; :func:`file_sha256` hashes a file.
* :func:`read_recording` opens one for reading: ``.provenance``, ``.messages()`` (decoded back into the
  msgspec types, in log-time order), ``.validate()``; :func:`is_replay` tells a replay from a live run.

Every problem with a file read (not MCAP, truncated, corrupt, no provenance, another schema version) is a
:class:`RecordingError` whose message is one line naming the problem and the file.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import os
import platform
import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO, Literal, NamedTuple

import msgspec
from mcap.reader import McapReader, make_reader
from mcap.writer import CompressionType, Writer

from runtime import foxglove as fg
from runtime.messages import (
    MESSAGE_TYPES,
    SCHEMA_VERSION,
    CameraFrame,
    Message,
    MessageError,
    message_type_for,
    tag_of,
)
from runtime.messages import validate as validate_message

FORMAT = "rhex-servo-recording"
"""The provenance's ``format`` field: what marks an MCAP file as one of ours."""
FORMAT_VERSION = 2
"""Version of the recording layout (channels, provenance fields). Bump it on an incompatible change.

2: may hold Foxglove-schema channels (``foxglove.*`` schemas on ``/foxglove/...`` topics), which a reader of 1
would take for unknown message types. 1: only rhex-servo channels; still read."""
READABLE_FORMAT_VERSIONS = (1, 2)
"""The layouts this build reads (1 is 2 without Foxglove channels)."""
PROVENANCE_KEY = "rhex/provenance"
"""Channel of the provenance record (outside every robot's ``rhex/<robot_id>/`` key space)."""
PROVENANCE_SCHEMA_NAME = "RecordingProvenance"
SUMMARY_METADATA = "rhex-servo/summary"
"""Name of the MCAP metadata record written on close: message counts and skipped frames per key."""
SUMMARY_FOXGLOVE = "foxglove_messages"
"""Field of the summary metadata: Foxglove messages written per topic (JSON object)."""
SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"
MAGIC = b"\x89MCAP0\r\n"
GIT_TIMEOUT_S = 2.0

_REPO_ROOT = Path(__file__).resolve().parents[1]
_RECORDER_FIELDS = (
    "format",
    "format_version",
    "schema_version",
    "frames_policy",
    "started_unix_ns",
    "started_monotonic_ns",
)


class RecordingError(Exception):
    """A recording that cannot be written or read as asked; the message is one line and names the file."""


class RecordingExistsError(RecordingError, FileExistsError):
    """The recorder's output file exists and ``force`` was not given."""


class FileDigest(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """A file as loaded by a process: where it was and what it contained (sha256 of its bytes)."""

    path: str
    sha256: str
    size_bytes: int


class Provenance(msgspec.Struct, frozen=True, kw_only=True):
    """The first message of every recording (channel ``rhex/provenance``). Unknown fields are kept.

    Fields the :class:`Recorder` sets: ``format``, ``format_version``, ``schema_version`` (the messages'
    :data:`~runtime.messages.SCHEMA_VERSION`), ``frames_policy``, ``started_unix_ns`` (wall clock) and
    ``started_monotonic_ns`` (``time.monotonic_ns()``, the clock of every message stamp and log time, so
    the pair converts log times to wall-clock time). The others come from :func:`provenance` and the caller.
    """

    format: Literal["rhex-servo-recording"]
    format_version: int
    schema_version: int
    frames_policy: str
    started_unix_ns: int
    started_monotonic_ns: int
    package_version: str | None
    git_revision: str | None
    """``git rev-parse HEAD`` of the checkout the code ran from; None when not run from a checkout."""
    git_dirty: bool | None
    """Tracked files differ from ``git_revision`` (untracked files do not count); None without a checkout."""
    hostname: str
    python_version: str
    platform: str = ""
    command: list[str] = []
    pid: int | None = None
    replayed: bool = False
    """True when the messages were re-published from another recording or log, not produced live."""
    replay_of: FileDigest | None = None
    files: dict[str, FileDigest] = {}
    """Every calibration, colour table, landmark and config file the processes loaded, by role."""
    configs: dict[str, Any] = {}
    """Each process's effective configuration, by process name."""


class RecordedMessage(NamedTuple):
    """One message read back: its key, the decoded message, its publication stamp and its log time (ns)."""

    key: str
    message: Message
    publish_time_ns: int
    log_time_ns: int


# --- schemas -----------------------------------------------------------------------------------------------


def json_schema(struct_type: type[msgspec.Struct]) -> dict[str, Any]:
    """The JSON Schema of a msgspec Struct with the type itself at the root (``"type": "object"``).

    msgspec puts the type under ``$defs`` behind a root ``$ref``; Foxglove wants an object schema at the root,
    so the definition is lifted there. Other definitions stay under ``$defs`` (their ``$ref``s still resolve).
    """
    raw = msgspec.json.schema(struct_type)
    defs = dict(raw.get("$defs", {}))
    ref = raw.get("$ref", "")
    name = ref.rsplit("/", 1)[-1]
    if not ref.startswith("#/$defs/") or name not in defs:
        return {"$schema": "https://json-schema.org/draft/2020-12/schema", **raw}
    root = defs.pop(name)
    schema: dict[str, Any] = {"$schema": "https://json-schema.org/draft/2020-12/schema", **root}
    if defs:
        schema["$defs"] = defs
    return schema


def schema_bytes(struct_type: type[msgspec.Struct]) -> bytes:
    """The schema data written to the MCAP Schema record for ``struct_type`` (UTF-8 JSON)."""
    return msgspec.json.encode(json_schema(struct_type))


_JSON_DECODERS: dict[type[Message], msgspec.json.Decoder[Any]] = {t: msgspec.json.Decoder(t) for t in MESSAGE_TYPES}
_SCHEMAS: dict[str, Any] = {tag_of(t): msgspec.json.decode(schema_bytes(t)) for t in MESSAGE_TYPES}  # as read back
_PROVENANCE_DECODER = msgspec.json.Decoder(Provenance)
_JSON_ENCODER = msgspec.json.Encoder()


# --- provenance -------------------------------------------------------------------------------------------


def file_sha256(path: str | os.PathLike[str]) -> str:
    """Hex sha256 of a file's bytes (read in blocks). Raises OSError if it cannot be read."""
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def file_digest(path: str | os.PathLike[str]) -> FileDigest:
    """Path (absolute), sha256 and size of a file, as the provenance lists it."""
    resolved = Path(path).resolve()
    with open(resolved, "rb") as f:
        digest = hashlib.file_digest(f, "sha256").hexdigest()
        size = f.tell()
    return FileDigest(path=str(resolved), sha256=digest, size_bytes=size)


def _git(root: Path, *args: str) -> str | None:
    env = {**os.environ, "GIT_OPTIONAL_LOCKS": "0", "LC_ALL": "C"}
    try:
        done = subprocess.run(
            ["git", "--no-optional-locks", "-C", str(root), *args],
            capture_output=True,
            text=True,
            timeout=GIT_TIMEOUT_S,
            check=False,
            env=env,
            stdin=subprocess.DEVNULL,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout if done.returncode == 0 else None


def git_state(root: str | os.PathLike[str] = _REPO_ROOT) -> tuple[str | None, bool | None]:
    """(revision, dirty) of the git checkout whose top level is ``root``, or (None, None).

    (None, None) when git is missing, times out (:data:`GIT_TIMEOUT_S` per command), or ``root`` is not the
    top of a work tree — e.g. the package installed under a venv that itself sits inside some checkout. Only
    read-only commands run, with optional locks off, so a recorder never contends for the index lock.
    """
    top = Path(root).resolve()
    out = _git(top, "rev-parse", "--show-toplevel", "HEAD")
    if out is None:
        return None, None
    lines = out.split()
    if len(lines) != 2 or Path(lines[0]).resolve() != top:
        return None, None
    status = _git(top, "status", "--porcelain", "--untracked-files=no")
    return lines[1], (None if status is None else bool(status.strip()))


def _package_version() -> str | None:
    try:
        return importlib.metadata.version("rhex-servo")
    except importlib.metadata.PackageNotFoundError:
        return None


def _builtins(value: Any, what: str) -> Any:
    def hook(obj: Any) -> Any:
        if isinstance(obj, os.PathLike):
            return os.fspath(obj)
        raise TypeError(f"{what}: {type(obj).__name__} is not JSON-serialisable")

    return msgspec.to_builtins(value, enc_hook=hook)


def provenance(
    files: Mapping[str, str | os.PathLike[str]] | None = None,
    configs: Mapping[str, Any] | None = None,
    *,
    replayed: bool = False,
    replay_of: str | os.PathLike[str] | None = None,
) -> dict[str, Any]:
    """The caller's part of a recording's provenance, to pass to :class:`Recorder` (possibly with more keys).

    ``files``: role → path of each file a process loaded (``"camera.calibration"``, ``"vision.colours"``,
    ``"config"``...); each is hashed now, so call this right after loading them. ``configs``: process name →
    effective configuration (a dict, msgspec Struct or dataclass; paths become strings). ``replayed``: the
    messages are re-published, not live; ``replay_of``: the recording or log they come from (hashed too).
    Also records the package version, git revision and dirty flag (:func:`git_state`), host name, Python
    version, platform, command line and process id. Raises OSError if a file cannot be read.
    """
    revision, dirty = git_state()
    return {
        "package_version": _package_version(),
        "git_revision": revision,
        "git_dirty": dirty,
        "hostname": socket.gethostname(),
        "python_version": platform.python_version(),
        "platform": platform.platform(),
        "command": list(sys.argv),
        "pid": os.getpid(),
        "replayed": bool(replayed or replay_of is not None),
        "replay_of": None if replay_of is None else msgspec.to_builtins(file_digest(replay_of)),
        "files": {role: msgspec.to_builtins(file_digest(p)) for role, p in (files or {}).items()},
        "configs": {name: _builtins(c, f"configs[{name!r}]") for name, c in (configs or {}).items()},
    }


# --- writing ----------------------------------------------------------------------------------------------

FramesPolicy = str
"""``"all"`` (= ``"every:1"``), ``"every:K"`` (the first frame of each key, then every K-th) or ``"none"``."""


def parse_frames_policy(policy: FramesPolicy) -> int:
    """The K of a frames policy: record frame n of a key when n % K == 0; 0 means record no frame."""
    if policy == "all":
        return 1
    if policy == "none":
        return 0
    prefix, _, number = policy.partition(":")
    if prefix == "every" and number.isdigit() and int(number) >= 1:
        return int(number)
    raise ValueError(f"frames policy must be 'all', 'none' or 'every:K' with K >= 1, got {policy!r}")


_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


class Recorder:
    """Writes messages to a new MCAP recording; the provenance record is written first, on opening.

    ``provenance``: the dict from :func:`provenance` plus anything else JSON-serialisable the caller wants
    kept (the Recorder adds the fields listed in :class:`Provenance`; passing one of those is an error).
    ``frames_policy``: which :class:`~runtime.messages.CameraFrame` messages to keep, per key
    (:func:`parse_frames_policy`); skipped frames are counted in :attr:`frames_skipped` and in the summary.
    The file is created exclusively: an existing file raises :class:`RecordingExistsError` unless ``force``.

    ``foxglove``: also write Foxglove-schema channels derived from what is recorded (the kept frames as JPEG
    images, the valid pose estimates and the true poses as transforms, the trajectories; see
    :class:`runtime.foxglove.FoxgloveConverter`), counted in :attr:`foxglove_counts`, not in :attr:`counts`.
    ``foxglove_scene``: the beacons and goal to draw (:func:`runtime.foxglove.scene_for` of the run's
    configuration); needs ``foxglove``. Off by default here; the graph's telemetry and the twin turn it on.

    :meth:`record` is thread-safe. Messages are buffered per chunk (``chunk_size`` bytes, compressed with
    ``compression``) until the chunk is full, :meth:`flush` or :meth:`close`; a process killed without
    closing leaves a file without its footer, which :func:`read_recording` refuses (``mcap recover`` repairs it).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        provenance: Mapping[str, Any],
        frames_policy: FramesPolicy = "every:1",
        force: bool = False,
        chunk_size: int = 256 * 1024,
        compression: Literal["zstd", "lz4", "none"] = "zstd",
        foxglove: bool = False,
        foxglove_scene: fg.Scene | None = None,
    ) -> None:
        self.path = Path(path)
        self.frames_every = parse_frames_policy(frames_policy)
        self.frames_policy = frames_policy
        if foxglove_scene is not None and not foxglove:
            raise ValueError("foxglove_scene without foxglove=True: the scene would not be written")
        self._converter = fg.FoxgloveConverter(foxglove_scene) if foxglove else None
        self.foxglove = foxglove
        clash = [k for k in _RECORDER_FIELDS if k in provenance]
        if clash:
            raise ValueError(f"provenance: {', '.join(clash)} set by the Recorder, not the caller")
        started_unix_ns = time.time_ns()
        self.started_monotonic_ns = time.monotonic_ns()
        record = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "schema_version": SCHEMA_VERSION,
            "frames_policy": frames_policy,
            "started_unix_ns": started_unix_ns,
            "started_monotonic_ns": self.started_monotonic_ns,
            **_builtins(dict(provenance), "provenance"),
        }
        try:
            msgspec.convert(record, Provenance)
        except msgspec.ValidationError as e:
            raise ValueError(f"provenance: {e} (build it with runtime.recording.provenance())") from None
        provenance_data = msgspec.json.encode(record)
        try:
            self._file: BinaryIO = open(self.path, "wb" if force else "xb")  # closed in close()
        except FileExistsError:
            raise RecordingExistsError(f"{self.path}: exists; not overwritten (pass force=True)") from None
        self.provenance: dict[str, Any] = record
        self._lock = threading.Lock()
        self._closed = False
        self._channels: dict[tuple[str, type[Message]], int] = {}
        self._schemas: dict[type[Message], int] = {}
        self._frames_seen: Counter[str] = Counter()
        self.counts: Counter[str] = Counter()
        """Messages written per key (the provenance not included)."""
        self.frames_skipped: Counter[str] = Counter()
        """CameraFrame messages not written because of the frames policy, per key."""
        self.foxglove_counts: Counter[str] = Counter()
        """Foxglove-schema messages written per topic (``foxglove=True``)."""
        self._foxglove_lock = threading.Lock()  # the converter's state; taken before, never inside, self._lock
        self._foxglove_schemas: dict[str, int] = {}
        self._foxglove_channels: dict[str, int] = {}
        self._last_log_time = 0  # the latest log time written: where the final trajectory update goes
        try:
            self._writer = Writer(self._file, chunk_size=chunk_size, compression=_COMPRESSION[compression])
            self._writer.start(profile="", library=f"rhex-servo {_package_version() or '?'} (mcap python)")
            schema_id = self._writer.register_schema(PROVENANCE_SCHEMA_NAME, SCHEMA_ENCODING, schema_bytes(Provenance))
            channel_id = self._writer.register_channel(PROVENANCE_KEY, MESSAGE_ENCODING, schema_id)
            self._writer.add_message(
                channel_id,
                log_time=self.started_monotonic_ns,
                data=provenance_data,
                publish_time=self.started_monotonic_ns,
            )
        except BaseException:
            self._file.close()
            self.path.unlink(missing_ok=True)  # we created (or truncated) it: leave no half-written file
            raise

    def __enter__(self) -> Recorder:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def _channel(self, key: str, message_type: type[Message]) -> int:
        channel = self._channels.get((key, message_type))
        if channel is None:
            schema = self._schemas.get(message_type)
            if schema is None:
                schema = self._writer.register_schema(tag_of(message_type), SCHEMA_ENCODING, schema_bytes(message_type))
                self._schemas[message_type] = schema
            channel = self._writer.register_channel(key, MESSAGE_ENCODING, schema)
            self._channels[(key, message_type)] = channel
        return channel

    def record(self, key: str, message: Message, log_time_ns: int | None = None) -> bool:
        """Write ``message`` on the channel ``key``; returns False if the frames policy skipped it.

        ``publish_time`` is the message's ``stamp_ns``; ``log_time`` is ``log_time_ns`` (when the recorder got
        it, on ``time.monotonic_ns()``) or, if None, ``stamp_ns``. The MCAP ``sequence`` is ``seq`` mod 2³²
        (the field has 32 bits). The message is validated first (MessageError if it is invalid or has a
        non-finite float, which JSON cannot carry) so that everything written reads back. With ``foxglove``,
        the Foxglove messages derived from it are written at the same log time (a skipped frame gives none).
        """
        if not isinstance(message, Message) or type(message) not in _JSON_DECODERS:
            raise TypeError(f"record: not a runtime.messages message type: {type(message).__name__}")
        if not key or not isinstance(key, str):
            raise ValueError(f"record: key must be a non-empty string, got {key!r}")
        if key == PROVENANCE_KEY:
            raise ValueError(f"record: {PROVENANCE_KEY} is reserved for the provenance record")
        log_time = message.stamp_ns if log_time_ns is None else log_time_ns
        if not 0 <= log_time < 2**64:
            raise ValueError(f"record: log_time_ns must be in [0, 2**64), got {log_time}")
        validate_message(message)
        if isinstance(message, CameraFrame):
            with self._lock:
                self._check_open()
                n = self._frames_seen[key]
                self._frames_seen[key] = n + 1
                if self.frames_every == 0 or n % self.frames_every:
                    self.frames_skipped[key] += 1
                    return False
        data = _JSON_ENCODER.encode(message)  # outside the lock: a frame is ~1 MB of base64
        derived: list[tuple[fg.FoxgloveMessage, bytes]] = []
        if self._converter is not None:
            with self._foxglove_lock:  # JPEG encoding happens here, outside the writer's lock
                self._check_open()
                derived = [(f, _JSON_ENCODER.encode(f.document)) for f in self._converter.convert(message, log_time)]
        with self._lock:
            self._check_open()
            self._writer.add_message(
                self._channel(key, type(message)),
                log_time=log_time,
                data=data,
                publish_time=message.stamp_ns,
                sequence=message.seq % 2**32,
            )
            self.counts[key] += 1
            self._last_log_time = max(self._last_log_time, log_time)
            self._write_foxglove(derived, log_time)
        return True

    def _write_foxglove(self, derived: list[tuple[fg.FoxgloveMessage, bytes]], log_time: int) -> None:
        """Write Foxglove messages (under self._lock), registering their schema and channel on first use."""
        for message, data in derived:
            channel = self._foxglove_channels.get(message.topic)
            if channel is None:
                schema = self._foxglove_schemas.get(message.schema_name)
                if schema is None:
                    schema = self._writer.register_schema(
                        message.schema_name, SCHEMA_ENCODING, fg.schema_data(message.schema_name)
                    )
                    self._foxglove_schemas[message.schema_name] = schema
                channel = self._writer.register_channel(message.topic, MESSAGE_ENCODING, schema)
                self._foxglove_channels[message.topic] = channel
            self._writer.add_message(
                channel,
                log_time=log_time,
                data=data,
                publish_time=message.publish_time_ns,
                sequence=self.foxglove_counts[message.topic] % 2**32,
            )
            self.foxglove_counts[message.topic] += 1

    def _check_open(self) -> None:
        if self._closed:
            raise RecordingError(f"{self.path}: recorder is closed")

    def summary(self) -> dict[str, Any]:
        """Messages written and frames skipped per key so far (what :meth:`close` stores in the file)."""
        with self._lock:
            return self._summary()

    def _summary(self) -> dict[str, Any]:
        return {
            "messages": dict(self.counts),
            "frames_skipped": dict(self.frames_skipped),
            "frames_policy": self.frames_policy,
            SUMMARY_FOXGLOVE: dict(self.foxglove_counts),
        }

    def flush(self) -> None:
        """Finish the chunk in progress and flush it to the file (not fsync); smaller chunks, less lost."""
        with self._lock:
            if not self._closed:
                self._writer.flush()  # type: ignore[no-untyped-call]  # mcap leaves Writer.flush() unannotated

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Write the summary metadata, the MCAP summary section and footer, and close the file. Idempotent.

        With ``foxglove``, the last trajectory update comes first if points came after the one last written."""
        final: list[tuple[fg.FoxgloveMessage, bytes]] = []
        if self._converter is not None:
            with self._foxglove_lock:
                if not self._closed:
                    final = [(f, _JSON_ENCODER.encode(f.document)) for f in self._converter.finish()]
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                if final:
                    self._write_foxglove(final, self._last_log_time)
                summary = self._summary()
                self._writer.add_metadata(
                    SUMMARY_METADATA,
                    {
                        "messages": msgspec.json.encode(summary["messages"]).decode(),
                        "frames_skipped": msgspec.json.encode(summary["frames_skipped"]).decode(),
                        "frames_policy": self.frames_policy,
                        SUMMARY_FOXGLOVE: msgspec.json.encode(summary[SUMMARY_FOXGLOVE]).decode(),
                        "finished_unix_ns": str(time.time_ns()),
                        "finished_monotonic_ns": str(time.monotonic_ns()),
                    },
                )
                self._writer.finish()  # type: ignore[no-untyped-call]  # mcap leaves Writer.finish() unannotated
            finally:
                self._file.close()


# --- reading ----------------------------------------------------------------------------------------------


def _check_ends(path: Path) -> None:
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            head = f.read(len(MAGIC))
            if size >= 2 * len(MAGIC):
                f.seek(-len(MAGIC), os.SEEK_END)
                tail = f.read(len(MAGIC))
            else:
                tail = b""
    except FileNotFoundError:
        raise RecordingError(f"{path}: no such file") from None
    except OSError as e:
        raise RecordingError(f"{path}: cannot be read ({e.strerror or e})") from None
    if head != MAGIC:
        raise RecordingError(f"{path}: not an MCAP file (no MCAP magic at the start)")
    if tail != MAGIC:
        raise RecordingError(
            f"{path}: truncated MCAP file (no footer: the recorder was killed or is still writing; "
            "`mcap recover` can salvage the complete chunks)"
        )


def _one_line(error: BaseException) -> str:
    text = " ".join(str(error).split()) or type(error).__name__
    return f"{type(error).__name__}: {text}"[:200]


class Recording:
    """An MCAP recording opened by :func:`read_recording`: provenance checked, messages read on demand.

    ``provenance``: the provenance record as a dict (all fields, also those the caller added).
    ``summary``: what the Recorder stored on close (``messages`` and ``frames_skipped`` per key), or None.
    ``channels``: key → type tags recorded on it (sorted). ``foxglove_channels``: topic → schema name of the
    Foxglove-schema channels (``foxglove.*`` schemas), which :meth:`messages` and :meth:`counts` leave out.
    Each method opens the file anew (nothing is held open).
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        _check_ends(path)
        try:
            with open(path, "rb") as f:
                reader = make_reader(f, validate_crcs=True)
                self.library: str = reader.get_header().library
                mcap_summary = reader.get_summary()
                if mcap_summary is None:
                    raise RecordingError(f"{path}: MCAP without a summary section (not written by rhex-servo)")
                self._schemas = {s.id: s for s in mcap_summary.schemas.values()}
                self._channel_records = dict(mcap_summary.channels)
                stats = mcap_summary.statistics
                self._stat_counts: dict[int, int] | None = None if stats is None else dict(stats.channel_message_counts)
                self.summary: dict[str, Any] | None = self._read_summary(reader)
                self.provenance: dict[str, Any] = self._read_provenance(reader)
        except RecordingError:
            raise
        except Exception as e:  # the mcap library fails in many ways on a corrupt file: all are one error here
            raise RecordingError(f"{path}: corrupt MCAP file ({_one_line(e)})") from None
        self.channels: dict[str, list[str]] = {}
        self.foxglove_channels: dict[str, str] = {}
        self._foxglove_ids: set[int] = set()
        for channel in self._channel_records.values():
            if channel.topic == PROVENANCE_KEY:
                continue
            schema = self._schemas.get(channel.schema_id)
            if schema is not None and schema.name.startswith(fg.SCHEMA_PREFIX):
                self.foxglove_channels[channel.topic] = schema.name
                self._foxglove_ids.add(channel.id)
                continue
            self.channels.setdefault(channel.topic, []).append(schema.name if schema else "")
        for names in self.channels.values():
            names.sort()

    def _read_provenance(self, reader: McapReader) -> dict[str, Any]:
        channels = [c for c in self._channel_records.values() if c.topic == PROVENANCE_KEY]
        if not channels:
            raise RecordingError(f"{self.path}: MCAP without a {PROVENANCE_KEY} channel (not a rhex-servo recording)")
        records = [(s, c, m) for s, c, m in reader.iter_messages(topics=[PROVENANCE_KEY], log_time_order=False)]
        if len(records) != 1:
            raise RecordingError(f"{self.path}: {len(records)} provenance messages, expected exactly 1")
        schema, channel, message = records[0]
        if schema is None or schema.name != PROVENANCE_SCHEMA_NAME or channel.message_encoding != MESSAGE_ENCODING:
            raise RecordingError(f"{self.path}: {PROVENANCE_KEY} is not a {PROVENANCE_SCHEMA_NAME} in JSON")
        first = next(iter(reader.iter_messages(log_time_order=False)))
        if first[1].topic != PROVENANCE_KEY:
            raise RecordingError(f"{self.path}: the first message is on {first[1].topic!r}, not {PROVENANCE_KEY}")
        try:
            raw = msgspec.json.decode(message.data)
        except msgspec.DecodeError as e:
            raise RecordingError(f"{self.path}: provenance is not JSON ({e})") from None
        if not isinstance(raw, dict) or raw.get("format") != FORMAT:
            raise RecordingError(f"{self.path}: provenance without format {FORMAT!r} (not a rhex-servo recording)")
        if raw.get("format_version") not in READABLE_FORMAT_VERSIONS:
            raise RecordingError(
                f"{self.path}: recording format version {raw.get('format_version')!r}, "
                f"this build reads {' and '.join(map(str, READABLE_FORMAT_VERSIONS))}"
            )
        if raw.get("schema_version") != SCHEMA_VERSION:
            raise RecordingError(
                f"{self.path}: recorded with message schema version {raw.get('schema_version')!r}, "
                f"this build reads {SCHEMA_VERSION}"
            )
        try:
            _PROVENANCE_DECODER.decode(message.data)
        except msgspec.ValidationError as e:
            raise RecordingError(f"{self.path}: invalid provenance ({e})") from None
        return raw

    def _read_summary(self, reader: McapReader) -> dict[str, Any] | None:
        for metadata in reader.iter_metadata():
            if metadata.name == SUMMARY_METADATA:
                out: dict[str, Any] = dict(metadata.metadata)
                for field in ("messages", "frames_skipped", SUMMARY_FOXGLOVE):
                    if field in out:
                        out[field] = msgspec.json.decode(out[field])
                return out
        return None

    @property
    def replayed(self) -> bool:
        """True when the provenance marks the recording as a replay."""
        return bool(self.provenance.get("replayed"))

    def counts(self) -> dict[str, int]:
        """Messages per key according to the file's statistics record (neither the provenance nor Foxglove's)."""
        return self._stat_counts_by_topic(foxglove_channels=False)

    def foxglove_counts(self) -> dict[str, int]:
        """Foxglove-schema messages per topic according to the file's statistics record."""
        return self._stat_counts_by_topic(foxglove_channels=True)

    def _stat_counts_by_topic(self, *, foxglove_channels: bool) -> dict[str, int]:
        out: Counter[str] = Counter()
        for channel_id, n in (self._stat_counts or {}).items():
            channel = self._channel_records.get(channel_id)
            if channel is None or channel.topic == PROVENANCE_KEY:
                continue
            if (channel_id in self._foxglove_ids) == foxglove_channels:
                out[channel.topic] += n
        return dict(out)

    def _iter_raw(
        self, keys: Iterable[str] | None, *, foxglove_channels: bool = False
    ) -> Iterator[tuple[Any, Any, Any]]:
        topics = None if keys is None else [k for k in keys if k != PROVENANCE_KEY]
        try:
            with open(self.path, "rb") as f:
                reader = make_reader(f, validate_crcs=True)
                for schema, channel, message in reader.iter_messages(topics=topics, log_time_order=True):
                    if channel.topic != PROVENANCE_KEY and (channel.id in self._foxglove_ids) == foxglove_channels:
                        yield schema, channel, message
        except RecordingError:
            raise
        except OSError as e:
            raise RecordingError(f"{self.path}: cannot be read ({e.strerror or e})") from None
        except Exception as e:  # see __init__
            raise RecordingError(f"{self.path}: corrupt MCAP file ({_one_line(e)})") from None

    def _type_of(self, schema: Any, channel: Any) -> type[Message]:
        if schema is None or schema.encoding != SCHEMA_ENCODING or channel.message_encoding != MESSAGE_ENCODING:
            raise RecordingError(f"{self.path}: channel {channel.topic!r} is not jsonschema/json")
        try:
            return message_type_for(schema.name)
        except MessageError:
            raise RecordingError(f"{self.path}: channel {channel.topic!r} has unknown schema {schema.name!r}") from None

    def _decode(self, message_type: type[Message], channel: Any, record: Any) -> Message:
        try:
            message: Message = _JSON_DECODERS[message_type].decode(record.data)
            validate_message(message)
        except (msgspec.DecodeError, MessageError) as e:
            raise RecordingError(
                f"{self.path}: message on {channel.topic!r} at log time {record.log_time} does not match "
                f"schema {tag_of(message_type)}: {' '.join(str(e).split())[:200]}"
            ) from None
        return message

    def messages(self, keys: Iterable[str] | None = None) -> Iterator[RecordedMessage]:
        """Every message (or those of ``keys``) in log-time order, decoded into its msgspec type.

        The type is the channel's schema name (the type tag); decoding applies the type's constraints and
        :func:`runtime.messages.validate`, so a message that does not match raises RecordingError. Foxglove-schema
        channels are not among them (:meth:`foxglove_messages`).
        """
        types: dict[int, type[Message]] = {}
        for schema, channel, record in self._iter_raw(keys):
            message_type = types.get(channel.id)
            if message_type is None:
                message_type = types[channel.id] = self._type_of(schema, channel)
            yield RecordedMessage(
                channel.topic, self._decode(message_type, channel, record), record.publish_time, record.log_time
            )

    def foxglove_messages(self, topics: Iterable[str] | None = None) -> Iterator[tuple[str, str, Any, int]]:
        """(topic, schema name, decoded JSON document, log time) of every Foxglove-schema message (or those of
        ``topics``), in log-time order."""
        for schema, channel, record in self._iter_raw(topics, foxglove_channels=True):
            try:
                document = msgspec.json.decode(record.data)
            except msgspec.DecodeError as e:
                raise RecordingError(
                    f"{self.path}: message on {channel.topic!r} at log time {record.log_time} is not JSON ({e})"
                ) from None
            yield channel.topic, schema.name, document, record.log_time

    def validate_foxglove(self) -> dict[str, int]:
        """Check every Foxglove-schema message against its channel's schema; return the messages per topic.

        Each channel must be ``jsonschema``/``json`` and its schema valid JSON that
        :func:`runtime.foxglove.validate` can apply (the subset Foxglove's schemas use); each message must
        match it (types, ranges, enumerated values, base64 data). Raises RecordingError at the first problem.
        """
        schemas: dict[int, dict[str, Any]] = {}
        for channel_id in self._foxglove_ids:
            channel = self._channel_records[channel_id]
            schema = self._schemas[channel.schema_id]
            if schema.encoding != SCHEMA_ENCODING or channel.message_encoding != MESSAGE_ENCODING:
                raise RecordingError(f"{self.path}: channel {channel.topic!r} is not jsonschema/json")
            try:
                schemas[channel_id] = msgspec.json.decode(schema.data)
            except msgspec.DecodeError as e:
                raise RecordingError(f"{self.path}: schema {schema.name!r} is not JSON ({e})") from None
        counts: Counter[str] = Counter()
        for schema, channel, record in self._iter_raw(None, foxglove_channels=True):
            try:
                fg.validate(msgspec.json.decode(record.data), schemas[channel.id])
            except (msgspec.DecodeError, fg.FoxgloveSchemaError) as e:
                raise RecordingError(
                    f"{self.path}: message on {channel.topic!r} at log time {record.log_time} does not match "
                    f"schema {schema.name}: {' '.join(str(e).split())[:200]}"
                ) from None
            counts[channel.topic] += 1
        expected = self.foxglove_counts()
        if self._stat_counts is not None and dict(counts) != expected:
            raise RecordingError(f"{self.path}: read {dict(counts)} Foxglove messages, the statistics say {expected}")
        return dict(counts)

    def validate(self) -> dict[str, int]:
        """Check every message against its channel's schema; return the number of messages per key.

        Each channel's schema must be, byte for byte after parsing, the JSON Schema this build derives from
        the type it names (else the file was written by a build whose schema differs). Each message must
        decode into that type — msgspec enforces every constraint the JSON Schema states (types, ranges,
        patterns, lengths, required and unknown fields) — and pass :func:`runtime.messages.validate` (finite
        floats, cross-field checks that JSON Schema cannot state) with ``version`` = SCHEMA_VERSION. The
        counts must equal the file's statistics. The Foxglove-schema channels are checked too
        (:meth:`validate_foxglove`), but not counted here. Raises RecordingError at the first problem.
        """
        for channel in self._channel_records.values():
            if channel.topic == PROVENANCE_KEY or channel.id in self._foxglove_ids:
                continue
            schema = self._schemas.get(channel.schema_id)
            message_type = self._type_of(schema, channel)
            assert schema is not None  # _type_of raised RecordingError for a channel without a schema
            try:
                stored = msgspec.json.decode(schema.data)
            except msgspec.DecodeError as e:
                raise RecordingError(f"{self.path}: schema {schema.name!r} is not JSON ({e})") from None
            if stored != _SCHEMAS[tag_of(message_type)]:
                raise RecordingError(
                    f"{self.path}: schema {schema.name!r} on {channel.topic!r} differs from this build's "
                    f"(same schema version {SCHEMA_VERSION}: a schema changed without a version bump?)"
                )
        counts: Counter[str] = Counter()
        for key, message, _, log_time in self.messages():
            if message.version != SCHEMA_VERSION:
                raise RecordingError(
                    f"{self.path}: message on {key!r} at log time {log_time} has version {message.version}, "
                    f"expected {SCHEMA_VERSION}"
                )
            counts[key] += 1
        expected = self.counts()
        if self._stat_counts is not None and dict(counts) != expected:
            raise RecordingError(f"{self.path}: read {dict(counts)} messages per key, the statistics say {expected}")
        self.validate_foxglove()
        return dict(counts)


def read_recording(path: str | os.PathLike[str]) -> Recording:
    """Open a recording: checks it is a complete MCAP file with our provenance of this schema version.

    Raises RecordingError (one line, naming the file) for a missing, foreign, truncated or corrupt file, or a
    recording of another format or schema version.
    """
    return Recording(Path(path))


def is_replay(path: str | os.PathLike[str]) -> bool:
    """True when the recording at ``path`` is a replay (its provenance has ``replayed``); RecordingError if
    it is not a readable recording."""
    return read_recording(path).replayed
