"""rhex-servo messages → Foxglove's own message schemas, so that a recording opens in Foxglove as images and a 3D scene.

Pure functions (message → dict in a Foxglove schema; no file, no bus), used by the flight recorder
(:class:`runtime.recording.Recorder` with ``foxglove=True``) beside its own channels. The schemas are the ones
Foxglove publishes (``schemas/jsonschema/*.json`` of github.com/foxglove/schemas, MIT licence; copies in
``runtime/foxglove_schemas/``), for the JSON message encoding: ``bytes`` fields are base64 strings, times are
``{"sec", "nsec"}``. docs/recording.md ("Open a recording in Foxglove") lists the topics.

* :func:`compressed_image`: a :class:`~runtime.messages.CameraFrame` → ``foxglove.CompressedImage`` (JPEG,
  frame ``camera``).
* :func:`pose_transform`, :func:`truth_transform`: a valid PoseEstimate / a SimTruth → ``foxglove.FrameTransform``
  from ``world`` to ``base_estimate`` / ``base_truth``.
* :func:`landmark_update`, :func:`robot_update`, :func:`trajectory_update` → ``foxglove.SceneUpdate``: the beacons
  (cylinders) and the goal (arrow); a forward arrow fixed to each base frame; the trajectories (line strips).
* :class:`FoxgloveConverter`: the state between messages (trajectories so far, their 1 Hz rate, the goal shown).
* :func:`validate`: a JSON Schema validator for the subset these schemas use (no dependency).

**Axes.** The world frame is the paper's (docs/paper-corrections.md): x, y on the ground, z up. The body frame is
the project's: **body +y is forward** (the direction the robot walks), body +x its right, body +z up. A pose
(x, y, θ) is the transform translation (x, y, 0), rotation the yaw θ about z, i.e. the quaternion
(0, 0, sin θ/2, cos θ/2): it maps body +y to (−sin θ, cos θ, 0), the robot's heading (θ = 0 faces world +y).
In Foxglove's 3D panel a frame's axes are drawn x red, y green, z blue: the robot walks along the green axis.
"""

from __future__ import annotations

import base64
import binascii
import functools
import importlib.resources
import math
from collections import deque
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple

import cv2
import msgspec
import numpy as np

from runtime.messages import CameraFrame, ControllerState, Message, PoseEstimate, SimTruth

if TYPE_CHECKING:
    from runtime.config import RobotConfig

COMPRESSED_IMAGE = "foxglove.CompressedImage"
FRAME_TRANSFORM = "foxglove.FrameTransform"
SCENE_UPDATE = "foxglove.SceneUpdate"
SCHEMA_NAMES = (COMPRESSED_IMAGE, FRAME_TRANSFORM, SCENE_UPDATE)
SCHEMA_PREFIX = "foxglove."
"""Schema names starting with this are Foxglove's, not rhex-servo message types."""
_SCHEMA_FILES = {name: name.removeprefix(SCHEMA_PREFIX) + ".json" for name in SCHEMA_NAMES}

TOPIC_IMAGE = "/foxglove/camera/image"
TOPIC_POSE_ESTIMATE = "/foxglove/pose/estimate"
TOPIC_POSE_TRUTH = "/foxglove/pose/truth"
TOPIC_LANDMARK = "/foxglove/scene/landmark"
TOPIC_ROBOT = "/foxglove/scene/robot"
TOPIC_TRAJECTORY = "/foxglove/scene/trajectory"
TOPICS = {
    TOPIC_IMAGE: COMPRESSED_IMAGE,
    TOPIC_POSE_ESTIMATE: FRAME_TRANSFORM,
    TOPIC_POSE_TRUTH: FRAME_TRANSFORM,
    TOPIC_LANDMARK: SCENE_UPDATE,
    TOPIC_ROBOT: SCENE_UPDATE,
    TOPIC_TRAJECTORY: SCENE_UPDATE,
}
"""Every topic the converter writes, with its schema."""

WORLD_FRAME = "world"
ESTIMATE_FRAME = "base_estimate"
TRUTH_FRAME = "base_truth"
CAMERA_FRAME_ID = "camera"
BODY_FORWARD = (0.0, 1.0, 0.0)
"""The body axis the robot walks along (docs/paper-corrections.md: the robot moves along its body +y axis)."""

JPEG_QUALITY = 90
TRAJECTORY_PERIOD_NS = 1_000_000_000
"""The trajectories are re-sent at most once a second (each SceneUpdate holds the whole strip so far)."""
TRAIL_POINTS = 2000
TRAIL_SPACING_M = 0.005
"""Like the Rerun telemetry's trails: points closer than this to the previous are skipped, the oldest dropped."""
ARROW_M = 0.15

# RGBA, 0..1: the Rerun telemetry's colours (goal green, estimate orange, truth blue)
GOAL_RGBA = (0.0, 1.0, 0.0, 1.0)
ESTIMATE_RGBA = (1.0, 160 / 255, 0.0, 1.0)
TRUTH_RGBA = (80 / 255, 160 / 255, 1.0, 1.0)
LABEL_RGBA = (1.0, 1.0, 1.0, 1.0)

Json = dict[str, Any]
Pose3 = tuple[float, float, float]


class FoxgloveSchemaError(ValueError):
    """A document that does not match a Foxglove schema (or a schema outside the validator's subset)."""


# --- schemas ---------------------------------------------------------------------------------------------------


@functools.cache
def schema_data(name: str) -> bytes:
    """The bytes of Foxglove's published JSON Schema ``name`` (e.g. ``foxglove.CompressedImage``), as shipped."""
    if name not in _SCHEMA_FILES:
        raise KeyError(f"no Foxglove schema {name!r} shipped (have {', '.join(SCHEMA_NAMES)})")
    return (importlib.resources.files("runtime") / "foxglove_schemas" / _SCHEMA_FILES[name]).read_bytes()


def schema(name: str) -> Json:
    """Foxglove's JSON Schema ``name``, parsed (a new dict each call)."""
    parsed: Json = msgspec.json.decode(schema_data(name))
    return parsed


# --- small pieces ----------------------------------------------------------------------------------------------


def timestamp(ns: int) -> Json:
    """Foxglove's ``time`` of a nanosecond count: ``{"sec", "nsec"}``, nsec in [0, 1e9)."""
    if ns < 0:
        raise ValueError(f"timestamp: negative time {ns} ns")
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def yaw_quaternion(yaw_rad: float) -> Json:
    """The rotation by ``yaw_rad`` about +z as a Foxglove Quaternion ``{x, y, z, w}`` (w ≥ 0 for |yaw| ≤ π)."""
    return {"x": 0.0, "y": 0.0, "z": math.sin(0.5 * yaw_rad), "w": math.cos(0.5 * yaw_rad)}


def rotate(q: Json, v: Sequence[float]) -> tuple[float, float, float]:
    """The vector ``v`` rotated by the quaternion ``q`` ({x, y, z, w}, normalised here): q v q*."""
    n = math.sqrt(q["x"] ** 2 + q["y"] ** 2 + q["z"] ** 2 + q["w"] ** 2)
    x, y, z, w = q["x"] / n, q["y"] / n, q["z"] / n, q["w"] / n
    vx, vy, vz = (float(c) for c in v)
    # t = 2 (q_vec × v); v' = v + w t + q_vec × t
    tx, ty, tz = 2 * (y * vz - z * vy), 2 * (z * vx - x * vz), 2 * (x * vy - y * vx)
    return (
        vx + w * tx + (y * tz - z * ty),
        vy + w * ty + (z * tx - x * tz),
        vz + w * tz + (x * ty - y * tx),
    )


def heading(theta_rad: float) -> tuple[float, float, float]:
    """The robot's heading in the world: (−sin θ, cos θ, 0) (docs/paper-corrections.md)."""
    return (-math.sin(theta_rad), math.cos(theta_rad), 0.0)


def body_yaw(theta_rad: float) -> float:
    """The yaw about z of the body frame of a robot at heading θ: θ itself (body +y forward)."""
    return float(theta_rad)


def _vector(x: float, y: float, z: float) -> Json:
    return {"x": float(x), "y": float(y), "z": float(z)}


def _color(rgba: Sequence[float]) -> Json:
    r, g, b, a = (float(c) for c in rgba)
    return {"r": r, "g": g, "b": b, "a": a}


def _pose(position: Sequence[float], yaw_rad: float = 0.0) -> Json:
    return {"position": _vector(*position), "orientation": yaw_quaternion(yaw_rad)}


def _arrow(tail: Sequence[float], direction_yaw_rad: float, length_m: float, rgba: Sequence[float]) -> Json:
    """An ArrowPrimitive from ``tail`` pointing along the yaw ``direction_yaw_rad`` (identity points +x)."""
    head = min(0.05, 0.4 * length_m)
    return {
        "pose": _pose(tail, direction_yaw_rad),
        "shaft_length": float(length_m - head),
        "shaft_diameter": 0.02,
        "head_length": float(head),
        "head_diameter": 0.05,
        "color": _color(rgba),
    }


def _text(position: Sequence[float], text: str, rgba: Sequence[float] = LABEL_RGBA) -> Json:
    return {
        "pose": _pose(position),
        "billboard": True,
        "font_size": 14.0,
        "scale_invariant": True,
        "color": _color(rgba),
        "text": text,
    }


def _entity(
    entity_id: str,
    stamp_ns: int,
    frame_id: str = WORLD_FRAME,
    *,
    frame_locked: bool = False,
    arrows: Sequence[Json] = (),
    cylinders: Sequence[Json] = (),
    lines: Sequence[Json] = (),
    texts: Sequence[Json] = (),
    metadata: Sequence[tuple[str, str]] = (),
) -> Json:
    """A SceneEntity with every field of the schema set (empty lists for the primitives not used)."""
    return {
        "timestamp": timestamp(stamp_ns),
        "frame_id": frame_id,
        "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0},  # until replaced
        "frame_locked": frame_locked,
        "metadata": [{"key": k, "value": v} for k, v in metadata],
        "arrows": list(arrows),
        "cubes": [],
        "spheres": [],
        "cylinders": list(cylinders),
        "lines": list(lines),
        "triangles": [],
        "texts": list(texts),
        "models": [],
    }


def _scene_update(entities: Sequence[Json]) -> Json:
    return {"deletions": [], "entities": list(entities)}


# --- messages → Foxglove -----------------------------------------------------------------------------------------


def compressed_image(frame: CameraFrame, *, jpeg_quality: int = JPEG_QUALITY) -> Json:
    """A camera frame as ``foxglove.CompressedImage``: JPEG (``cv2.imencode``), base64, stamped at its capture.

    ``frame_id`` is ``camera``; the frame's own size is kept (no downsampling).
    """
    if frame.encoding != "bgr8":
        raise ValueError(f"compressed_image: encoding {frame.encoding!r}, expected 'bgr8'")
    if len(frame.data) != frame.width * frame.height * 3:
        raise ValueError(f"compressed_image: {len(frame.data)} bytes for a {frame.width}x{frame.height} bgr8 frame")
    image = np.frombuffer(frame.data, dtype=np.uint8).reshape(frame.height, frame.width, 3)
    ok, encoded = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
    if not ok:
        raise ValueError(f"compressed_image: OpenCV could not JPEG-encode a {frame.width}x{frame.height} frame")
    return {
        "timestamp": timestamp(frame.capture_stamp_ns or frame.stamp_ns),
        "frame_id": CAMERA_FRAME_ID,
        "data": base64.b64encode(encoded.tobytes()).decode("ascii"),
        "format": "jpeg",
    }


def frame_transform(x_m: float, y_m: float, theta_rad: float, stamp_ns: int, child_frame_id: str) -> Json:
    """``foxglove.FrameTransform`` world → ``child_frame_id`` of a planar pose (x, y, θ): body +y along the heading."""
    values = (x_m, y_m, theta_rad)
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"frame_transform: non-finite pose {values}")
    return {
        "timestamp": timestamp(stamp_ns),
        "parent_frame_id": WORLD_FRAME,
        "child_frame_id": child_frame_id,
        "translation": _vector(x_m, y_m, 0.0),
        "rotation": yaw_quaternion(body_yaw(theta_rad)),
    }


def pose_transform(pose: PoseEstimate) -> Json | None:
    """A valid pose estimate as the transform world → ``base_estimate`` (None for an invalid one).

    Stamped at the capture of the frame the pose was computed from (``frame_stamp_ns``; its ``stamp_ns`` if 0),
    the instant it describes, so that it lines up with the true pose of that instant.
    """
    if not pose.valid or pose.x_m is None or pose.y_m is None or pose.theta_rad is None:
        return None
    return frame_transform(pose.x_m, pose.y_m, pose.theta_rad, pose.frame_stamp_ns or pose.stamp_ns, ESTIMATE_FRAME)


def truth_transform(truth: SimTruth) -> Json:
    """The simulator's true pose as the transform world → ``base_truth`` (planar: pitch and roll are left out)."""
    return frame_transform(truth.x_m, truth.y_m, truth.theta_rad, truth.stamp_ns, TRUTH_FRAME)


@dataclass(frozen=True)
class Beacon:
    """One beacon of the landmark: a vertical cylinder standing on the ground."""

    name: str
    x_m: float
    y_m: float
    centre_z_m: float
    radius_m: float
    height_m: float
    rgba: tuple[float, float, float, float]


@dataclass(frozen=True)
class Scene:
    """What a recording draws once at its start: the beacons and the goal (x, y, θ) or None."""

    beacons: tuple[Beacon, ...] = ()
    goal: Pose3 | None = None


def scene_for(cfg: RobotConfig) -> Scene:
    """The scene of a configuration: the beacons of ``[landmark]`` as the simulator renders them (centres at
    ``runtime.processes.wiring.beacon_points``, radius ``beacon_radius_m``, from the ground to twice
    ``beacon_height_m``, colours ``beacon_colors_bgr``) and the goal ``[supervisor] goal``."""
    from runtime.processes.wiring import beacon_points  # the graph's wiring: only when a scene is asked for

    lm = cfg.landmark
    points = beacon_points(cfg)
    beacons = tuple(
        Beacon(
            name=f"b{i + 1}",
            x_m=float(p[0]),
            y_m=float(p[1]),
            centre_z_m=float(p[2]),
            radius_m=float(lm.beacon_radius_m),
            height_m=2.0 * float(lm.beacon_height_m),
            rgba=(bgr[2] / 255, bgr[1] / 255, bgr[0] / 255, 1.0),
        )
        for i, (p, bgr) in enumerate(zip(points, lm.beacon_colors_bgr, strict=True))
    )
    gx, gy, gt = cfg.supervisor.goal
    return Scene(beacons=beacons, goal=(float(gx), float(gy), float(gt)))


def landmark_update(scene: Scene, stamp_ns: int) -> Json:
    """``foxglove.SceneUpdate`` in ``world``: entity ``beacons`` (a cylinder and a label per beacon) and, if the
    scene has a goal, entity ``goal`` (an arrow from the goal position along the goal heading, and a label)."""
    entities = []
    if scene.beacons:
        cylinders = [
            {
                "pose": _pose((b.x_m, b.y_m, b.centre_z_m)),
                "size": _vector(2 * b.radius_m, 2 * b.radius_m, b.height_m),
                "bottom_scale": 1.0,
                "top_scale": 1.0,
                "color": _color(b.rgba),
            }
            for b in scene.beacons
        ]
        labels = [_text((b.x_m, b.y_m, b.centre_z_m + 0.5 * b.height_m + 0.05), b.name) for b in scene.beacons]
        entities.append(_entity("beacons", stamp_ns, cylinders=cylinders, texts=labels))
    if scene.goal is not None:
        gx, gy, gt = scene.goal
        # the arrow points along its +x: yaw θ + π/2 takes +x to the heading (−sin θ, cos θ)
        arrow = _arrow((gx, gy, 0.0), body_yaw(gt) + 0.5 * math.pi, 2 * ARROW_M, GOAL_RGBA)
        entities.append(
            _entity(
                "goal",
                stamp_ns,
                arrows=[arrow],
                texts=[_text((gx, gy, 0.1), "goal", GOAL_RGBA)],
                metadata=[("pose", f"{gx:.4f} {gy:.4f} {gt:.4f}")],
            )
        )
    return _scene_update(entities)


def robot_update(frames: Sequence[str], stamp_ns: int) -> Json:
    """``foxglove.SceneUpdate``: per base frame, an arrow along body +y fixed to the frame (``frame_locked``),
    entity ``forward/<frame>``: where the robot at that pose walks."""
    colours = {ESTIMATE_FRAME: ESTIMATE_RGBA, TRUTH_FRAME: TRUTH_RGBA}
    entities = [
        _entity(
            f"forward/{frame}",
            stamp_ns,
            frame,
            frame_locked=True,
            arrows=[_arrow((0.0, 0.0, 0.02), 0.5 * math.pi, ARROW_M, colours.get(frame, LABEL_RGBA))],  # +x → body +y
        )
        for frame in frames
    ]
    return _scene_update(entities)


def _line_strip(points: Sequence[tuple[float, float]], rgba: Sequence[float]) -> Json:
    return {
        "type": 0,  # LINE_STRIP
        "pose": _pose((0.0, 0.0, 0.0)),
        "thickness": 0.008,
        "scale_invariant": False,
        "points": [_vector(x, y, 0.0) for x, y in points],
        "color": _color(rgba),
        "colors": [],
        "indices": [],
    }


def trajectory_update(
    estimate: Sequence[tuple[float, float]], truth: Sequence[tuple[float, float]], stamp_ns: int
) -> Json:
    """``foxglove.SceneUpdate`` in ``world``: the trajectories so far as line strips on the ground, entities
    ``trajectory/estimate`` and ``trajectory/truth`` (each only when it has two points or more)."""
    entities = [
        _entity(f"trajectory/{name}", stamp_ns, lines=[_line_strip(points, rgba)])
        for name, points, rgba in (("estimate", estimate, ESTIMATE_RGBA), ("truth", truth, TRUTH_RGBA))
        if len(points) >= 2
    ]
    return _scene_update(entities)


# --- the converter -----------------------------------------------------------------------------------------------


class FoxgloveMessage(NamedTuple):
    """One message for a Foxglove channel: its topic, schema name, document, and publish time (ns)."""

    topic: str
    schema_name: str
    document: Json
    publish_time_ns: int


class _Trail:
    def __init__(self, maxlen: int, spacing_m: float) -> None:
        self.points: deque[tuple[float, float]] = deque(maxlen=maxlen)
        self.spacing_m = spacing_m

    def add(self, x: float, y: float) -> bool:
        if self.points and math.hypot(x - self.points[-1][0], y - self.points[-1][1]) < self.spacing_m:
            return False
        self.points.append((float(x), float(y)))
        return True


class FoxgloveConverter:
    """Turns the recorded messages into Foxglove messages; holds what spans messages. Not thread-safe.

    :meth:`convert` of each recorded message (in the order recorded) returns the Foxglove messages to write with
    it, at its log time:

    * with the first message: the landmark scene (``scene``'s beacons and goal) on ``/foxglove/scene/landmark``;
      again, whole, when a ControllerState carries a goal other than the one shown;
    * a CameraFrame → CompressedImage on ``/foxglove/camera/image``;
    * a valid PoseEstimate → FrameTransform on ``/foxglove/pose/estimate``; a SimTruth → on ``/foxglove/pose/truth``;
      the first transform of each base frame also (re)sends ``/foxglove/scene/robot`` (the forward arrows);
    * the trajectories (points ≥ ``spacing_m`` apart, the newest ``trail_points``) on ``/foxglove/scene/trajectory``,
      at most once per ``trajectory_period_ns`` of log time, each update holding the whole strips so far.

    :meth:`finish` returns the last trajectory update if points came after the last one sent. Every update of a
    topic is complete in itself (Foxglove shows the newest message of a topic after a seek).
    """

    def __init__(
        self,
        scene: Scene | None = None,
        *,
        jpeg_quality: int = JPEG_QUALITY,
        trajectory_period_ns: int = TRAJECTORY_PERIOD_NS,
        trail_points: int = TRAIL_POINTS,
        spacing_m: float = TRAIL_SPACING_M,
    ) -> None:
        if not 1 <= jpeg_quality <= 100:
            raise ValueError(f"jpeg_quality must be in [1, 100], got {jpeg_quality}")
        if trajectory_period_ns < 0 or trail_points < 2 or spacing_m < 0:
            raise ValueError("trajectory_period_ns >= 0, trail_points >= 2 and spacing_m >= 0 are required")
        self.scene = scene or Scene()
        self.jpeg_quality = jpeg_quality
        self.trajectory_period_ns = trajectory_period_ns
        self._estimate = _Trail(trail_points, spacing_m)
        self._truth = _Trail(trail_points, spacing_m)
        self._started = False
        self._frames: list[str] = []
        self._trajectory_sent_ns: int | None = None
        self._trajectory_dirty = False
        self._last_stamp_ns = 0

    def convert(self, message: Message, log_time_ns: int) -> list[FoxgloveMessage]:
        """The Foxglove messages that go with ``message`` (recorded at ``log_time_ns``), possibly none."""
        out: list[FoxgloveMessage] = []
        stamp = message.stamp_ns
        self._last_stamp_ns = stamp
        if not self._started:
            self._started = True
            if self.scene.beacons or self.scene.goal is not None:
                out.append(FoxgloveMessage(TOPIC_LANDMARK, SCENE_UPDATE, landmark_update(self.scene, stamp), stamp))
        if isinstance(message, CameraFrame):
            image = compressed_image(message, jpeg_quality=self.jpeg_quality)
            out.append(FoxgloveMessage(TOPIC_IMAGE, COMPRESSED_IMAGE, image, message.capture_stamp_ns or stamp))
        elif isinstance(message, PoseEstimate):
            transform = pose_transform(message)
            if transform is not None:
                assert message.x_m is not None and message.y_m is not None  # pose_transform checked
                out += self._transform(TOPIC_POSE_ESTIMATE, ESTIMATE_FRAME, transform, stamp)
                self._trajectory_dirty |= self._estimate.add(message.x_m, message.y_m)
        elif isinstance(message, SimTruth):
            out += self._transform(TOPIC_POSE_TRUTH, TRUTH_FRAME, truth_transform(message), stamp)
            self._trajectory_dirty |= self._truth.add(message.x_m, message.y_m)
        elif isinstance(message, ControllerState) and message.goal is not None:
            goal = (float(message.goal[0]), float(message.goal[1]), float(message.goal[2]))
            if goal != self.scene.goal:
                self.scene = Scene(beacons=self.scene.beacons, goal=goal)
                out.append(FoxgloveMessage(TOPIC_LANDMARK, SCENE_UPDATE, landmark_update(self.scene, stamp), stamp))
        if self._trajectory_dirty and (
            self._trajectory_sent_ns is None or log_time_ns - self._trajectory_sent_ns >= self.trajectory_period_ns
        ):
            update = self._trajectory(stamp)
            if update is not None:
                out.append(update)
                self._trajectory_sent_ns = log_time_ns
        return out

    def finish(self) -> list[FoxgloveMessage]:
        """The trajectory update still owed (points came after the last one sent), or nothing."""
        update = self._trajectory(self._last_stamp_ns) if self._trajectory_dirty else None
        return [] if update is None else [update]

    def _transform(self, topic: str, frame: str, transform: Json, stamp_ns: int) -> list[FoxgloveMessage]:
        out = [FoxgloveMessage(topic, FRAME_TRANSFORM, transform, stamp_ns)]
        if frame not in self._frames:
            self._frames.append(frame)
            out.append(FoxgloveMessage(TOPIC_ROBOT, SCENE_UPDATE, robot_update(self._frames, stamp_ns), stamp_ns))
        return out

    def _trajectory(self, stamp_ns: int) -> FoxgloveMessage | None:
        update = trajectory_update(list(self._estimate.points), list(self._truth.points), stamp_ns)
        if not update["entities"]:
            return None  # not two points of any trajectory yet
        self._trajectory_dirty = False
        return FoxgloveMessage(TOPIC_TRAJECTORY, SCENE_UPDATE, update, stamp_ns)


# --- validation ----------------------------------------------------------------------------------------------------

_ANNOTATIONS = frozenset({"title", "description", "$comment", "$schema", "$id", "default", "examples"})
_ASSERTIONS = frozenset(
    {"type", "properties", "required", "additionalProperties", "items", "enum", "const", "oneOf", "minimum",
     "maximum", "contentEncoding"}
)  # fmt: skip


def _type_ok(value: Any, name: str) -> bool:
    if name == "object":
        return isinstance(value, dict)
    if name == "array":
        return isinstance(value, list)
    if name == "string":
        return isinstance(value, str)
    if name == "boolean":
        return isinstance(value, bool)
    if name == "null":
        return value is None
    if isinstance(value, bool):
        return False
    if name == "integer":
        return isinstance(value, int) or (isinstance(value, float) and value.is_integer())
    if name == "number":
        return isinstance(value, int | float) and math.isfinite(value)
    raise FoxgloveSchemaError(f"schema type {name!r} is not JSON Schema")


def schema_errors(document: Any, schema: Json, *, complete: bool = False, path: str = "$") -> Iterator[str]:
    """Every way ``document`` fails ``schema``, as ``"<path>: <problem>"`` strings (none if it is valid).

    The subset of JSON Schema that Foxglove's schemas use: ``type``, ``properties``, ``required``,
    ``additionalProperties``, ``items`` (one schema), ``enum``, ``const``, ``oneOf``, ``minimum``, ``maximum``,
    ``contentEncoding: base64`` (the string must decode); annotations are ignored; any other keyword raises
    FoxgloveSchemaError (it would be ignored silently otherwise). ``complete``: also require every property a
    schema lists and no other (Foxglove's schemas require none; the recorder's messages set them all).
    """
    unknown = set(schema) - _ANNOTATIONS - _ASSERTIONS
    if unknown:
        raise FoxgloveSchemaError(f"{path}: schema keyword(s) {sorted(unknown)} outside the supported subset")
    if "type" in schema:
        names = schema["type"] if isinstance(schema["type"], list) else [schema["type"]]
        if not any(_type_ok(document, n) for n in names):
            yield f"{path}: expected {' or '.join(names)}, got {type(document).__name__} {document!r:.60}"
            return
    if "const" in schema and not _json_equal(document, schema["const"]):
        yield f"{path}: expected {schema['const']!r}, got {document!r:.60}"
    if "enum" in schema and not any(_json_equal(document, v) for v in schema["enum"]):
        yield f"{path}: {document!r:.60} is not one of {schema['enum']!r}"
    if "oneOf" in schema:
        matches = sum(1 for s in schema["oneOf"] if not any(schema_errors(document, s, complete=complete, path=path)))
        if matches != 1:
            yield f"{path}: {document!r:.60} matches {matches} of the oneOf alternatives, expected exactly 1"
    if isinstance(document, int | float) and not isinstance(document, bool):
        if "minimum" in schema and document < schema["minimum"]:
            yield f"{path}: {document} < minimum {schema['minimum']}"
        if "maximum" in schema and document > schema["maximum"]:
            yield f"{path}: {document} > maximum {schema['maximum']}"
    if isinstance(document, str) and schema.get("contentEncoding") == "base64":
        try:
            base64.b64decode(document, validate=True)
        except (binascii.Error, ValueError):
            yield f"{path}: not base64"
    if isinstance(document, dict):
        properties: Json = schema.get("properties", {})
        required = set(schema.get("required", ()))
        if complete:
            required |= set(properties)
        for name in sorted(required - set(document)):
            yield f"{path}: missing property {name!r}"
        extra = schema.get("additionalProperties", not complete or not properties)
        for name, value in document.items():
            if name in properties:
                yield from schema_errors(value, properties[name], complete=complete, path=f"{path}.{name}")
            elif extra is False:
                yield f"{path}: property {name!r} not in the schema"
            elif isinstance(extra, dict):
                yield from schema_errors(value, extra, complete=complete, path=f"{path}.{name}")
    if isinstance(document, list) and isinstance(schema.get("items"), dict):
        for i, item in enumerate(document):
            yield from schema_errors(item, schema["items"], complete=complete, path=f"{path}[{i}]")


def _json_equal(a: Any, b: Any) -> bool:
    if isinstance(a, bool) or isinstance(b, bool):
        return type(a) is type(b) and a == b
    return bool(a == b)


def validate(document: Any, schema: Json, *, complete: bool = False) -> None:
    """Raise FoxgloveSchemaError (the first problem, with its path) if ``document`` does not match ``schema``."""
    for problem in schema_errors(document, schema, complete=complete):
        raise FoxgloveSchemaError(f"{schema.get('title', 'schema')}: {problem}")
