"""One validated TOML configuration for the whole robot, a section per process — declared once, here.

Every knob is one annotated field of a section Struct below: its type, its range (msgspec ``Meta``
constraints), its default (the field's value) and its one-line doc (:func:`knob`); its unit is the suffix of
its name (``_m``, ``_s``, ``_hz``, … see ``UNIT_SUFFIXES``) or, for a name without one, ``knob(unit=...)``::

    beta: Annotated[Positive, knob("eq. 61-63 regulation gain")] = 2.0

Everything else comes from these declarations: the validation of every layer, the ``--set`` keys, the
defaults file ``runtime/defaults/robot.toml`` (``rhex-servo config defaults``) and the reference
``docs/config.md`` (``rhex-servo config docs``); tests/unit/test_config_schema.py checks that both committed
files are the generated ones.

Layers, later ones winning: the defaults, then the file given with ``--config``, then each
``--set section.field=value``. Each field of the merged table is checked against its declared type by
:func:`_problem` (no error text of msgspec is parsed), then converted; rules across fields are each section's
``__post_init__``, raising :class:`RuleError`. Any problem raises :class:`ConfigError` whose message
names the layer the bad value came from, the field, what was expected and the value; an unknown key is named
with its file and line and the nearest valid key::

    robot.toml: supervisor.beta: expected float > 0.0, got -1
    robot.toml:12: supervisor.bta: unknown field (did you mean 'beta'?)

Access is by attribute: ``cfg.supervisor.beta``, ``cfg.driver.can_channel``.
"""

from __future__ import annotations

import argparse
import difflib
import functools
import inspect
import json
import math
import operator
import re
import tomllib
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal, NamedTuple, TypeVar

import msgspec
from msgspec import Meta
from msgspec import inspect as mi

DEFAULTS_LABEL = "defaults (runtime/config.py)"
DEFAULTS_FILE = "runtime/defaults/robot.toml"
DOCS_FILE = "docs/config.md"


class ConfigError(ValueError):
    """A configuration that cannot be used. The message names the source, the field and the bad value."""


class RuleError(ValueError):
    """A rule across fields is broken (raised by a section's ``__post_init__``).

    ``field`` is the field the message is about and ``related`` the other fields the rule involves, both
    relative to the section raising it (``"tls.enabled"`` from ``[zenoh]``). The loader prefixes the section's
    path and blames whichever layer set the most specific of them: the user who changed ``delta`` hears about
    the rule, even if it names ``gamma``.
    """

    def __init__(self, field: str, expectation: str, value: Any, related: tuple[str, ...] = ()) -> None:
        super().__init__(f"{field}: {expectation}, got {_show(value)}")
        self.field = field
        self.expectation = expectation
        self.value = value
        self.related = related


def knob(doc: str, *, unit: str | None = None) -> Meta:
    """The doc of one knob, and its unit when its name has no unit suffix (see ``UNIT_SUFFIXES``)."""
    return Meta(description=doc, extra={"unit": unit} if unit else None)


# ---------------------------------------------------------------------------------------------------------
# field types (constraints are checked by _problem; non-finite numbers are refused everywhere)

Positive = Annotated[float, Meta(gt=0)]
NonNegative = Annotated[float, Meta(ge=0)]
Seconds = Annotated[float, Meta(gt=0, le=3600)]
RateHz = Annotated[float, Meta(gt=0, le=10_000)]
OpenUnit = Annotated[float, Meta(gt=0, lt=1)]
Pixels = Annotated[int, Meta(ge=1, le=8192)]
Name = Annotated[str, Meta(pattern=r"^[A-Za-z0-9_-]{1,32}$")]
Endpoint = Annotated[str, Meta(pattern=r"^[a-z0-9-]+/\S+$")]
NotEmpty = Annotated[str, Meta(min_length=1)]
Pose3 = tuple[float, float, float]
Byte = Annotated[int, Meta(ge=0, le=255)]
ColorBGR = tuple[Byte, Byte, Byte]
CertName = Annotated[str, Meta(pattern=r"^([A-Za-z0-9_-]{1,32})?$")]
"""A certificate common name (one key chunk), or empty for "the process name"."""


class _Section(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """Base of every section: immutable, unknown keys are errors (typos do not pass silently)."""


class RobotSection(_Section, frozen=True):
    """The robot's name."""

    id: Annotated[Name, knob("key prefix `rhex/<id>/…` of every key; the router's ACL is derived from it")] = "rhex1"


class TlsSection(_Section, frozen=True):
    """Mutual TLS between every process and the router (docs/security.md); off: plain tcp, as for `up --sim`.

    The files default to ``<cert_dir>/ca.pem``, ``<cert_dir>/<identity>.pem`` and ``<cert_dir>/<identity>.key``,
    where ``identity`` is the process name (``operator`` for the tools ``goal`` and ``echo``). Whether they can
    be read is checked when a session is opened (``runtime.security.check_files``), not here: a configuration
    is also loaded by tools that never present a certificate (``python -m runtime.security acl``). Rules: the
    paths hold no NUL or line break; enabled, ``cert_dir`` may be empty only if the three files are given.
    """

    enabled: Annotated[bool, knob(
        "on: every `connect`/`listen` endpoint of [zenoh] and [router] must be `tls/HOST:PORT`")] = False
    cert_dir: Annotated[str, knob(
        "holds `ca.pem`, `<identity>.pem`, `<identity>.key` (deploy/make-certs.sh)")] = "/etc/rhex-servo/certs"
    root_ca: Annotated[str, knob("the CA that signs the other side; empty: `<cert_dir>/ca.pem`")] = ""
    certificate: Annotated[str, knob("this side's certificate; empty: `<cert_dir>/<identity>.pem`")] = ""
    private_key: Annotated[str, knob("its private key; empty: `<cert_dir>/<identity>.key`")] = ""
    identity: Annotated[CertName, knob("certificate name; empty: the process name (`operator` for goal and echo)")] = ""
    verify_name_on_connect: Annotated[bool, knob(
        "clients check the router certificate's names (SANs) against the host they dial")] = True
    plain_endpoints: Annotated[tuple[Endpoint, ...], knob(
        "endpoints exempt from the `tls/` rule (e.g. a local Unix socket); none with [zenoh.acl]")] = ()

    def __post_init__(self) -> None:
        for name in ("cert_dir", "root_ca", "certificate", "private_key"):
            value = getattr(self, name)
            if any(c in value for c in "\0\n\r"):
                raise RuleError(name, "expected a file system path (no NUL or line break)", value)
        if self.enabled and not self.cert_dir and not (self.root_ca and self.certificate and self.private_key):
            raise RuleError(
                "cert_dir",
                "expected the certificate directory (root_ca, certificate or private_key is empty)",
                self.cert_dir,
                ("enabled", "root_ca", "certificate", "private_key"),
            )

    def plain(self, endpoints: Sequence[str]) -> list[str]:
        """The endpoints that are neither ``tls/…`` nor exempt by ``plain_endpoints``."""
        return [e for e in endpoints if not e.startswith("tls/") and e not in self.plain_endpoints]


class AclSection(_Section, frozen=True):
    """The router's access-control list: default deny, one subject per certificate name.

    The rules are derived at the router's start from ``[robot] id`` and ``runtime.keys.PROCESSES``
    (``runtime.security.access_control``); only ``operators`` is configurable. Rules: the operators are
    names of their own (no process names), each listed once; enabled, it needs ``[zenoh.tls]``.
    """

    enabled: Annotated[bool, knob("on: needs [zenoh.tls]; only the supervisor's certificate may drive")] = False
    operators: Annotated[tuple[Name, ...], knob(
        "certificate names allowed to query `control/goal` (and to read every key)")] = ("operator",)

    def __post_init__(self) -> None:
        from runtime.keys import PROCESSES  # runtime.keys does not import this module; keep config light

        overlap = sorted(set(self.operators) & set(PROCESSES))
        if overlap:
            raise RuleError("operators", "expected certificate names of their own, not process names", overlap)
        if len(set(self.operators)) != len(self.operators):
            raise RuleError("operators", "expected each name once", list(self.operators))


_TLS_ENDPOINTS = "with zenoh.tls enabled every endpoint must be tls/HOST:PORT (or in zenoh.tls.plain_endpoints)"


class ZenohSection(_Section, frozen=True):
    """How every process but the router joins the zenoh network.

    Rules: ``retry_max_s >= retry_initial_s``; a client connects somewhere; with ``[zenoh.tls]`` enabled every
    endpoint is ``tls/…`` (or exempt); ``[zenoh.acl]`` needs ``[zenoh.tls]`` and no plain endpoints.
    """

    mode: Annotated[Literal["client", "peer"], knob("how every process except the router joins")] = "client"
    connect: Annotated[tuple[Endpoint, ...], knob("the router (or peers) to connect to")] = ("tcp/127.0.0.1:7447",)
    listen: Annotated[tuple[Endpoint, ...], knob("endpoints to listen on (peer mode)")] = ()
    multicast_scouting: Annotated[bool, knob("look for peers by multicast (never unless asked for)")] = False
    gossip_scouting: Annotated[bool, knob("let the router tell peers about each other")] = True
    lease_s: Annotated[float, Meta(ge=0.1, le=600), knob(
        "link lease: a hung peer is declared dead after ~0.75-1 lease")] = 1.0
    connect_timeout_s: Annotated[Seconds, knob(
        "give up (exit code 3) if no router answers within this at start")] = 30.0
    retry_initial_s: Annotated[Seconds, knob("reconnect back-off after a router restart: first wait ...")] = 0.1
    retry_max_s: Annotated[Seconds, knob("... doubling up to this (>= retry_initial_s)")] = 1.0
    shared_memory: Annotated[bool, knob("zenoh shared memory between the processes of one host")] = True
    tls: TlsSection = msgspec.field(default_factory=TlsSection)
    acl: AclSection = msgspec.field(default_factory=AclSection)
    extra: Annotated[dict[str, Any], knob(
        'escape hatch: raw zenoh configuration, json5 path → value (e.g. `"transport/link/tls/close_link_on_expiration"'
        " = true`), inserted last: its entries win")] = msgspec.field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.retry_max_s < self.retry_initial_s:
            raise RuleError(
                "retry_max_s",
                f"expected >= retry_initial_s = {self.retry_initial_s}",
                self.retry_max_s,
                ("retry_initial_s",),
            )
        if self.mode == "client" and not self.connect:
            raise RuleError(
                "connect", "a client needs at least one endpoint to connect to", list(self.connect), ("mode",))
        if self.acl.enabled and not self.tls.enabled:
            raise RuleError(
                "acl.enabled",
                "the access-control list identifies processes by their certificates: expected zenoh.tls.enabled = true",
                True,
                ("tls.enabled",),
            )
        if self.acl.enabled and self.tls.plain_endpoints:
            raise RuleError(
                "tls.plain_endpoints",
                "expected none with zenoh.acl enabled (a link without a certificate has no identity to grant)",
                list(self.tls.plain_endpoints),
                ("acl.enabled",),
            )
        if self.tls.enabled:
            for name in ("connect", "listen"):
                plain = self.tls.plain(getattr(self, name))
                if plain:
                    raise RuleError(name, _TLS_ENDPOINTS, plain, ("tls.enabled", "tls.plain_endpoints"))


class RuntimeSection(_Section, frozen=True):
    """What every process does alike: Health, logs, scheduling (runtime.scheduling)."""

    health_period_s: Annotated[Seconds, knob("Health is published this often")] = 1.0
    stall_timeout_s: Annotated[Seconds, knob(
        "Health says `stalled` when the loop has not reported for this long")] = 2.0
    log_level: Annotated[Literal["debug", "info", "warning", "error"], knob("least severe level logged")] = "info"
    switch_interval_s: Annotated[float, Meta(ge=1e-5, le=0.1), knob(
        "GIL switch interval (`sys.setswitchinterval`) of every process; Python's 0.005 delays callbacks")] = 0.001
    realtime_priority: Annotated[int, Meta(ge=0, le=99), knob(
        "SCHED_FIFO priority of `realtime_processes` (needs CAP_SYS_NICE or LimitRTPRIO=); 0: normal priority")] = 0
    realtime_processes: Annotated[tuple[Name, ...], knob(
        "the control path: the processes `realtime_priority` applies to"
    )] = ("router", "capture", "vision", "pose", "supervisor", "driver")
    cpu_dma_latency_us: Annotated[int, Meta(ge=-1, le=10_000_000), knob(
        "PM QoS CPU latency the router holds on /dev/cpu_dma_latency for the stack (costs power); -1: none")] = -1


class RouterSection(_Section, frozen=True):
    """The zenoh router every other process connects to. Rule: it listens somewhere."""

    listen: Annotated[tuple[Endpoint, ...], knob(
        "onboard; a ground-station link adds e.g. `tls/0.0.0.0:7448`")] = ("tcp/127.0.0.1:7447",)
    connect: Annotated[tuple[Endpoint, ...], knob("other routers (a ground station), if any")] = ()

    def __post_init__(self) -> None:
        if not self.listen:
            raise RuleError("listen", "a router needs at least one endpoint to listen on", list(self.listen))


def _check_router_tls(zenoh: ZenohSection, router: RouterSection) -> None:
    """``[router]`` endpoints under ``[zenoh.tls]`` (a cross-section rule, called by RobotConfig)."""
    if zenoh.tls.enabled:
        for name in ("listen", "connect"):
            plain = zenoh.tls.plain(getattr(router, name))
            if plain:
                raise RuleError(
                    f"router.{name}", _TLS_ENDPOINTS, plain, ("zenoh.tls.enabled", "zenoh.tls.plain_endpoints"))


class CameraSection(_Section, frozen=True):
    """The camera: pinhole intrinsics, distortion, mount. Rule: the principal point lies in the image."""

    width_px: Annotated[Pixels, knob("image width")] = 640
    height_px: Annotated[Pixels, knob("image height")] = 480
    fx_px: Annotated[Positive, knob("focal length along x")] = 520.0
    fy_px: Annotated[Positive, knob("focal length along y")] = 520.0
    cx_px: Annotated[float, knob("principal point x, 0 <= cx_px <= width_px")] = 319.5
    cy_px: Annotated[float, knob("principal point y, 0 <= cy_px <= height_px")] = 239.5
    distortion: Annotated[tuple[float, float, float, float, float], knob(
        "OpenCV distortion coefficients k1, k2, p1, p2, k3")] = (0.0, 0.0, 0.0, 0.0, 0.0)
    mount_height_m: Annotated[NonNegative, knob("optical centre above the ground")] = 0.25
    mount_pitch_rad: Annotated[float, Meta(ge=-1.5, le=1.5), knob("camera pitch; positive tilts it up")] = 0.0
    mount_roll_rad: Annotated[float, Meta(ge=-1.5, le=1.5), knob("camera roll about its optical axis")] = 0.0

    def __post_init__(self) -> None:
        if not 0 <= self.cx_px <= self.width_px:
            raise RuleError(
                "cx_px", f"expected 0 <= cx_px <= width_px = {self.width_px}", self.cx_px, ("width_px",))
        if not 0 <= self.cy_px <= self.height_px:
            raise RuleError(
                "cy_px", f"expected 0 <= cy_px <= height_px = {self.height_px}", self.cy_px, ("height_px",))

    @property
    def half_fov_rad(self) -> float:
        """Horizontal half field of view of the pinhole model, atan(max(cx, w − cx) / fx)."""
        return math.atan(max(self.cx_px, self.width_px - self.cx_px) / self.fx_px)


class LandmarkSection(_Section, frozen=True):
    """The three beacons, eq. 1: b1 = rho1 R_alpha e2, b2 = 0, b3 = rho2 R_alpha^T e2."""

    rho1_m: Annotated[Positive, knob("distance from beacon 2 to beacon 1")] = 0.5
    rho2_m: Annotated[Positive, knob("distance from beacon 2 to beacon 3")] = 0.5
    alpha_rad: Annotated[float, Meta(gt=0, lt=math.pi), knob(
        "eq. 1's angle; pi/2: the linear landmark b1 = (-0.5, 0), b2 = (0, 0), b3 = (0.5, 0)")] = 1.5707963267948966
    beacon_height_m: Annotated[NonNegative, knob("centre of each beacon above the ground")] = 0.25
    beacon_radius_m: Annotated[Positive, knob("radius of each beacon")] = 0.04
    beacon_colors_bgr: Annotated[tuple[ColorBGR, ColorBGR, ColorBGR], knob(
        "colours (blue, green, red) of beacons 1, 2, 3: red, green, blue")] = ((0, 0, 255), (0, 200, 0), (255, 0, 0))


class CaptureSection(_Section, frozen=True):
    """The camera source → camera frames. Rule: source `replay` needs `replay_path`."""

    source: Annotated[Literal["v4l2", "replay", "iidc", "sim"], knob(  # drivers.camera_sources.SOURCES
        "where frames come from (`sim` renders the view from sim/truth)")] = "v4l2"
    device: Annotated[str, knob("v4l2 device, or the IIDC camera GUID (hex) for iidc")] = "/dev/video0"
    replay_path: Annotated[str, knob("video file or image folder for replay")] = ""
    rate_hz: Annotated[RateHz, knob("frame rate")] = 30.0
    loop_replay: Annotated[bool, knob("start a replay over at its end")] = False

    def __post_init__(self) -> None:
        if self.source == "replay" and not self.replay_path:
            raise RuleError(
                "replay_path", "source 'replay' needs a video file or image folder", self.replay_path, ("source",))


class VisionSection(_Section, frozen=True):
    """Camera frames → beacon bearings; the thresholds are vision.pipeline.PipelineConfig's, with its names."""

    max_frame_age_s: Annotated[Seconds, knob("frames older than this are not processed")] = 0.1
    camera_calibration_path: Annotated[str, knob(
        "OpenCV YAML from `rhex-servo calibrate`; empty: the [camera] section")] = ""
    color_table_path: Annotated[str, knob("`.npz` colour table; empty: built from [landmark] beacon_colors_bgr")] = ""
    min_area_px: Annotated[NonNegative, knob("smallest blob (area) that can be a beacon")] = 40.0
    ambiguity_ratio: Annotated[NonNegative, knob(
        "a second blob of a class with this fraction of the largest one's area makes the choice ambiguous")] = 0.4
    merge_fraction: Annotated[NonNegative, knob(
        "a second class this large (fraction) inside a chosen blob means merged")] = 0.08
    edge_margin_px: Annotated[int, Meta(ge=0, le=64), knob(
        "a blob whose bounding box comes this close to the border is at the image edge")] = 1
    dark_luma: Annotated[float, Meta(ge=0, le=255), knob(
        "mean luminance (0-255) below which a frame is too dark")] = 20.0
    max_roll_rad: Annotated[float, Meta(ge=0, le=1.6), knob(
        "steepest plausible beacon line (§IV-A.3 roll correction)")] = 0.5
    collinear_tol: Annotated[NonNegative, knob(
        "largest distance of a centroid from the fitted line, in heights of the smallest chosen blob")] = 0.25
    min_relative_aspect: Annotated[NonNegative, knob(
        "smallest area/height² of a chosen blob relative to the largest (0 disables)")] = 0.75
    downsample: Annotated[Literal[1, 2], knob("classify at full (1) or half (2) resolution")] = 2
    refine: Annotated[bool, knob("recompute the chosen centroids at full resolution")] = True
    roll_formula: Annotated[Literal["exact", "paper"], knob(
        "roll correction: exact, or paper (eq. 57 as printed)")] = "exact"
    pitch_compensation: Annotated[bool, knob("correct the bearings for the camera's pitch (vision.bearings)")] = False
    track_rois: Annotated[bool, knob(
        "search the beacons' regions of interest from the last frame (same bearings, faster; replay never tracks)"
    )] = True
    full_search_every: Annotated[int, Meta(ge=1, le=10_000), knob(
        "with track_rois: search the whole frame at least once in this many frames", unit="frames")] = 30


class PoseSection(_Section, frozen=True):
    """Beacon bearings → pose estimate."""

    max_bearings_age_s: Annotated[Seconds, knob("bearings older than this give an invalid pose")] = 0.1


class SupervisorSection(_Section, frozen=True):
    """The hybrid controller and the supervisory state machine: poses → gait commands. Rule: gamma < delta."""

    rate_hz: Annotated[RateHz, knob("control loop; also the gait command rate (the driver's deadman needs it)")] = 30.0
    goal: Annotated[Pose3, knob(
        "default goal pose (x, y, theta); `rhex-servo goal` changes it", unit="m, m, rad")] = (0.0, -1.6, 0.0)
    max_pose_age_s: Annotated[Seconds, knob("older (or invalid) poses make the supervisor hold (stop)")] = 0.15
    beta: Annotated[Positive, knob("eq. 61-63 regulation gain")] = 2.0
    phi_target: Annotated[OpenUnit, knob("target level set phi*")] = 0.9
    gamma: Annotated[OpenUnit, knob("§III-C switching threshold gamma (< delta)")] = 0.001
    delta: Annotated[float, Meta(gt=0, le=1), knob("§III-C switching threshold delta")] = 1.0
    epsilon: Annotated[OpenUnit, knob("goal neighbourhood phi < epsilon (with nav_kappa = 1000: ~1-2 cm)")] = 1e-5
    sigma: Annotated[Literal["sigma1", "sigma2", "sigma3"], knob("sigma heuristic of §III-F")] = "sigma3"
    sigma_order: Annotated[int, Meta(ge=1, le=8), knob("order k of the stable-manifold approximation (sigma3)")] = 2
    controller: Annotated[Literal["paper", "shortest"], knob(
        "shortest: follow the shortest visible path (docs/short_controller.md); paper: the hybrid controller of §IV"
    )] = "shortest"
    plan_margin_rad: Annotated[float, Meta(ge=0, le=0.3), knob(
        "shortest: plan inside Q shrunk by this (beacons this far inside the FOV limits)")] = 0.02
    plan_resolution_m: Annotated[float, Meta(ge=0.01, le=0.2), knob(
        "shortest: lattice spacing of the planner (about 2 s of CPU to plan a goal)")] = 0.04
    plan_zigzag_leg_m: Annotated[float, Meta(ge=0, le=2), knob(
        "shortest: also plan the zigzag near the shortest length (control.zigzag), legs up to this; 0: off")] = 0.3
    plan_build_latency_s: Annotated[float, Meta(ge=0, le=30), knob(
        "shortest: a goal's paths are used no sooner than this after the goal, the robot standing meanwhile "
        "(the twin's model of building them; the process builds them in a thread and logs the time)")] = 1.5
    track_build_timeout_s: Annotated[float, Meta(gt=0, le=120), knob(
        "shortest: stand at most this long for a goal's paths, then the paper's controller takes the goal")] = 10.0
    plan_whole_beacons: Annotated[bool, knob(
        "shortest: plan only where every beacon's whole height is in the image (near an outer beacon the vision "
        "refuses the frame: AT_IMAGE_EDGE)")] = True
    plan_vertical_margin_rad: Annotated[float, Meta(ge=0, le=0.3), knob(
        "shortest: ... with this much pitch to spare above and below")] = 0.05
    track_max_segments: Annotated[int, Meta(ge=1, le=1000), knob(
        "shortest: a planned path of more rotate/walk pieces than this is left to the paper's controller")] = 250
    track_view_margin_rad: Annotated[float, Meta(ge=0, le=0.3), knob(
        "shortest: walking, turn so the bearings 0.15 s ahead stay this far inside the FOV limits")] = 0.015
    track_rotate_radps: Annotated[Positive, knob(
        "shortest: rotate in place at most this fast (and at most [gait] max_turn_radps)")] = 0.6
    track_rotate_exit_rad: Annotated[float, Meta(ge=0.02, le=0.3), knob(
        "shortest: a rotation followed by a walk ends this close to the walk's heading (its steering does the rest)"
    )] = 0.05
    track_slow_every_walk: Annotated[bool, knob(
        "shortest: slow down before the end of every walk (false: of the path's last walk only)")] = False
    track_query_latency_s: Annotated[float, Meta(ge=0, le=2), knob(
        "shortest: a path query's answer is used no sooner than this after it was asked, the robot standing "
        "meanwhile (the twin's model of the planner's time; the process answers in a thread)")] = 0.3
    track_query_timeout_s: Annotated[float, Meta(gt=0, le=10), knob(
        "shortest: a path query unanswered this long is given up (the paper's controller walks on)")] = 2.0
    nav_k: Annotated[int, Meta(ge=1, le=8), knob("navigation function exponent k (§II-B)")] = 1
    nav_kappa: Annotated[Positive, knob(
        "kappa of phi = phibar / (kappa + phibar); 1000 puts the workspace around phi ~ 0.5")] = 1000.0
    d_max_m: Annotated[Positive, knob("largest distance to the landmark the navigation function allows")] = 4.0
    fov_margin_rad: Annotated[NonNegative, knob(
        "field-of-view limits used by the navigation function, inside the lens's")] = 0.05
    f1_timeout_s: Annotated[Seconds, knob("§IV-A.4: give f1 this long before switching back to f2")] = 20.0
    emergency_turn_radps: Annotated[Positive, knob(
        "§IV-A.3: rotate in place at this rate while the beacons are lost")] = 0.3
    emergency_after_s: Annotated[Seconds, knob("beacons lost for this long → emergency search")] = 0.5
    refusal_hold_s: Annotated[float, Meta(ge=0, le=2), knob(
        "a frame the vision refuses this soon after an accepted one: hold still, then resume (no emergency); 0: off"
    )] = 0.1
    edge_slow_rad: Annotated[NonNegative, knob(
        "a beacon this close to a field-of-view limit of phi → slowest gait ...")] = 0.04
    edge_turn_radps: Annotated[Positive, knob("... and at most this turn rate")] = 0.3
    edge_guard_rad: Annotated[NonNegative, knob("f2: a beacon this close → regulate phi down, back inside Q")] = 0.03
    actuation_lag_s: Annotated[float, Meta(ge=0, le=1), knob(
        "latency compensation: command → motion lag of the legs; 0 turns it off")] = 0.12
    settle_dwell_s: Annotated[float, Meta(ge=0, le=10), knob(
        "stand still this long, then DONE if the mean estimate is inside the tolerances")] = 0.5
    pose_filter_gain: Annotated[float, Meta(gt=0, le=1), knob(
        "control acts on q <- q_dead_reckoned + gain (q_measured - q_dead_reckoned); 1: off")] = 0.3
    sweep_turn_radps: Annotated[Positive, knob(
        "search: rotation rate when no beacon is seen (a full turn, then it reports)")] = 0.5
    search_max_turn_rad: Annotated[float, Meta(gt=0, le=50), knob(
        "search: give up after this much rotation in one episode (a full turn + 0.3)")] = 6.6
    search_margin_rad: Annotated[float, Meta(ge=0, le=0.3), knob(
        "search/recovery: done once the bearings are this far inside Q's limits")] = 0.03
    recover_speed_mps: Annotated[Positive, knob(
        "recovery walk (too far / oblique: forwards; too close: backwards, allow_reverse)")] = 0.2
    recover_turn_radps: Annotated[Positive, knob("... at most this turn rate while walking")] = 0.3
    recover_max_distance_m: Annotated[Positive, knob("... at most this far in one episode, then it reports")] = 3.0
    recover_timeout_s: Annotated[Seconds, knob("... and at most this long")] = 60.0
    sidestep_trigger_rad: Annotated[float, Meta(gt=0, le=1.5), knob(
        "too oblique to walk in with the beacons in view by this much: turn-walk-turn")] = 0.1
    sidestep_max_m: Annotated[float, Meta(gt=0, le=5), knob("... walking at most this far by dead reckoning")] = 1.5
    sidestep_max_uses: Annotated[int, Meta(ge=0, le=10), knob("... at most this many times per goal (0: never)")] = 2
    fine_radius_m: Annotated[float, Meta(ge=0, le=0.5), knob(
        "fine approach within this of the goal (stand, average, manoeuvre); 0: the paper's f1 ending")] = 0.08
    fine_position_tol_m: Annotated[float, Meta(gt=0, le=0.1), knob("... aiming at this position error")] = 0.01
    fine_heading_tol_rad: Annotated[float, Meta(gt=0, le=0.2), knob("... and this heading error")] = 0.02
    fine_max_tilt_rad: Annotated[float, Meta(gt=0, le=0.5), knob(
        "... tilting the heading at most this much to shift sideways")] = 0.2
    fine_tilted_return: Annotated[bool, knob(
        "... and walking back to the goal on a tilt too (a V: about half the path); false: straight back")] = True
    fine_attempts: Annotated[int, Meta(ge=1, le=20), knob(
        "... planning at most this many times, then the goal tolerances decide")] = 4

    def __post_init__(self) -> None:
        if not self.gamma < self.delta:
            raise RuleError("gamma", f"expected gamma < delta = {self.delta} (§III-C)", self.gamma, ("delta",))


class GaitSection(_Section, frozen=True):
    """RHex's discrete gaits. Rule: level 0 stands (0.0), the speeds increase strictly."""

    speeds_mps: Annotated[tuple[NonNegative, ...], Meta(min_length=2, max_length=16), knob(
        "forward speed of each level: level i = speeds_mps[i], 0 = stand")] = (0.0, 0.1, 0.2, 0.3)
    max_turn_radps: Annotated[Positive, knob("fastest turn rate")] = 0.6
    allow_reverse: Annotated[bool, knob("negative levels walk backwards")] = True

    def __post_init__(self) -> None:
        if self.speeds_mps[0] != 0.0:
            raise RuleError(
                "speeds_mps", "expected level 0 (the first entry) to be 0.0 = stand", list(self.speeds_mps))
        if any(b <= a for a, b in zip(self.speeds_mps, self.speeds_mps[1:], strict=False)):
            raise RuleError("speeds_mps", "expected strictly increasing speeds", list(self.speeds_mps))


class DriverSection(_Section, frozen=True):
    """Gait commands → CAN frames to the motor stack; the deadman. Rule: refresh_rate_hz <= max_command_rate_hz."""

    can_interface: Annotated[NotEmpty, knob("python-can interface; on the robot: `socketcan`")] = "udp_multicast"
    can_channel: Annotated[NotEmpty, knob("python-can channel; on the robot: `can0`")] = "239.74.163.2"
    can_port: Annotated[int, Meta(ge=0, le=65535), knob("udp_multicast port (ignored by socketcan)")] = 43113
    can_bitrate: Annotated[int, Meta(ge=10_000, le=8_000_000), knob("bus bitrate", unit="bit/s")] = 500000
    deadman_timeout_s: Annotated[Seconds, knob(
        "no fresh command for this long → STOP on the bus (> 2 supervisor periods; docs/safety.md)")] = 0.09
    max_command_rate_hz: Annotated[RateHz, knob("GAIT_CMD frames at most this often")] = 50.0
    refresh_rate_hz: Annotated[RateHz, knob("... and re-sent this often while active")] = 20.0
    heartbeat_timeout_s: Annotated[Seconds, knob("no motor-stack status for this long → fault, STOP")] = 0.1
    status_rate_hz: Annotated[RateHz, knob("DriverStatus publication rate")] = 10.0

    def __post_init__(self) -> None:
        if self.refresh_rate_hz > self.max_command_rate_hz:
            raise RuleError(
                "refresh_rate_hz",
                f"expected <= max_command_rate_hz = {self.max_command_rate_hz}",
                self.refresh_rate_hz,
                ("max_command_rate_hz",),
            )


class SimRobotSection(_Section, frozen=True):
    """The simulated robot: the motor-stack twin on the CAN bus, the body, the rendered camera."""

    start: Annotated[Pose3, knob("initial true pose (x, y, theta)", unit="m, m, rad")] = (0.4, -2.4, 0.15)
    physics_rate_hz: Annotated[RateHz, knob("physics step rate")] = 100.0
    truth_rate_hz: Annotated[RateHz, knob("SimTruth (the true pose) publication rate")] = 30.0
    watchdog_timeout_s: Annotated[Seconds, knob(
        "the motor stack stops by itself without a GAIT_CMD for this long (> 2 driver refresh periods)")] = 0.25
    slip_std: Annotated[NonNegative, knob("relative std of the forward speed and turn rate actually achieved")] = 0.05
    pitch_amplitude_rad: Annotated[NonNegative, knob("gait-induced pitch oscillation")] = 0.03
    pixel_noise_std: Annotated[NonNegative, knob(
        "grey-level noise added to rendered frames (read by capture's sim source)")] = 2.0
    seed: Annotated[int, Meta(ge=0), knob("random seed of slip and drift")] = 1


class TelemetrySection(_Section, frozen=True):
    """Everything logged to Rerun: a live viewer (gRPC) and/or an .rrd recording."""

    recording_path: Annotated[str, knob(".rrd file to record to; empty: none")] = ""
    serve: Annotated[bool, knob("serve a live viewer over gRPC (rerun connects to it)")] = False
    entity_rate_hz: Annotated[RateHz, knob("at most this many logs per entity per second")] = 15.0
    image_rate_hz: Annotated[RateHz, knob("camera images at most this often")] = 10.0
    foxglove_channels: Annotated[bool, knob(
        "MCAP recordings also carry Foxglove channels: images, transforms, the scene (docs/recording.md)")] = True
    latency_budget_ms: Annotated[Positive, knob(
        "drawn beside the per-frame latency plots (capture → bearings, pose, command, CAN frame)")] = 10.0
    memory_limit_mb: Annotated[int, Meta(ge=16), knob("memory the gRPC server keeps for viewers")] = 256


class RobotConfig(_Section, frozen=True):
    """The whole robot. Cross-section rules are checked here (the deadman must outlast a command period)."""

    robot: RobotSection = msgspec.field(default_factory=RobotSection)
    zenoh: ZenohSection = msgspec.field(default_factory=ZenohSection)
    runtime: RuntimeSection = msgspec.field(default_factory=RuntimeSection)
    router: RouterSection = msgspec.field(default_factory=RouterSection)
    camera: CameraSection = msgspec.field(default_factory=CameraSection)
    landmark: LandmarkSection = msgspec.field(default_factory=LandmarkSection)
    capture: CaptureSection = msgspec.field(default_factory=CaptureSection)
    vision: VisionSection = msgspec.field(default_factory=VisionSection)
    pose: PoseSection = msgspec.field(default_factory=PoseSection)
    supervisor: SupervisorSection = msgspec.field(default_factory=SupervisorSection)
    gait: GaitSection = msgspec.field(default_factory=GaitSection)
    driver: DriverSection = msgspec.field(default_factory=DriverSection)
    sim_robot: SimRobotSection = msgspec.field(default_factory=SimRobotSection)
    telemetry: TelemetrySection = msgspec.field(default_factory=TelemetrySection)

    def __post_init__(self) -> None:
        _check_router_tls(self.zenoh, self.router)
        period = 1.0 / self.supervisor.rate_hz
        if self.driver.deadman_timeout_s <= 2 * period:
            raise RuleError(
                "driver.deadman_timeout_s",
                f"expected > 2 command periods = 2/supervisor.rate_hz = {2 * period:.4g} s",
                self.driver.deadman_timeout_s,
                ("supervisor.rate_hz",),
            )
        refresh = 1.0 / self.driver.refresh_rate_hz
        if self.sim_robot.watchdog_timeout_s <= 2 * refresh:
            raise RuleError(
                "sim_robot.watchdog_timeout_s",
                f"expected > 2 refresh periods = 2/driver.refresh_rate_hz = {2 * refresh:.4g} s",
                self.sim_robot.watchdog_timeout_s,
                ("driver.refresh_rate_hz",),
            )


# ---------------------------------------------------------------------------------------------------------
# the schema as data: what validation, the defaults file and the reference are made of

UNIT_SUFFIXES: dict[str, str] = {
    "m": "m",
    "rad": "rad",
    "s": "s",
    "us": "µs",
    "hz": "Hz",
    "px": "px",
    "mps": "m/s",
    "radps": "rad/s",
    "mb": "MiB",
}
"""The unit of a knob whose name ends in ``_<suffix>``."""


@dataclass(frozen=True)
class Knob:
    """One field of a section as declared: its converted type, its constraints, default, doc and unit."""

    name: str
    annotation: Any
    """The type msgspec converts the value to."""
    info: mi.Type
    """The same type as msgspec.inspect describes it, constraints included (the top-level Metadata removed)."""
    default: Any
    doc: str
    declared_unit: str
    """``knob(unit=...)``; empty for a name whose suffix says the unit (see :attr:`unit`)."""
    section: type[_Section] | None
    """The section's Struct when this field is a sub-section (``[zenoh.tls]``), else None."""

    @property
    def unit(self) -> str:
        """The declared unit, else the one of the name's suffix, else empty."""
        if self.declared_unit:
            return self.declared_unit
        _head, underscore, suffix = self.name.rpartition("_")
        return UNIT_SUFFIXES.get(suffix, "") if underscore else ""

    @property
    def is_table(self) -> bool:
        """A free-form table (``zenoh.extra``): its entries are passed on unchecked."""
        return isinstance(self.info, mi.DictType)


@functools.cache
def section_knobs(cls: type[_Section]) -> dict[str, Knob]:
    """The fields of one section, in declaration order."""
    out: dict[str, Knob] = {}
    for f in msgspec.structs.fields(cls):
        info = mi.type_info(f.type)
        doc, unit = "", ""
        if isinstance(info, mi.Metadata):
            doc = str((info.extra_json_schema or {}).get("description", ""))
            unit = str((info.extra or {}).get("unit", ""))
            info = info.type
        if f.default is not msgspec.NODEFAULT:
            default = f.default
        elif f.default_factory is not msgspec.NODEFAULT:
            default = f.default_factory()
        else:
            raise TypeError(f"runtime.config: {cls.__name__}.{f.name} has no default (every knob needs one)")
        section = info.cls if isinstance(info, mi.StructType) and issubclass(info.cls, _Section) else None
        if section is not None:
            doc = _summary(section)
        out[f.name] = Knob(f.name, f.type, info, default, doc, unit, section)
    return out


def iter_knobs(cls: type[_Section] = RobotConfig, steps: tuple[str, ...] = ()) -> Iterator[tuple[str, Knob]]:
    """(dotted path, knob) of every value field, depth first in declaration order (no sections)."""
    for k in section_knobs(cls).values():
        if k.section is not None:
            yield from iter_knobs(k.section, (*steps, k.name))
        else:
            yield ".".join((*steps, k.name)), k


def iter_sections(
    cls: type[_Section] = RobotConfig, steps: tuple[str, ...] = ()
) -> Iterator[tuple[str, type[_Section]]]:
    """(dotted path, Struct) of every section (``zenoh`` before ``zenoh.tls``), as in the defaults file."""
    for k in section_knobs(cls).values():
        if k.section is not None:
            path = (*steps, k.name)
            yield ".".join(path), k.section
            yield from iter_sections(k.section, path)


def _summary(cls: type) -> str:
    """First paragraph of a class docstring, on one line."""
    return " ".join(inspect.cleandoc(cls.__doc__ or "").split("\n\n")[0].split()).replace("``", "`")


# ---------------------------------------------------------------------------------------------------------
# values as TOML, and the check of a value against its declared type


def _float(value: float) -> str:
    text = repr(value)
    mantissa, e, exponent = text.partition("e")
    return f"{mantissa}e{int(exponent)}" if e else text


_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def _key(key: str) -> str:
    return key if _BARE_KEY.fullmatch(key) else _show(key)


def toml_value(value: Any, *, compact: bool = False) -> str:
    """A value as one line of TOML (an inline table, array, string, number or boolean); ``compact``: without
    spaces, for one argument of a command line (``--set router.listen=["tcp/...","tls/..."]``). TypeError for a
    value TOML has no form for."""
    sep, eq = (",", "=") if compact else (", ", " = ")
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return _float(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):  # a TOML basic string is a JSON string, but for DEL (U+007F)
        return json.dumps(value, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(value, (list, tuple)):
        return "[" + sep.join(toml_value(v, compact=compact) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{" + sep.join(f"{_key(str(k))}{eq}{toml_value(v, compact=compact)}" for k, v in value.items()) + "}"
    raise TypeError(f"no TOML form for {type(value).__name__}")


def _show(value: Any) -> str:
    """A value as the user would have written it in TOML (in Python's form if TOML has none: for messages)."""
    try:
        return toml_value(value)
    except TypeError:
        return repr(value)


class _Problem(NamedTuple):
    steps: tuple[int, ...]
    """Where inside the field's value (list indices), () for the value itself."""
    expectation: str
    value: Any


_BOUNDS = (("gt", ">", operator.gt), ("ge", ">=", operator.ge), ("lt", "<", operator.lt), ("le", "<=", operator.le))


def _bound(info: mi.IntType | mi.FloatType, value: float) -> str | None:
    """The first of ``info``'s bounds that ``value`` breaks, as "> 0.0" (a float's bounds shown as floats)."""
    for attr, op, holds in _BOUNDS:
        bound = getattr(info, attr)
        if bound is not None and not holds(value, bound):
            return f"{op} {_float(float(bound)) if isinstance(info, mi.FloatType) else bound}"
    return None


def _problem(value: Any, info: mi.Type) -> _Problem | None:
    """The first way ``value`` (as TOML gave it) breaks its declared type ``info``, or None."""
    if isinstance(info, mi.Metadata):
        return _problem(value, info.type)
    if isinstance(info, mi.AnyType):
        return None
    if isinstance(info, mi.BoolType):
        return None if isinstance(value, bool) else _Problem((), "expected bool", value)
    if isinstance(info, mi.IntType):
        if not isinstance(value, int) or isinstance(value, bool):
            return _Problem((), "expected int", value)
        broken = _bound(info, value)
        return None if broken is None else _Problem((), f"expected int {broken}", value)
    if isinstance(info, mi.FloatType):
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            return _Problem((), "expected float", value)
        if isinstance(value, float) and not math.isfinite(value):
            return _Problem((), "expected a finite number", value)
        broken = _bound(info, value)
        return None if broken is None else _Problem((), f"expected float {broken}", value)
    if isinstance(info, mi.StrType):
        if not isinstance(value, str):
            return _Problem((), "expected str", value)
        if info.min_length is not None and len(value) < info.min_length:
            return _Problem((), f"expected str of length >= {info.min_length}", value)
        if info.max_length is not None and len(value) > info.max_length:
            return _Problem((), f"expected str of length <= {info.max_length}", value)
        if info.pattern is not None and re.search(info.pattern, value) is None:
            return _Problem((), f"expected str matching regex {info.pattern}", value)
        return None
    if isinstance(info, mi.LiteralType):
        if any(type(value) is type(v) and value == v for v in info.values):
            return None
        return _Problem((), f"expected one of {', '.join(_show(v) for v in info.values)}", value)
    if isinstance(info, (mi.TupleType, mi.VarTupleType, mi.ListType)):
        if not isinstance(value, (list, tuple)):
            return _Problem((), "expected array", value)
        if isinstance(info, mi.TupleType):
            items = info.item_types
            if len(value) != len(items):
                return _Problem((), f"expected array of length {len(items)}", value)
        else:
            if info.min_length is not None and len(value) < info.min_length:
                return _Problem((), f"expected array of length >= {info.min_length}", value)
            if info.max_length is not None and len(value) > info.max_length:
                return _Problem((), f"expected array of length <= {info.max_length}", value)
            items = (info.item_type,) * len(value)
        for i, (item, item_info) in enumerate(zip(value, items, strict=True)):
            inner = _problem(item, item_info)
            if inner is not None:
                return _Problem((i, *inner.steps), inner.expectation, inner.value)
        return None
    if isinstance(info, mi.DictType):
        if not isinstance(value, dict):
            return _Problem((), "expected a table", value)
        for k, v in value.items():
            if _problem(k, info.key_type) is not None or _problem(v, info.value_type) is not None:
                return _Problem((), f"expected a table of {_type_name(info.value_type)}", value)
        return None
    raise TypeError(f"runtime.config: no check for the field type {info!r}")  # a new kind of field: add it here


# ---------------------------------------------------------------------------------------------------------
# reading the layers


@dataclass(frozen=True)
class _Layer:
    rank: int
    label: str
    table: dict[str, Any]
    lines: Mapping[tuple[str, ...], int]
    """Line (from 1) of each key path in the layer's file; empty for the defaults and ``--set``."""


Origins = dict[str, tuple[int, str]]  # dotted path -> (layer rank, label) of the layer that last set it


def _read_toml_text(text: str, label: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{label}: invalid TOML: {e}") from None


def _read_text(path: str | Path) -> str:
    try:
        return Path(path).read_text(encoding="utf-8")
    except OSError as e:
        raise ConfigError(f"{path}: cannot read configuration: {e.strerror or e}") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"{path}: not UTF-8 text: {e}") from None


def _as_toml(value: Any) -> Any:
    """Builtins as tomllib gives them: tables are dicts, arrays are lists."""
    if isinstance(value, dict):
        return {k: _as_toml(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_as_toml(v) for v in value]
    return value


def read_defaults() -> dict[str, Any]:
    """The default table (a fresh copy) as the schema declares it, in the types tomllib would give."""
    table: dict[str, Any] = _as_toml(msgspec.to_builtins(RobotConfig()))
    return table


def read_file(path: str | Path) -> dict[str, Any]:
    """One TOML file as a table; ConfigError naming the path if it cannot be read or parsed."""
    return _read_toml_text(_read_text(path), str(path))


_KEY_TOKEN = r"""(?:[A-Za-z0-9_-]+|"(?:[^"\\\n]|\\.)*"|'[^'\n]*')"""
_DOTTED_KEY = rf"{_KEY_TOKEN}(?:[ \t]*\.[ \t]*{_KEY_TOKEN})*"
_TABLE_LINE = re.compile(rf"[ \t]*\[\[?[ \t]*({_DOTTED_KEY})[ \t]*\]")
_KEY_LINE = re.compile(rf"[ \t]*({_DOTTED_KEY})[ \t]*=")


def _key_parts(dotted: str) -> tuple[str, ...]:
    """``zenoh . "a/b"`` → ("zenoh", "a/b") (quoted keys decoded by tomllib itself)."""
    parts = []
    for m in re.finditer(_KEY_TOKEN, dotted):
        token = m.group(0)
        parts.append(tomllib.loads(f"k = {token}")["k"] if token[0] in "\"'" else token)
    return tuple(parts)


def key_lines(text: str) -> dict[tuple[str, ...], int]:
    """Line (from 1) where each key path is first written in a TOML text: ``[a.b]`` headers, ``k = …`` lines.

    Line scanning, enough for configuration files: keys inside a multi-line string are not told apart.
    """
    lines: dict[tuple[str, ...], int] = {}
    table: tuple[str, ...] = ()
    for number, line in enumerate(text.split("\n"), start=1):
        if header := _TABLE_LINE.match(line):
            table = _key_parts(header.group(1))
            path, start = table, 1
        elif assignment := _KEY_LINE.match(line):
            path, start = (*table, *_key_parts(assignment.group(1))), len(table) + 1
        else:
            continue
        for n in range(start, len(path) + 1):
            lines.setdefault(path[:n], number)
    return lines


def _line_of(lines: Mapping[tuple[str, ...], int], steps: tuple[str, ...]) -> int | None:
    """The line of the key path, or of its nearest enclosing table written in the file."""
    for n in range(len(steps), 0, -1):
        if steps[:n] in lines:
            return lines[steps[:n]]
    return None


def parse_override(text: str) -> tuple[list[str], Any]:
    """``section.field=value`` → (["section", "field"], value); the value is TOML, else a string."""
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:  # undecodable argv bytes arrive as lone surrogates; a file must be UTF-8 too
        raise ConfigError(f"--set {text!r}: not UTF-8 text") from None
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
# keys, layering, conversion


def _suggestion(key: str, valid: list[str]) -> str:
    """ (did you mean 'driver.timeout_s'?)": the same name in another section, else the nearest key here."""
    elsewhere = [path for path, _k in iter_knobs() if path.rpartition(".")[2] == key]
    if elsewhere:
        return f" (did you mean {' or '.join(repr(p) for p in elsewhere)}?)"
    close = difflib.get_close_matches(key, valid, n=1)
    if close:
        return f" (did you mean {close[0]!r}?)"
    return f" (known: {', '.join(valid)})" if valid else ""


def _check_keys(table: Mapping[str, Any], cls: type[_Section], steps: tuple[str, ...], layer: _Layer) -> None:
    """Every key of one layer is a field of the schema; else one line naming it, its file and line, a fix."""
    knobs = section_knobs(cls)
    for key, value in table.items():
        here = (*steps, key)
        k = knobs.get(key)
        if k is None:
            line = _line_of(layer.lines, here)
            where = layer.label if line is None else f"{layer.label}:{line}"
            raise ConfigError(f"{where}: {'.'.join(here)}: unknown field{_suggestion(key, list(knobs))}")
        if k.section is not None and isinstance(value, dict):
            _check_keys(value, k.section, here, layer)


def _merge_table(base: dict[str, Any], top: Mapping[str, Any]) -> None:
    """A free-form table: entries of ``top`` replace those of ``base``, tables merge."""
    for key, value in top.items():
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            _merge_table(base[key], value)
        else:
            base[key] = value


def _merge(base: dict[str, Any], top: Mapping[str, Any], label: str, cls: type[_Section] = RobotConfig,
           prefix: str = "") -> None:
    """``top`` (keys already checked) over ``base``, section by section."""
    knobs = section_knobs(cls)
    for key, value in top.items():
        k, path = knobs[key], f"{prefix}{key}"
        if k.section is not None:
            if not isinstance(value, dict):
                raise ConfigError(f"{label}: {path}: expected a table (section), got {_show(value)}")
            _merge(base[key], value, label, k.section, path + ".")
        elif k.is_table:
            if not isinstance(value, dict):
                raise ConfigError(f"{label}: {path}: expected a table, got {_show(value)}")
            _merge_table(base[key], value)
        elif isinstance(value, dict):
            raise ConfigError(f"{label}: {path}: expected a value, not a table, got {_show(value)}")
        else:
            base[key] = value


def _record(data: Mapping[str, Any], layer: tuple[int, str], origins: Origins, cls: type[_Section] = RobotConfig,
            prefix: str = "") -> None:
    knobs = section_knobs(cls)
    for key, value in data.items():
        path, section = f"{prefix}{key}", knobs[key].section
        if section is not None:
            origins.setdefault(path, layer)
            _record(value, layer, origins, section, path + ".")
        else:
            origins[path] = layer


def _dotted(steps: Sequence[str | int]) -> str:
    out = ""
    for s in steps:
        out += f"[{s}]" if isinstance(s, int) else (f".{s}" if out else s)
    return out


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


S = TypeVar("S", bound=_Section)


def _build(cls: type[S], table: Mapping[str, Any], steps: tuple[str, ...], origins: Origins) -> S:
    """One section from its merged table: each field checked against its declaration, then its rules."""
    values: dict[str, Any] = {}
    for k in section_knobs(cls).values():
        here = (*steps, k.name)
        raw = table[k.name]
        if k.section is not None:
            values[k.name] = _build(k.section, raw, here, origins)
            continue
        problem = _problem(raw, k.info)
        if problem is not None:
            at: tuple[str | int, ...] = (*here, *problem.steps)
            raise ConfigError(f"{_origin(origins, at)}: {_dotted(at)}: {problem.expectation}, got "
                              f"{_show(problem.value)}")
        try:
            values[k.name] = msgspec.convert(raw, k.annotation)
        except msgspec.ValidationError as e:  # msgspec refuses what _problem let through: its words, as they are
            raise ConfigError(f"{_origin(origins, here)}: {_dotted(here)}: {e}") from None
    try:
        return cls(**values)
    except RuleError as rule:
        where = (*steps, *rule.field.split("."))
        related = [(*steps, *r.split(".")) for r in rule.related]
        raise ConfigError(f"{_origin(origins, where, *related)}: {_dotted(where)}: {rule.expectation}, got "
                          f"{_show(rule.value)}") from None


def build_config(merged: Mapping[str, Any], origins: Origins) -> RobotConfig:
    """Convert a merged table into a RobotConfig, or raise ConfigError naming source, field and value."""
    return _build(RobotConfig, merged, (), origins)


def _file_layer(text: str, label: str) -> _Layer:
    return _Layer(1, label, _read_toml_text(text, label), key_lines(text))


def _override_layer(rank: int, text: str) -> _Layer:
    parts, value = parse_override(text)
    return _Layer(rank, f"--set {text}", _override_table(parts, value), {})


def _load(layers: Sequence[_Layer]) -> RobotConfig:
    """The defaults ← each layer in turn (its keys checked first), validated."""
    merged = read_defaults()
    origins: Origins = {}
    _record(merged, (0, DEFAULTS_LABEL), origins)
    for layer in layers:
        _check_keys(layer.table, RobotConfig, (), layer)
        _merge(merged, layer.table, layer.label)
        _record(layer.table, (layer.rank, layer.label), origins)
    return build_config(merged, origins)


def load_config(path: str | Path | None = None, overrides: Sequence[str] = ()) -> RobotConfig:
    """Defaults ← ``path`` (if given) ← each override ``section.field=value``; validated."""
    layers = [] if path is None else [_file_layer(_read_text(path), str(path))]
    layers += [_override_layer(rank, text) for rank, text in enumerate(overrides, start=2)]
    return _load(layers)


def load_config_text(text: str, label: str = "robot.toml") -> RobotConfig:
    """Like :func:`load_config` for a file whose text is ``text`` (already decoded); errors name ``label``."""
    return _load([_file_layer(text, label)])


def default_config() -> RobotConfig:
    """The defaults, validated."""
    return load_config()


def config_to_dict(cfg: RobotConfig) -> dict[str, Any]:
    """Plain builtins (tables, lists, numbers, strings) — for logs and recordings."""
    return msgspec.to_builtins(cfg)  # type: ignore[no-any-return]


def same_named(section: _Section, *names: str) -> dict[str, Any]:
    """The values of ``names`` in ``section``, by name: the keyword arguments of a domain object whose fields are
    named like the knobs (``PipelineConfig(**same_named(cfg.vision, "min_area_px", ...))``). A name the section
    does not declare is a programming error (KeyError naming it), not a silent default."""
    knobs = section_knobs(type(section))
    missing = [n for n in names if n not in knobs]
    if missing:
        raise KeyError(f"{type(section).__name__} has no knob {', '.join(missing)}")
    return {n: getattr(section, n) for n in names}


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
        help="override one value (TOML syntax, strings may be bare); repeatable; every field: docs/config.md "
             "or `rhex-servo config docs`",
    )


def config_from_args(args: argparse.Namespace) -> RobotConfig:
    """Load the configuration named by :func:`add_config_arguments`'s options."""
    return load_config(getattr(args, "config", None), getattr(args, "overrides", ()) or ())


# ---------------------------------------------------------------------------------------------------------
# the generated files: runtime/defaults/robot.toml and docs/config.md


def _type_name(info: mi.Type) -> str:
    """``float``, ``[float × 3]``, ``[str, …]``, ``one of "a", "b"``, ``table``."""
    if isinstance(info, mi.Metadata):
        return _type_name(info.type)
    simple = {mi.BoolType: "bool", mi.IntType: "int", mi.FloatType: "float", mi.StrType: "str", mi.AnyType: "any"}
    if type(info) in simple:
        return simple[type(info)]
    if isinstance(info, mi.LiteralType):
        return "one of " + ", ".join(_show(v) for v in info.values)
    if isinstance(info, mi.TupleType):
        names = [_type_name(t) for t in info.item_types]
        return f"[{names[0]} × {len(names)}]" if len(set(names)) == 1 else "[" + ", ".join(names) + "]"
    if isinstance(info, (mi.VarTupleType, mi.ListType)):
        return f"[{_type_name(info.item_type)}, …]"
    if isinstance(info, mi.DictType):
        return "table"
    raise TypeError(f"runtime.config: no name for the field type {info!r}")


def _num(value: float) -> str:
    return _float(value) if isinstance(value, float) else str(value)


def _range(info: mi.Type, patterns: Literal["plain", "code", "omit"] = "plain") -> str:
    """The constraints of a type in words: ``0 < x <= 3600``, ``x >= 16``, ``2-16 items, each x >= 0``."""
    if isinstance(info, mi.Metadata):
        return _range(info.type, patterns)
    if isinstance(info, (mi.IntType, mi.FloatType)):
        low = (f"{_num(info.gt)} <", f"> {_num(info.gt)}") if info.gt is not None else (
            (f"{_num(info.ge)} <=", f">= {_num(info.ge)}") if info.ge is not None else None)
        high = f"< {_num(info.lt)}" if info.lt is not None else f"<= {_num(info.le)}" if info.le is not None else None
        if low and high:
            return f"{low[0]} x {high}"
        return f"x {low[1]}" if low else f"x {high}" if high else ""
    if isinstance(info, mi.StrType):
        shown = {"plain": info.pattern, "code": f"`{info.pattern}`", "omit": None}[patterns] if info.pattern else None
        parts = [f"matches {shown}"] if shown else []
        if info.min_length == 1 and info.max_length is None:
            parts.append("not empty")
        elif info.min_length is not None or info.max_length is not None:
            parts.append(f"length {info.min_length or 0}-{info.max_length if info.max_length is not None else '…'}")
        return ", ".join(parts)
    if isinstance(info, (mi.TupleType, mi.VarTupleType, mi.ListType)):
        items = info.item_types if isinstance(info, mi.TupleType) else (info.item_type,)
        inner = {_range(t, patterns) for t in items}
        each = next(iter(inner)) if len(inner) == 1 else ""
        each = f"each {each}" if each and not each.startswith("each ") else each
        if isinstance(info, mi.TupleType) or (info.min_length is None and info.max_length is None):
            return each
        most = "…" if info.max_length is None else str(info.max_length)
        return ", ".join(p for p in (f"{info.min_length or 0}-{most} items", each) if p)
    return ""


def _toml_comment(k: Knob) -> str:
    """``doc [unit; range; choices]`` (string patterns are left to docs/config.md)."""
    extra = [p for p in (k.unit, _range(k.info, patterns="omit")) if p]
    if isinstance(k.info, mi.LiteralType):
        extra.append(" | ".join(str(v) for v in k.info.values))
    return k.doc + (f" [{'; '.join(extra)}]" if extra else "")


def _commented(text: str, comment: str) -> str:
    if not comment:
        return text
    return f"{text:<34} # {comment}" if len(text) <= 34 else f"{text}   # {comment}"


DEFAULTS_HEADER = (
    "# rhex-servo: configuration of one robot, one section per process.",
    "#",
    "# GENERATED from the schema in runtime/config.py by `rhex-servo config defaults`: do not edit, change the",
    "# schema and regenerate (docs/config.md is the same schema as tables, `rhex-servo config docs`). These are",
    "# the embedded defaults. A file given with --config only needs the values it changes;",
    "# `--set section.field=value` overrides both. Each comment: what the knob does [unit; range; choices].",
    "# Units are in the names: " + ", ".join(f"_{s} {u}" for s, u in UNIT_SUFFIXES.items()) + ".",
    "# Poses are (x_m, y_m, theta_rad) in the world frame of docs/paper-corrections.md (beacons on the x axis,",
    "# the robot looks along body +y).",
)


def config_toml(cfg: RobotConfig, header: Sequence[str] = DEFAULTS_HEADER) -> str:
    """A configuration as a TOML file, section by section, each value commented with its doc, unit and range."""
    out = list(header)

    def table(cls: type[_Section], value: msgspec.Struct, steps: tuple[str, ...]) -> None:
        knobs = section_knobs(cls).values()
        if steps:
            out.extend(("", _commented(f"[{'.'.join(steps)}]", _summary(cls))))
        for k in knobs:
            if k.section is None and not k.is_table:
                out.append(_commented(f"{k.name} = {_show(getattr(value, k.name))}", _toml_comment(k)))
        for k in knobs:
            if k.section is not None:
                table(k.section, getattr(value, k.name), (*steps, k.name))
            elif k.is_table:
                out.extend(("", _commented(f"[{'.'.join((*steps, k.name))}]", k.doc)))
                out.extend(f"{_key(key)} = {_show(v)}" for key, v in getattr(value, k.name).items())

    table(RobotConfig, cfg, ())
    return "\n".join(out) + "\n"


def defaults_toml() -> str:
    """The text of runtime/defaults/robot.toml."""
    return config_toml(RobotConfig())


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def _error_example(file_text: str = "", overrides: Sequence[str] = ()) -> str:
    """The loader's own message for a bad file ``robot.toml`` (given as text) or bad ``--set`` arguments."""
    layers = [_file_layer(file_text, "robot.toml")] if file_text else []
    try:
        _load([*layers, *(_override_layer(rank, text) for rank, text in enumerate(overrides, start=2))])
    except ConfigError as e:
        return str(e)
    raise AssertionError(f"the example {file_text!r} {list(overrides)} was expected to be refused")


def docs_markdown() -> str:
    """The text of docs/config.md: the layers, the errors, and a table per section."""
    out = [
        "# Configuration reference",
        "",
        "<!-- GENERATED from runtime/config.py by `rhex-servo config docs`: do not edit, change the schema and "
        "regenerate. -->",
        "",
        "One TOML file for the robot, a section per process. Layers, later ones winning: the defaults below (also",
        f"a commented TOML file, `{DEFAULTS_FILE}`), the file given with `--config FILE` (only what it changes),",
        "each `--set section.field=value` (TOML syntax; bare strings allowed).",
        "",
        "Every knob is declared once, in `runtime/config.py`: type, range, default and a one-line doc. Its unit is",
        "the suffix of its name unless given: " + ", ".join(f"`_{s}` {u}" for s, u in UNIT_SUFFIXES.items()) + ".",
        "Non-finite numbers are refused everywhere. Rules across fields are named under each section; their",
        "errors are attributed to the most specific layer that set any field involved.",
        "",
        "Errors name the layer, the field, what was expected and the value; an unknown key also the line of its",
        "file and the nearest valid key:",
        "",
        "```",
        _error_example("[supervisor]\nbeta = -1\n"),
        _error_example('[robot]\nid = "rhex2"\n\n[drivr]\ncan_channel = "can0"\n'),
        _error_example("[supervisor]\nrate_hz = 30.0\nbta = 1.5\n"),
        _error_example(overrides=["zenoh.mode=router"]),
        _error_example(overrides=["supervisor.bta=1"]),
        _error_example(overrides=["supervisor.rate_hz=5"]),
        "```",
    ]
    for path, cls in iter_sections():
        out.extend(("", f"## `[{path}]`", "", inspect.cleandoc(cls.__doc__ or "").replace("``", "`"), ""))
        out.append("| key | type | unit | range | default | doc |")
        out.append("|---|---|---|---|---|---|")
        for k in section_knobs(cls).values():
            if k.section is None:
                cells = (f"`{k.name}`", _type_name(k.info), k.unit, _range(k.info, patterns="code"),
                         f"`{_show(k.default)}`", k.doc)
                out.append("| " + " | ".join(_cell(c) for c in cells) + " |")
    return "\n".join(out) + "\n"
