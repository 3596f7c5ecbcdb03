"""The simulator's ground truth as the SimTruth message's fields (pure): pose, pitch and roll, gait speeds, and
whether each beacon's centre projects inside the camera's image. The sim-robot process and the lockstep twin
both call :func:`truth_fields`; only tests, telemetry and the simulated camera read it, never the control path.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sim_backend.camera_model import CameraModel
from sim_backend.motor_stack import TruthSample


def beacons_visible(
    camera: CameraModel, beacons_w: np.ndarray, pose: tuple[float, float, float], pitch_rad: float, roll_rad: float
) -> tuple[bool, bool, bool]:
    """Per beacon: its centre projects inside the image, in front of the camera (pure)."""
    px, depth = camera.project_world(beacons_w, pose, roll_rad, pitch_rad)
    w, h = camera.size
    inside = (
        np.isfinite(px).all(axis=1)
        & (depth > 0)
        & (px[:, 0] >= 0) & (px[:, 0] <= w - 1)
        & (px[:, 1] >= 0) & (px[:, 1] <= h - 1)
    )
    a, b, c = (bool(v) for v in inside)
    return a, b, c


def truth_fields(sample: TruthSample, camera: CameraModel, beacons_w: np.ndarray) -> dict[str, Any]:
    """The SimTruth payload for one twin truth sample (pure)."""
    r = sample.robot
    pose = (r.x_m, r.y_m, r.theta_rad)
    return {
        "x_m": r.x_m,
        "y_m": r.y_m,
        "theta_rad": r.theta_rad,
        "pitch_rad": r.pitch_rad,
        "roll_rad": r.roll_rad,
        "forward_mps": r.forward_mps,
        "turn_radps": r.turn_radps,
        "visible": beacons_visible(camera, beacons_w, pose, r.pitch_rad, r.roll_rad),
        "sim_time_s": max(0.0, r.t_s),
    }
