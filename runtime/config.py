"""One validated TOML configuration for the whole robot, a section per process.

Layers, later ones winning: the embedded defaults (``runtime/defaults/robot.toml``, the single source of every
default value), then the file given with ``--config``, then each ``--set section.field=value``. The merged
table is converted to typed, frozen msgspec Structs; any problem raises :class:`ConfigError` whose message
names the layer the bad value came from, the field, what was expected and the value, e.g.::

    robot.toml: supervisor.beta: expected float > 0.0, got -1

Access is by attribute: ``cfg.supervisor.beta``, ``cfg.driver.can_channel``. Units are in the field names.
"""

from __future__ import annotations

import argparse
import difflib
import json
import math
import re
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec
from msgspec import Meta

DEFAULTS_PACKAGE = "runtime.defaults"
DEFAULTS_RESOURCE = "robot.toml"
DEFAULTS_LABEL = "defaults (runtime/defaults/robot.toml)"


class ConfigError(ValueError):
    """A configuration that cannot be used. The message names the source, the field and the bad value."""


# ---------------------------------------------------------------------------------------------------------
# field types (constraints are checked by msgspec; NaN fails every range constraint)

Positive = Annotated[float, Meta(gt=0)]
NonNegative = Annotated[float, Meta(ge=0)]
Seconds = Annotated[float, Meta(gt=0, le=3600)]
RateHz = Annotated[float, Meta(gt=0, le=10_000)]
OpenUnit = Annotated[float, Meta(gt=0, lt=1)]
Pixels = Annotated[int, Meta(ge=1, le=8192)]
Name = Annotated[str, Meta(pattern=r"^[A-Za-z0-9_-]{1,32}$")]
Endpoint = Annotated[str, Meta(pattern=r"^[a-z0-9-]+/\S+$")]
Pose3 = tuple[float, float, float]
ColorBGR = tuple[
    Annotated[int, Meta(ge=0, le=255)], Annotated[int, Meta(ge=0, le=255)], Annotated[int, Meta(ge=0, le=255)]
]


def _fail(field: str, expectation: str, value: Any, also: tuple[str, ...] = ()) -> None:
    """Raise the error format that :func:`_format_validation` turns into ``section.field: ..., got value``.

    ``also`` names the other fields the rule involves: the error is attributed to whichever layer set the
    most specific of them (the user who changed ``delta`` hears about the rule, even if it names ``gamma``).
    """
    related = f"|{','.join(also)}" if also else ""
    raise ValueError(f"{field}{related}: {expectation}, got {_show(value)}")


class _Section(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """Base of every section: immutable, unknown keys are errors (typos do not pass silently)."""


class RobotSection(_Section, frozen=True):
    id: Name
    """Key prefix ``rhex/<id>/…``."""


CertName = Annotated[str, Meta(pattern=r"^([A-Za-z0-9_-]{1,32})?$")]
"""A certificate common name (one key chunk), or empty for "the process name"."""


class TlsSection(_Section, frozen=True):
    """``[zenoh.tls]``: mutual TLS between every process and the router (docs/security.md).

    The files default to ``<cert_dir>/ca.pem``, ``<cert_dir>/<identity>.pem`` and ``<cert_dir>/<identity>.key``,
    where ``identity`` is the process name (``operator`` for the tools ``goal`` and ``echo``). Whether they can
    be read is checked when a session is opened (``runtime.security.check_files``), not here: a configuration
    is also loaded by tools that never present a certificate (``python -m runtime.security acl``).
    """

    enabled: bool
    cert_dir: str
    root_ca: str
    certificate: str
    private_key: str
    identity: CertName
    verify_name_on_connect: bool
    """Clients check the router's certificate names (SANs) against the host they connect to."""
    plain_endpoints: tuple[Endpoint, ...]
    """Endpoints exempt from the tls/ rule (e.g. a Unix socket for a local observer); none with [zenoh.acl]."""

    def __post_init__(self) -> None:
        for name in ("cert_dir", "root_ca", "certificate", "private_key"):
            value = getattr(self, name)
            if any(c in value for c in "\0\n\r"):
                _fail(name, "expected a file system path (no NUL or line break)", value)
        if self.enabled and not self.cert_dir and not (self.root_ca and self.certificate and self.private_key):
            _fail(
                "cert_dir",
                "expected the certificate directory (root_ca, certificate or private_key is empty)",
                self.cert_dir,
                ("enabled", "root_ca", "certificate", "private_key"),
            )

    def plain(self, endpoints: Iterable[str]) -> list[str]:
        """The endpoints that are neither ``tls/…`` nor exempt by ``plain_endpoints``."""
        return [e for e in endpoints if not e.startswith("tls/") and e not in self.plain_endpoints]


class AclSection(_Section, frozen=True):
    """``[zenoh.acl]``: the router's access-control list, default deny, one subject per certificate CN.

    The rules are derived at the router's start from ``[robot] id`` and ``runtime.keys.PROCESSES``
    (``runtime.security.access_control``); only ``operators`` is configurable.
    """

    enabled: bool
    operators: tuple[Name, ...]
    """Certificate CNs allowed to query ``control/goal`` (and to watch every key read-only)."""

    def __post_init__(self) -> None:
        from runtime.keys import PROCESSES  # runtime.keys does not import this module; keep config light

        overlap = sorted(set(self.operators) & set(PROCESSES))
        if overlap:
            _fail("operators", "expected certificate names of their own, not process names", overlap)
        if len(set(self.operators)) != len(self.operators):
            _fail("operators", "expected each name once", list(self.operators))


_TLS_ENDPOINTS = "with zenoh.tls enabled every endpoint must be tls/HOST:PORT (or in zenoh.tls.plain_endpoints)"


class ZenohSection(_Section, frozen=True):
    mode: Literal["client", "peer"]
    connect: tuple[Endpoint, ...]
    listen: tuple[Endpoint, ...]
    multicast_scouting: bool
    gossip_scouting: bool
    lease_s: Annotated[float, Meta(ge=0.1, le=600)]
    connect_timeout_s: Seconds
    retry_initial_s: Seconds
    retry_max_s: Seconds
    shared_memory: bool
    tls: TlsSection
    acl: AclSection
    extra: dict[str, Any]
    """Raw zenoh configuration, json5 path → value, inserted last (the escape hatch: anything the sections
    above do not cover; its entries win over theirs)."""

    def __post_init__(self) -> None:
        if self.retry_max_s < self.retry_initial_s:
            _fail(
                "retry_max_s",
                f"expected >= retry_initial_s = {self.retry_initial_s}",
                self.retry_max_s,
                ("retry_initial_s",),
            )
        if self.mode == "client" and not self.connect:
            _fail("connect", "a client needs at least one endpoint to connect to", list(self.connect), ("mode",))
        if self.acl.enabled and not self.tls.enabled:
            _fail(
                "acl.enabled",
                "the access-control list identifies processes by their certificates: expected zenoh.tls.enabled = true",
                True,
                ("tls.enabled",),
            )
        if self.acl.enabled and self.tls.plain_endpoints:
            _fail(
                "tls.plain_endpoints",
                "expected none with zenoh.acl enabled (a link without a certificate has no identity to grant)",
                list(self.tls.plain_endpoints),
                ("acl.enabled",),
            )
        if self.tls.enabled:
            for name in ("connect", "listen"):
                plain = self.tls.plain(getattr(self, name))
                if plain:
                    _fail(name, _TLS_ENDPOINTS, plain, ("tls.enabled", "tls.plain_endpoints"))


def _check_router_tls(zenoh: ZenohSection, router: RouterSection) -> None:
    """``[router]`` endpoints under ``[zenoh.tls]`` (a cross-section rule, called by RobotConfig)."""
    if zenoh.tls.enabled:
        for name in ("listen", "connect"):
            plain = zenoh.tls.plain(getattr(router, name))
            if plain:
                _fail(f"router.{name}", _TLS_ENDPOINTS, plain, ("zenoh.tls.enabled", "zenoh.tls.plain_endpoints"))


class RuntimeSection(_Section, frozen=True):
    health_period_s: Seconds
    stall_timeout_s: Seconds
    log_level: Literal["debug", "info", "warning", "error"]
    switch_interval_s: Annotated[float, Meta(ge=1e-5, le=0.1)]
    """``sys.setswitchinterval`` in every process (runtime.scheduling)."""
    realtime_priority: Annotated[int, Meta(ge=0, le=99)]
    """SCHED_FIFO priority of the processes in ``realtime_processes``; 0 leaves them at normal priority."""
    realtime_processes: tuple[Name, ...]
    cpu_dma_latency_us: Annotated[int, Meta(ge=-1, le=10_000_000)]
    """PM QoS CPU latency the router holds open on /dev/cpu_dma_latency; -1: none (runtime.scheduling)."""


class RouterSection(_Section, frozen=True):
    listen: tuple[Endpoint, ...]
    connect: tuple[Endpoint, ...]

    def __post_init__(self) -> None:
        if not self.listen:
            _fail("listen", "a router needs at least one endpoint to listen on", list(self.listen))


class CameraSection(_Section, frozen=True):
    width_px: Pixels
    height_px: Pixels
    fx_px: Positive
    fy_px: Positive
    cx_px: float
    cy_px: float
    distortion: tuple[float, float, float, float, float]
    mount_height_m: NonNegative
    mount_pitch_rad: Annotated[float, Meta(ge=-1.5, le=1.5)]
    mount_roll_rad: Annotated[float, Meta(ge=-1.5, le=1.5)]

    def __post_init__(self) -> None:
        if not 0 <= self.cx_px <= self.width_px:
            _fail("cx_px", f"expected 0 <= cx_px <= width_px = {self.width_px}", self.cx_px, ("width_px",))
        if not 0 <= self.cy_px <= self.height_px:
            _fail("cy_px", f"expected 0 <= cy_px <= height_px = {self.height_px}", self.cy_px, ("height_px",))

    @property
    def half_fov_rad(self) -> float:
        """Horizontal half field of view of the pinhole model, atan(max(cx, w − cx) / fx)."""
        return math.atan(max(self.cx_px, self.width_px - self.cx_px) / self.fx_px)


class LandmarkSection(_Section, frozen=True):
    rho1_m: Positive
    rho2_m: Positive
    alpha_rad: Annotated[float, Meta(gt=0, lt=math.pi)]
    beacon_height_m: NonNegative
    beacon_radius_m: Positive
    beacon_colors_bgr: tuple[ColorBGR, ColorBGR, ColorBGR]


class CaptureSection(_Section, frozen=True):
    source: Literal["v4l2", "replay", "iidc", "sim"]  # drivers.camera_sources.SOURCES
    device: str
    replay_path: str
    rate_hz: RateHz
    loop_replay: bool

    def __post_init__(self) -> None:
        if self.source == "replay" and not self.replay_path:
            _fail("replay_path", "source 'replay' needs a video file or image folder", self.replay_path, ("source",))


class VisionSection(_Section, frozen=True):
    """The vision process; the thresholds are vision.pipeline.PipelineConfig's fields, with its names."""

    max_frame_age_s: Seconds
    camera_calibration_path: str
    color_table_path: str
    min_area_px: NonNegative
    ambiguity_ratio: NonNegative
    merge_fraction: NonNegative
    edge_margin_px: Annotated[int, Meta(ge=0, le=64)]
    dark_luma: Annotated[float, Meta(ge=0, le=255)]
    max_roll_rad: Annotated[float, Meta(ge=0, le=1.6)]
    collinear_tol: NonNegative
    min_relative_aspect: NonNegative
    downsample: Literal[1, 2]
    refine: bool
    roll_formula: Literal["exact", "paper"]
    pitch_compensation: bool


class PoseSection(_Section, frozen=True):
    max_bearings_age_s: Seconds


class SupervisorSection(_Section, frozen=True):
    rate_hz: RateHz
    goal: Pose3
    max_pose_age_s: Seconds
    beta: Positive
    phi_target: OpenUnit
    gamma: OpenUnit
    delta: Annotated[float, Meta(gt=0, le=1)]
    epsilon: OpenUnit
    sigma: Literal["sigma1", "sigma2", "sigma3"]
    sigma_order: Annotated[int, Meta(ge=1, le=8)]
    controller: Literal["paper", "shortest"]
    plan_margin_rad: Annotated[float, Meta(ge=0, le=0.3)]
    plan_resolution_m: Annotated[float, Meta(ge=0.01, le=0.2)]
    nav_k: Annotated[int, Meta(ge=1, le=8)]
    nav_kappa: Positive
    d_max_m: Positive
    fov_margin_rad: NonNegative
    f1_timeout_s: Seconds
    emergency_turn_radps: Positive
    emergency_after_s: Seconds
    edge_slow_rad: NonNegative
    edge_turn_radps: Positive
    edge_guard_rad: NonNegative
    actuation_lag_s: Annotated[float, Meta(ge=0, le=1)]
    settle_dwell_s: Annotated[float, Meta(ge=0, le=10)]
    pose_filter_gain: Annotated[float, Meta(gt=0, le=1)]
    sweep_turn_radps: Positive
    search_max_turn_rad: Annotated[float, Meta(gt=0, le=50)]
    search_margin_rad: Annotated[float, Meta(ge=0, le=0.3)]
    recover_speed_mps: Positive
    recover_turn_radps: Positive
    recover_max_distance_m: Positive
    recover_timeout_s: Seconds
    sidestep_trigger_rad: Annotated[float, Meta(gt=0, le=1.5)]
    sidestep_max_m: Annotated[float, Meta(gt=0, le=5)]
    sidestep_max_uses: Annotated[int, Meta(ge=0, le=10)]
    fine_radius_m: Annotated[float, Meta(ge=0, le=0.5)]
    fine_position_tol_m: Annotated[float, Meta(gt=0, le=0.1)]
    fine_heading_tol_rad: Annotated[float, Meta(gt=0, le=0.2)]
    fine_max_tilt_rad: Annotated[float, Meta(gt=0, le=0.5)]
    fine_attempts: Annotated[int, Meta(ge=1, le=20)]

    def __post_init__(self) -> None:
        if not self.gamma < self.delta:
            _fail("gamma", f"expected gamma < delta = {self.delta} (§III-C)", self.gamma, ("delta",))


class GaitSection(_Section, frozen=True):
    speeds_mps: Annotated[tuple[NonNegative, ...], Meta(min_length=2, max_length=16)]
    max_turn_radps: Positive
    allow_reverse: bool

    def __post_init__(self) -> None:
        if self.speeds_mps[0] != 0.0:
            _fail("speeds_mps", "expected level 0 (the first entry) to be 0.0 = stand", list(self.speeds_mps))
        if any(b <= a for a, b in zip(self.speeds_mps, self.speeds_mps[1:], strict=False)):
            _fail("speeds_mps", "expected strictly increasing speeds", list(self.speeds_mps))


class DriverSection(_Section, frozen=True):
    can_interface: Annotated[str, Meta(min_length=1)]
    can_channel: Annotated[str, Meta(min_length=1)]
    can_port: Annotated[int, Meta(ge=0, le=65535)]
    can_bitrate: Annotated[int, Meta(ge=10_000, le=8_000_000)]
    dbc_path: str
    deadman_timeout_s: Seconds
    max_command_rate_hz: RateHz
    refresh_rate_hz: RateHz
    heartbeat_timeout_s: Seconds
    status_rate_hz: RateHz

    def __post_init__(self) -> None:
        if self.refresh_rate_hz > self.max_command_rate_hz:
            _fail(
                "refresh_rate_hz",
                f"expected <= max_command_rate_hz = {self.max_command_rate_hz}",
                self.refresh_rate_hz,
                ("max_command_rate_hz",),
            )


class SimRobotSection(_Section, frozen=True):
    start: Pose3
    physics_rate_hz: RateHz
    camera_rate_hz: RateHz
    truth_rate_hz: RateHz
    watchdog_timeout_s: Seconds
    slip_std: NonNegative
    pitch_amplitude_rad: NonNegative
    pitch_frequency_hz: NonNegative
    pixel_noise_std: NonNegative
    seed: Annotated[int, Meta(ge=0)]


class TelemetrySection(_Section, frozen=True):
    recording_path: str
    serve: bool
    entity_rate_hz: RateHz
    image_rate_hz: RateHz
    memory_limit_mb: Annotated[int, Meta(ge=16)]


class RobotConfig(_Section, frozen=True):
    """The whole robot. Cross-section rules are checked here (the deadman must outlast a command period)."""

    robot: RobotSection
    zenoh: ZenohSection
    runtime: RuntimeSection
    router: RouterSection
    camera: CameraSection
    landmark: LandmarkSection
    capture: CaptureSection
    vision: VisionSection
    pose: PoseSection
    supervisor: SupervisorSection
    gait: GaitSection
    driver: DriverSection
    sim_robot: SimRobotSection
    telemetry: TelemetrySection

    def __post_init__(self) -> None:
        _check_router_tls(self.zenoh, self.router)
        period = 1.0 / self.supervisor.rate_hz
        if self.driver.deadman_timeout_s <= 2 * period:
            _fail(
                "driver.deadman_timeout_s",
                f"expected > 2 command periods = 2/supervisor.rate_hz = {2 * period:.4g} s",
                self.driver.deadman_timeout_s,
                ("supervisor.rate_hz",),
            )
        refresh = 1.0 / self.driver.refresh_rate_hz
        if self.sim_robot.watchdog_timeout_s <= 2 * refresh:
            _fail(
                "sim_robot.watchdog_timeout_s",
                f"expected > 2 refresh periods = 2/driver.refresh_rate_hz = {2 * refresh:.4g} s",
                self.sim_robot.watchdog_timeout_s,
                ("driver.refresh_rate_hz",),
            )


# ---------------------------------------------------------------------------------------------------------
# loading and layering

Origins = dict[str, tuple[int, str]]  # dotted path -> (layer rank, label) of the layer that last set it


def _show(value: Any) -> str:
    """A value as the user would have written it in TOML."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_show(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {_show(v)}" for k, v in value.items()) + "}"
    return repr(value)


def _record(data: Mapping[str, Any], layer: tuple[int, str], origins: Origins, prefix: str = "") -> None:
    for k, v in data.items():
        path = f"{prefix}{k}"
        if isinstance(v, dict) and not prefix.startswith("zenoh.extra"):
            origins.setdefault(path, layer)
            _record(v, layer, origins, path + ".")
        else:
            origins[path] = layer


def _merge(base: dict[str, Any], top: Mapping[str, Any], label: str, prefix: str = "") -> None:
    for k, v in top.items():
        path = f"{prefix}{k}"
        if isinstance(v, dict) and isinstance(base.get(k), dict):
            _merge(base[k], v, label, path + ".")
        elif isinstance(base.get(k), dict) and not isinstance(v, dict):
            raise ConfigError(f"{label}: {path}: expected a table (section), got {_show(v)}")
        elif isinstance(v, dict) and k in base and not path.startswith("zenoh.extra."):
            raise ConfigError(f"{label}: {path}: expected a value, not a table, got {_show(v)}")
        else:
            base[k] = v


def _read_toml_text(text: str, label: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{label}: invalid TOML: {e}") from None


def read_defaults() -> dict[str, Any]:
    """The embedded default table (a fresh copy)."""
    text = resources.files(DEFAULTS_PACKAGE).joinpath(DEFAULTS_RESOURCE).read_text(encoding="utf-8")
    return _read_toml_text(text, DEFAULTS_LABEL)


def read_file(path: str | Path) -> dict[str, Any]:
    """One TOML file as a table; ConfigError naming the path if it cannot be read or parsed."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as e:
        raise ConfigError(f"{path}: cannot read configuration: {e.strerror or e}") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"{path}: not UTF-8 text: {e}") from None
    return _read_toml_text(text, str(path))


def parse_override(text: str) -> tuple[list[str], Any]:
    """``section.field=value`` → (["section", "field"], value); the value is TOML, else a string."""
    name, sep, raw = text.partition("=")
    parts = [p.strip() for p in name.strip().split(".")]
    if not sep or not all(parts):
        raise ConfigError(f"--set {text}: expected section.field=value")
    raw = raw.strip()
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return parts, value


def _override_table(parts: list[str], value: Any) -> dict[str, Any]:
    table: dict[str, Any] = {parts[-1]: value}
    for p in reversed(parts[:-1]):
        table = {p: table}
    return table


# ---------------------------------------------------------------------------------------------------------
# turning msgspec's errors into "source: field: expected ..., got value"

_AT = re.compile(r"^(?P<msg>.*?)(?: - at `\$(?P<path>[^`]*)`)?$", re.S)
_STEP = re.compile(r"\.([A-Za-z0-9_]+)|\[(\d+)\]")


def _steps(path: str) -> list[str | int]:
    return [m.group(1) if m.group(1) is not None else int(m.group(2)) for m in _STEP.finditer(path)]


def _dotted(steps: Iterable[str | int]) -> str:
    out = ""
    for s in steps:
        out += f"[{s}]" if isinstance(s, int) else (f".{s}" if out else s)
    return out


_MISSING = object()


def _value_at(data: Any, steps: Sequence[str | int]) -> Any:
    for s in steps:
        try:
            data = data[s]
        except (KeyError, IndexError, TypeError):
            return _MISSING
    return data


def _type_at(steps: Sequence[str | int]) -> msgspec.inspect.Type | None:
    t: Any = msgspec.inspect.type_info(RobotConfig)
    for s in steps:
        while isinstance(t, msgspec.inspect.UnionType):
            t = t.types[0]
        if isinstance(t, msgspec.inspect.StructType) and isinstance(s, str):
            t = next((f.type for f in t.fields if f.name == s), None)
        elif isinstance(t, (msgspec.inspect.ListType, msgspec.inspect.VarTupleType)) and isinstance(s, int):
            t = t.item_type
        elif isinstance(t, msgspec.inspect.TupleType) and isinstance(s, int) and s < len(t.item_types):
            t = t.item_types[s]
        else:
            return None
        if t is None:
            return None
    return t  # type: ignore[no-any-return]


def _layer(origins: Origins, steps: Sequence[str | int]) -> tuple[int, str]:
    names = [s for s in steps if isinstance(s, str)]
    for n in range(len(names), 0, -1):
        layer = origins.get(".".join(names[:n]))
        if layer:
            return layer
    return (0, DEFAULTS_LABEL)


def _origin(origins: Origins, steps: Sequence[str | int], *related: Sequence[str | int]) -> str:
    """Label of the most specific layer that set the field at ``steps`` or any ``related`` field."""
    return max((_layer(origins, s) for s in (steps, *related)), key=lambda layer: layer[0])[1]


def _format_validation(error: msgspec.ValidationError, merged: dict[str, Any], origins: Origins) -> ConfigError:
    m = _AT.match(str(error))
    assert m is not None
    msg, steps = m.group("msg"), _steps(m.group("path") or "")
    if unknown := re.match(r"Object contains unknown field `(.+)`", msg):
        steps.append(unknown.group(1))
        parent = _type_at(steps[:-1])
        valid = [f.name for f in parent.fields] if isinstance(parent, msgspec.inspect.StructType) else []
        close = difflib.get_close_matches(unknown.group(1), valid, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else f" (known: {', '.join(valid)})" if valid else ""
        return ConfigError(f"{_origin(origins, steps)}: {_dotted(steps)}: unknown field{hint}")
    if missing := re.match(r"Object missing required field `(.+)`", msg):
        steps.append(missing.group(1))
        return ConfigError(f"{_origin(origins, steps)}: {_dotted(steps)}: missing required field")
    if post := re.match(r"^([a-z_][a-z0-9_.]*)(?:\|([a-z0-9_.,]+))?: (.*)$", msg, re.S):  # from _fail
        base = list(steps)
        steps.extend(post.group(1).split("."))
        related = [[*base, *r.split(".")] for r in (post.group(2) or "").split(",") if r]
        return ConfigError(f"{_origin(origins, steps, *related)}: {_dotted(steps)}: {post.group(3)}")
    value = _value_at(merged, steps)
    shown = "nothing" if value is _MISSING else _show(value)
    if msg.startswith("Invalid enum value"):
        t = _type_at(steps)
        choices = ", ".join(_show(v) for v in sorted(t.values)) if isinstance(t, msgspec.inspect.LiteralType) else ""
        text = f"expected one of {choices}, got {shown}" if choices else f"{msg}"
    else:
        text = msg.replace("`", "")
        text = text[0].lower() + text[1:]
        text = re.sub(r", got .*$", "", text) + f", got {shown}"
    return ConfigError(f"{_origin(origins, steps)}: {_dotted(steps)}: {text}")


def _non_finite_path(value: Any, steps: list[str | int]) -> list[str | int] | None:
    if isinstance(value, float):
        return None if math.isfinite(value) else steps
    if isinstance(value, msgspec.Struct):
        items: Iterable[tuple[str | int, Any]] = ((f, getattr(value, f)) for f in value.__struct_fields__)
    elif isinstance(value, (list, tuple)):
        items = enumerate(value)
    else:
        return None
    for k, v in items:
        found = _non_finite_path(v, [*steps, k])
        if found is not None:
            return found
    return None


def build_config(merged: dict[str, Any], origins: Origins) -> RobotConfig:
    """Convert a merged table into a RobotConfig, or raise ConfigError naming source, field and value."""
    try:
        cfg = msgspec.convert(merged, RobotConfig)
    except msgspec.ValidationError as e:
        raise _format_validation(e, merged, origins) from None
    bad = _non_finite_path(cfg, [])
    if bad is not None:
        value = _value_at(merged, bad)
        raise ConfigError(f"{_origin(origins, bad)}: {_dotted(bad)}: expected a finite number, got {_show(value)}")
    return cfg


def load_config(path: str | Path | None = None, overrides: Sequence[str] = ()) -> RobotConfig:
    """Defaults ← ``path`` (if given) ← each override ``section.field=value``; validated."""
    merged = read_defaults()
    origins: Origins = {}
    _record(merged, (0, DEFAULTS_LABEL), origins)
    if path is not None:
        data = read_file(path)
        _merge(merged, data, str(path))
        _record(data, (1, str(path)), origins)
    for rank, text in enumerate(overrides, start=2):
        parts, value = parse_override(text)
        table = _override_table(parts, value)
        _merge(merged, table, f"--set {text}")
        _record(table, (rank, f"--set {text}"), origins)
    return build_config(merged, origins)


def default_config() -> RobotConfig:
    """The embedded defaults, validated."""
    return load_config()


def config_to_dict(cfg: RobotConfig) -> dict[str, Any]:
    """Plain builtins (tables, lists, numbers, strings) — for logs and recordings."""
    return msgspec.to_builtins(cfg)  # type: ignore[no-any-return]


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    """``--config FILE`` and repeatable ``--set section.field=value``."""
    parser.add_argument(
        "--config",
        metavar="FILE",
        default=None,
        help="robot TOML file (values override the embedded defaults)",
    )
    parser.add_argument(
        "--set",
        metavar="SECTION.FIELD=VALUE",
        action="append",
        default=[],
        dest="overrides",
        help="override one value (TOML syntax, strings may be bare); repeatable",
    )


def config_from_args(args: argparse.Namespace) -> RobotConfig:
    """Load the configuration named by :func:`add_config_arguments`'s options."""
    return load_config(getattr(args, "config", None), getattr(args, "overrides", ()) or ())
