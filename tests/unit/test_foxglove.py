"""rhex-servo messages → Foxglove's schemas (runtime/foxglove.py), each checked against Foxglove's published schema.

No recorder here: each conversion is built from sample messages and validated against the shipped copy of
Foxglove's JSON Schema (runtime/foxglove_schemas/), with every property the schema lists required
(``complete``: Foxglove's schemas require none, so a misspelt or forgotten field would pass otherwise). The axis
convention is checked against the simulator's own kinematics (sim_backend.robot_model.integrate_unicycle).
The recorder's Foxglove channels are tested in tests/unit/test_recording.py.
"""

from __future__ import annotations

import base64
import copy
import itertools
import json
import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from runtime import foxglove as fg
from runtime.config import default_config
from runtime.messages import CameraFrame, ControllerState, Health, PoseEstimate, SimTruth
from runtime.processes.wiring import beacon_points
from sim_backend.robot_model import integrate_unicycle

REPO = Path(__file__).resolve().parents[2]
H: dict[str, Any] = {"source": "test", "seq": 3, "stamp_ns": 5_000_000_123, "epoch_ns": 5}
THETAS = (0.0, 0.3, -0.7, 0.5 * math.pi, -0.5 * math.pi, 2.5, math.pi, -3.0)


def _image(width: int = 64, height: int = 48) -> np.ndarray:
    """A smooth BGR test image (JPEG keeps it close) with a distinct colour per channel."""
    u, v = np.meshgrid(np.arange(width), np.arange(height))
    return np.stack([4 * u % 256, 5 * v % 256, (2 * u + 3 * v) % 256], axis=-1).astype(np.uint8)


def _frame(width: int = 64, height: int = 48) -> CameraFrame:
    return CameraFrame(**H, width=width, height=height, capture_stamp_ns=4_999_000_000,
                       data=_image(width, height).tobytes())  # fmt: skip


def _pose(theta: float = 0.3, *, valid: bool = True, x: float = 0.1, y: float = -1.2) -> PoseEstimate:
    if not valid:
        return PoseEstimate(**H, valid=False, status="stale_bearings", bearings_seq=7, bearings_stamp_ns=998,
                            frame_stamp_ns=4_990_000_000)  # fmt: skip
    return PoseEstimate(**H, valid=True, status="OK", x_m=x, y_m=y, theta_rad=theta, bearings_seq=7,
                        bearings_stamp_ns=998, frame_stamp_ns=4_990_000_000)  # fmt: skip


def _truth(theta: float = 0.15, x: float = 0.4, y: float = -2.4, stamp_ns: int = 5_000_000_123) -> SimTruth:
    return SimTruth(**{**H, "stamp_ns": stamp_ns}, x_m=x, y_m=y, theta_rad=theta, visible=(True, True, False))


def _check(document: dict[str, Any], name: str) -> None:
    """``document`` is valid JSON of Foxglove's schema ``name``, complete, and survives a JSON round trip."""
    schema = fg.schema(name)
    assert schema["title"] == name
    fg.validate(document, schema, complete=True)
    assert json.loads(json.dumps(document)) == document  # plain JSON: no numpy scalars, no bytes


# --- the shipped schemas and the validator ----------------------------------------------------------------------


def _keywords(schema: Any) -> set[str]:
    found: set[str] = set()
    if isinstance(schema, dict):
        for k, v in schema.items():
            found.add(k)
            if k == "properties":
                for sub in v.values():
                    found |= _keywords(sub)
            elif k in ("items", "additionalProperties"):
                found |= _keywords(v)
            elif k == "oneOf":
                for sub in v:
                    found |= _keywords(sub)
    return found


@pytest.mark.parametrize("name", fg.SCHEMA_NAMES)
def test_the_shipped_schemas_are_foxgloves_and_in_the_validators_subset(name: str) -> None:
    data = fg.schema_data(name)
    assert data == (REPO / "runtime" / "foxglove_schemas" / f"{name.removeprefix('foxglove.')}.json").read_bytes()
    schema = json.loads(data)
    assert schema["title"] == name and schema["type"] == "object"
    assert "foxglove" in schema["$comment"]
    unsupported = _keywords(schema) - fg._ANNOTATIONS - fg._ASSERTIONS
    assert not unsupported  # every keyword the schema uses is applied or is an annotation
    assert set(fg.TOPICS.values()) == set(fg.SCHEMA_NAMES)


def test_the_validator_catches_what_the_schemas_state() -> None:
    transform = fg.frame_transform(1.0, 2.0, 0.5, 3_000_000_007, fg.TRUTH_FRAME)
    schema = fg.schema(fg.FRAME_TRANSFORM)
    fg.validate(transform, schema, complete=True)

    def broken(path: tuple[str, ...], value: Any) -> dict[str, Any]:
        doc = copy.deepcopy(transform)
        target = doc
        for p in path[:-1]:
            target = target[p]
        target[path[-1]] = value
        return doc

    cases = [
        (broken(("timestamp", "nsec"), 1_000_000_000), "maximum"),
        (broken(("timestamp", "sec"), -1), "minimum"),
        (broken(("timestamp", "sec"), 1.5), "integer"),
        (broken(("timestamp", "sec"), True), "integer"),  # a JSON boolean is not an integer
        (broken(("rotation", "w"), "1"), "number"),
        (broken(("child_frame_id",), 5), "string"),
        (broken(("translation",), [1, 2, 0]), "object"),
    ]
    for doc, words in cases:
        with pytest.raises(fg.FoxgloveSchemaError, match=words):
            fg.validate(doc, schema)
    missing = copy.deepcopy(transform)
    del missing["rotation"]["w"]
    fg.validate(missing, schema)  # Foxglove's schemas require nothing...
    with pytest.raises(fg.FoxgloveSchemaError, match="missing property 'w'"):
        fg.validate(missing, schema, complete=True)  # ...the recorder's messages set everything
    typo = {**transform, "child_frame": "x"}
    with pytest.raises(fg.FoxgloveSchemaError, match="child_frame"):
        fg.validate(typo, schema, complete=True)

    update = fg.trajectory_update([(0.0, 0.0), (1.0, 1.0)], [], 1)
    update["entities"][0]["lines"][0]["type"] = 7  # LineType is oneOf const 0, 1, 2
    with pytest.raises(fg.FoxgloveSchemaError, match="oneOf"):
        fg.validate(update, fg.schema(fg.SCENE_UPDATE))
    image = fg.compressed_image(_frame())
    with pytest.raises(fg.FoxgloveSchemaError, match="base64"):
        fg.validate({**image, "data": "not base64!"}, fg.schema(fg.COMPRESSED_IMAGE))
    with pytest.raises(fg.FoxgloveSchemaError, match="not one of"):
        fg.validate("c", {"enum": ["a", "b"]})
    with pytest.raises(fg.FoxgloveSchemaError, match="missing property 'a'"):
        fg.validate({}, {"type": "object", "required": ["a"]})
    with pytest.raises(fg.FoxgloveSchemaError, match="outside the supported subset"):
        fg.validate("abc", {"type": "string", "pattern": "^a"})  # not silently ignored


def test_timestamps() -> None:
    assert fg.timestamp(0) == {"sec": 0, "nsec": 0}
    assert fg.timestamp(5_000_000_123) == {"sec": 5, "nsec": 123}
    assert fg.timestamp(2**64 - 1) == {"sec": (2**64 - 1) // 10**9, "nsec": (2**64 - 1) % 10**9}
    with pytest.raises(ValueError, match="negative"):
        fg.timestamp(-1)


# --- conversions --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("width", "height"), [(64, 48), (640, 480), (5, 3)])
def test_a_frame_is_a_jpeg_compressed_image_of_its_size(width: int, height: int) -> None:
    frame = _frame(width, height)
    image = fg.compressed_image(frame)
    _check(image, fg.COMPRESSED_IMAGE)
    assert image["format"] == "jpeg" and image["frame_id"] == "camera"
    assert image["timestamp"] == fg.timestamp(frame.capture_stamp_ns)
    jpeg = base64.b64decode(image["data"])
    assert jpeg[:2] == b"\xff\xd8"  # JPEG SOI marker
    decoded = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert decoded is not None and decoded.shape == (height, width, 3)
    original = np.frombuffer(frame.data, np.uint8).reshape(height, width, 3).astype(float)
    if width >= 64:  # the channels are not swapped and the image is the frame's (JPEG is lossy)
        assert np.abs(decoded.astype(float) - original).mean() < 6.0


def test_a_frame_of_the_wrong_size_is_refused() -> None:
    frame = _frame()
    with pytest.raises(ValueError, match="bytes"):
        fg.compressed_image(CameraFrame(**H, width=64, height=47, capture_stamp_ns=1, data=frame.data))


@pytest.mark.parametrize("theta", THETAS)
def test_the_transform_maps_body_forward_to_the_robots_heading(theta: float) -> None:
    pose = _pose(theta)
    transform = fg.pose_transform(pose)
    assert transform is not None
    _check(transform, fg.FRAME_TRANSFORM)
    assert transform["parent_frame_id"] == "world" and transform["child_frame_id"] == "base_estimate"
    assert transform["translation"] == {"x": 0.1, "y": -1.2, "z": 0.0}
    assert transform["timestamp"] == fg.timestamp(pose.frame_stamp_ns)  # the instant the pose describes
    q = transform["rotation"]
    assert q["x"] == q["y"] == 0.0 and math.isclose(q["z"] ** 2 + q["w"] ** 2, 1.0)
    forward = fg.rotate(q, fg.BODY_FORWARD)
    assert forward == pytest.approx((-math.sin(theta), math.cos(theta), 0.0), abs=1e-12)
    # where the simulator moves the robot when it walks forward from this pose
    x1, y1, _ = integrate_unicycle(0.1, -1.2, theta, 0.2, 0.0, 0.5)
    walked = np.array([x1 - 0.1, y1 + 1.2]) / 0.1
    assert walked == pytest.approx(forward[:2], abs=1e-12)
    right = fg.rotate(q, (1.0, 0.0, 0.0))  # body +x is the robot's right, body +z is up
    assert right[0] * forward[1] - right[1] * forward[0] == pytest.approx(1.0)  # right × forward = +z
    assert fg.rotate(q, (0.0, 0.0, 1.0)) == pytest.approx((0.0, 0.0, 1.0))


def test_heading_zero_faces_plus_y_and_a_quarter_turn_faces_minus_x() -> None:
    assert fg.rotate(fg.frame_transform(0, 0, 0.0, 1, "b")["rotation"], fg.BODY_FORWARD) == pytest.approx((0, 1, 0))
    quarter = fg.frame_transform(0, 0, 0.5 * math.pi, 1, "b")["rotation"]
    assert fg.rotate(quarter, fg.BODY_FORWARD) == pytest.approx((-1, 0, 0), abs=1e-12)


def test_invalid_poses_have_no_transform_and_truth_has_its_own_frame() -> None:
    assert fg.pose_transform(_pose(valid=False)) is None
    truth = _truth(theta=-2.0)
    transform = fg.truth_transform(truth)
    _check(transform, fg.FRAME_TRANSFORM)
    assert transform["child_frame_id"] == "base_truth" and transform["timestamp"] == fg.timestamp(truth.stamp_ns)
    assert fg.rotate(transform["rotation"], fg.BODY_FORWARD) == pytest.approx(fg.heading(-2.0), abs=1e-12)
    with pytest.raises(ValueError, match="non-finite"):
        fg.frame_transform(0.0, float("nan"), 0.0, 1, "b")


def test_the_landmark_scene_has_the_configured_beacons_and_goal() -> None:
    cfg = default_config()
    scene = fg.scene_for(cfg)
    update = fg.landmark_update(scene, 7_000_000_000)
    _check(update, fg.SCENE_UPDATE)
    entities = {e["id"]: e for e in update["entities"]}
    assert set(entities) == {"beacons", "goal"}
    beacons = entities["beacons"]
    assert beacons["frame_id"] == "world" and beacons["timestamp"] == {"sec": 7, "nsec": 0}
    cylinders = beacons["cylinders"]
    points = beacon_points(cfg)
    lm = cfg.landmark
    assert len(cylinders) == 3
    for cylinder, point, bgr in zip(cylinders, points, lm.beacon_colors_bgr, strict=True):
        p = cylinder["pose"]["position"]
        assert (p["x"], p["y"], p["z"]) == pytest.approx(tuple(point))
        assert cylinder["size"] == pytest.approx({"x": 2 * lm.beacon_radius_m, "y": 2 * lm.beacon_radius_m,
                                                  "z": 2 * lm.beacon_height_m})  # fmt: skip
        colour = cylinder["color"]
        assert (colour["r"], colour["g"], colour["b"]) == pytest.approx((bgr[2] / 255, bgr[1] / 255, bgr[0] / 255))
    assert cylinders[0]["color"]["r"] == 1.0 and cylinders[2]["color"]["b"] == 1.0  # b1 red, b3 blue
    assert [t["text"] for t in beacons["texts"]] == ["b1", "b2", "b3"]
    (arrow,) = entities["goal"]["arrows"]
    gx, gy, gt = cfg.supervisor.goal
    assert arrow["pose"]["position"] == {"x": gx, "y": gy, "z": 0.0}
    # an arrow points along its +x: it must point where a robot at the goal faces
    assert fg.rotate(arrow["pose"]["orientation"], (1.0, 0.0, 0.0)) == pytest.approx(fg.heading(gt), abs=1e-12)
    turned = fg.landmark_update(fg.Scene(goal=(1.0, 2.0, 0.8)), 1)
    assert [e["id"] for e in turned["entities"]] == ["goal"]
    direction = fg.rotate(turned["entities"][0]["arrows"][0]["pose"]["orientation"], (1.0, 0.0, 0.0))
    assert direction == pytest.approx(fg.heading(0.8), abs=1e-12)


def test_robot_arrows_point_along_body_forward() -> None:
    update = fg.robot_update([fg.ESTIMATE_FRAME, fg.TRUTH_FRAME], 1)
    _check(update, fg.SCENE_UPDATE)
    for entity, frame in zip(update["entities"], (fg.ESTIMATE_FRAME, fg.TRUTH_FRAME), strict=True):
        assert entity["frame_id"] == frame and entity["frame_locked"] is True
        (arrow,) = entity["arrows"]
        assert fg.rotate(arrow["pose"]["orientation"], (1.0, 0.0, 0.0)) == pytest.approx(fg.BODY_FORWARD, abs=1e-12)


def test_the_trajectory_is_a_line_strip_on_the_ground() -> None:
    estimate = [(0.0, -2.0), (0.1, -1.9), (0.2, -1.7)]
    update = fg.trajectory_update(estimate, [(1.0, 1.0)], 3)
    _check(update, fg.SCENE_UPDATE)
    (entity,) = update["entities"]  # the truth has a single point: no strip yet
    assert entity["id"] == "trajectory/estimate" and entity["frame_id"] == "world"
    (line,) = entity["lines"]
    assert line["type"] == 0  # LINE_STRIP
    assert [(p["x"], p["y"], p["z"]) for p in line["points"]] == [(x, y, 0.0) for x, y in estimate]


# --- the converter ------------------------------------------------------------------------------------------------


def test_the_converter_over_a_run() -> None:
    cfg = default_config()
    converter = fg.FoxgloveConverter(fg.scene_for(cfg))
    out: list[tuple[int, fg.FoxgloveMessage]] = []
    health = Health(**H, process="vision", state="running", healthy=True, uptime_s=1.0)
    out += [(0, m) for m in converter.convert(health, 1_000_000_000)]
    assert [m.topic for _, m in out] == [fg.TOPIC_LANDMARK]  # the scene comes with the first message
    for i in range(100):  # 5 s at 20 Hz: walking along +y
        t = 1_000_000_000 + i * 50_000_000
        truth = _truth(theta=0.0, x=0.0, y=-2.0 + 0.01 * i, stamp_ns=t)
        out += [(t, m) for m in converter.convert(truth, t)]
        pose = _pose(0.01, valid=i % 10 != 3, x=0.001, y=-2.0 + 0.01 * i)
        out += [(t, m) for m in converter.convert(pose, t)]
        if i % 30 == 0:
            out += [(t, m) for m in converter.convert(_frame(), t)]
    goal = ControllerState(**H, mode="f2", u_forward_mps=0.1, u_turn_radps=0.0, goal=(0.5, -1.0, 0.2))
    out += [(9, m) for m in converter.convert(goal, 6_000_000_000)]
    out += [(10, m) for m in converter.convert(goal, 6_000_000_001)]  # the same goal: not re-sent
    final = converter.finish()
    for _, m in out + [(11, m) for m in final]:
        assert fg.TOPICS[m.topic] == m.schema_name
        _check(m.document, m.schema_name)
    topics = [m.topic for _, m in out]
    assert topics.count(fg.TOPIC_IMAGE) == 4
    assert topics.count(fg.TOPIC_POSE_TRUTH) == 100 and topics.count(fg.TOPIC_POSE_ESTIMATE) == 90
    assert topics.count(fg.TOPIC_ROBOT) == 2  # on the first transform of each base frame
    last_robot = [m for _, m in out if m.topic == fg.TOPIC_ROBOT][-1]
    assert {e["id"] for e in last_robot.document["entities"]} == {"forward/base_truth", "forward/base_estimate"}
    trajectory_times = [t for t, m in out if m.topic == fg.TOPIC_TRAJECTORY]
    assert 4 <= len(trajectory_times) <= 6  # ≤ 1 Hz over 5 s
    assert all(b - a >= fg.TRAJECTORY_PERIOD_NS for a, b in itertools.pairwise(trajectory_times))
    landmarks = [m for _, m in out if m.topic == fg.TOPIC_LANDMARK]
    assert len(landmarks) == 2  # at the start, and once for the new goal (whole: beacons and goal)
    assert {e["id"] for e in landmarks[1].document["entities"]} == {"beacons", "goal"}
    assert landmarks[1].document["entities"][1]["arrows"][0]["pose"]["position"] == {"x": 0.5, "y": -1.0, "z": 0.0}
    (last,) = final
    strips = {e["id"]: e["lines"][0]["points"] for e in last.document["entities"]}
    assert len(strips["trajectory/truth"]) == 100  # 1 cm apart: every point kept
    assert strips["trajectory/truth"][-1] == {"x": 0.0, "y": pytest.approx(-2.0 + 0.99), "z": 0.0}
    assert len(strips["trajectory/estimate"]) == 90
    assert converter.finish() == []  # nothing new since


def test_the_trail_is_bounded_and_skips_close_points() -> None:
    converter = fg.FoxgloveConverter(trail_points=10, spacing_m=0.05, trajectory_period_ns=0)
    last: fg.FoxgloveMessage | None = None
    for i in range(60):
        for m in converter.convert(_truth(x=0.0, y=0.02 * i, stamp_ns=i + 1), i + 1):
            if m.topic == fg.TOPIC_TRAJECTORY:
                last = m
    assert last is not None
    points = last.document["entities"][0]["lines"][0]["points"]
    assert len(points) == 10  # the newest 10 of those ≥ 5 cm apart
    ys = [p["y"] for p in points]
    assert all(b - a >= 0.05 - 1e-12 for a, b in itertools.pairwise(ys)) and ys[-1] > 1.0
    with pytest.raises(ValueError, match="jpeg_quality"):
        fg.FoxgloveConverter(jpeg_quality=0)
