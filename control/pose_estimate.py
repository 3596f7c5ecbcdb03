"""Pose estimation: one bearings message → the PoseEstimate fields (the inverse camera map, eqs. 3–7).

A pose is valid only when it comes from fresh, OK bearings that a pose produces; otherwise the fields say
*invalid, without numbers*, and ``status`` says why — never the last good pose again, never an extrapolation:

==================  ===================================================================================
``OK``              valid: (x, y, θ) in the world frame
``STALE_BEARINGS``  the bearings are older than the allowed age when used
``NOT_INVERTIBLE``  OK bearings that no pose produces (obstacle set Θ = 0, r ≤ 0, rays away from the beacons)
*vision's status*   the bearings were not OK: their status is passed on (``MISSING_BEACON``, ``STALE_FRAME``…)
==================  ===================================================================================

Pure (the clock reading is passed in): the pose process, the lockstep twin and replay all call :func:`estimate`.
"""

from __future__ import annotations

import math
from typing import Any, Protocol

from control.camera_map import Landmark, inverse_camera_map
from control.errors import ControlError

STATUS_OK = "OK"
STALE_BEARINGS = "STALE_BEARINGS"
NOT_INVERTIBLE = "NOT_INVERTIBLE"


class BearingsLike(Protocol):
    """The fields of a bearings message the control cores read (``runtime.messages.Bearings`` has them)."""

    @property
    def seq(self) -> int: ...
    @property
    def stamp_ns(self) -> int: ...
    @property
    def status(self) -> str: ...
    @property
    def zeta(self) -> tuple[float, float, float] | None: ...
    @property
    def seen_zeta(self) -> tuple[float | None, float | None, float | None]: ...
    @property
    def frame_stamp_ns(self) -> int: ...
    @property
    def replayed(self) -> bool: ...


def invalid(status: str, bearings: BearingsLike | None) -> dict[str, Any]:
    """An invalid PoseEstimate payload that refers to ``bearings`` (the last seen, if any)."""
    return {
        "valid": False,
        "status": status,
        "bearings_seq": bearings.seq if bearings else 0,
        "bearings_stamp_ns": bearings.stamp_ns if bearings else 0,
        "frame_stamp_ns": bearings.frame_stamp_ns if bearings else 0,
        "replayed": bearings.replayed if bearings else False,
    }


def estimate(bearings: BearingsLike, landmark: Landmark, now_ns: int, max_age_s: float) -> dict[str, Any]:
    """The PoseEstimate payload for one Bearings message (pure but for the clock reading passed in)."""
    if now_ns - bearings.stamp_ns > max_age_s * 1e9:
        return invalid(STALE_BEARINGS, bearings)
    if bearings.status != STATUS_OK or bearings.zeta is None:
        return invalid(bearings.status, bearings)
    try:
        x, y, theta = (float(v) for v in inverse_camera_map(bearings.zeta, landmark))
    except ControlError:
        return invalid(NOT_INVERTIBLE, bearings)
    if not all(math.isfinite(v) for v in (x, y, theta)):
        return invalid(NOT_INVERTIBLE, bearings)
    return {
        "valid": True,
        "status": STATUS_OK,
        "x_m": x,
        "y_m": y,
        "theta_rad": theta,
        "bearings_seq": bearings.seq,
        "bearings_stamp_ns": bearings.stamp_ns,
        "frame_stamp_ns": bearings.frame_stamp_ns,
        "replayed": bearings.replayed,
    }
