"""From blob centroids to bearings: lens correction, roll correction (eqs. 57–59) and eq. 58.

Conventions (``docs/paper-corrections.md``): OpenCV's normalised x_n is positive to the right, the paper's ι
positive to the left, so for a level camera looking along body +y: ζ = π/2 − arctan(x_n); beacons 1, 2, 3
appear left to right with ζ₁ > ζ₂ > ζ₃.

Roll correction. The three beacons stand on the ground with their mid-heights at the camera's height, so
for a level camera their centroids lie on the horizon line y_n = 0; a roll of the camera about its optical
axis turns that line about the principal point. Eq. 59 fits the line's slope (the least-squares slope of
Y on X; the paper's δ, here ``roll_slope``):

    roll_slope = (ΣX ΣY − 3 ΣXY) / ((ΣX)² − 3 ΣX²)

and eq. 57 takes each beacon's coordinate along that line. The paper prints ι = (X + δY)/(1 + δ²), which it
calls a simplified expression: for points on a line through the origin turned by ε (δ = tan ε) it gives
x·cos ε instead of x, a relative error 1 − cos ε (0.4 % at 5°). The exact coordinate along the line is
(X + δY)/√(1 + δ²); ``formula="exact"`` (the default) uses it, ``formula="paper"`` the printed one. With a
level camera (δ = 0) both are the identity.

Pitch (optional, ``pitch_compensation``): after the roll correction the beacons sit on a horizontal line at
height c = mean(−δX + Y)/√(1 + δ²); if (and only if) the beacons' mid-heights equal the camera's height, c
is the image of the horizon and tan(pitch) = c, and the bearing of a point on that line is
arctan(ι / √(1 + c²)). Off by default: it is only right under that assumption.
"""

from __future__ import annotations

import math
from typing import Literal

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-10)


def undistort_to_normalised(centroids_px: ArrayLike, camera_matrix: ArrayLike, dist_coeffs: ArrayLike) -> FloatArray:
    """Pixel centroids (N, 2) → ideal normalised image coordinates (N, 2) (metres on a plane 1 m away).

    Iterates to convergence (OpenCV's default of 5 fixed iterations leaves errors near the corners).
    """
    pts = np.asarray(centroids_px, dtype=np.float64).reshape(-1, 1, 2)
    out = cv2.undistortPoints(pts, np.asarray(camera_matrix, dtype=np.float64),
                              np.asarray(dist_coeffs, dtype=np.float64), criteria=_UNDISTORT_CRITERIA)
    return np.asarray(out, dtype=np.float64).reshape(-1, 2)


def roll_slope(x: ArrayLike, y: ArrayLike) -> float:
    """Eq. 59: the slope of the line fitted to the beacons' normalised centroids. NaN if X is degenerate."""
    xx = np.asarray(x, dtype=float)
    yy = np.asarray(y, dtype=float)
    n = len(xx)
    den = xx.sum() ** 2 - n * (xx * xx).sum()
    if abs(den) < 1e-12:
        return math.nan
    return float((xx.sum() * yy.sum() - n * (xx * yy).sum()) / den)


def roll_correct(
    x: ArrayLike, y: ArrayLike, slope: float, formula: Literal["exact", "paper"] = "exact"
) -> FloatArray:
    """Eq. 57: each point's coordinate along the fitted line (OpenCV sign: positive to the right)."""
    xx = np.asarray(x, dtype=float)
    yy = np.asarray(y, dtype=float)
    num = xx + slope * yy
    if formula == "exact":
        return num / math.sqrt(1.0 + slope * slope)
    if formula == "paper":
        return num / (1.0 + slope * slope)
    raise ValueError(f"roll_correct: formula must be 'exact' or 'paper', got {formula!r}")


def line_offset(x: ArrayLike, y: ArrayLike, slope: float) -> FloatArray:
    """Signed distance of each point from the line through the origin with this slope (normalised units)."""
    xx = np.asarray(x, dtype=float)
    yy = np.asarray(y, dtype=float)
    return (yy - slope * xx) / math.sqrt(1.0 + slope * slope)


def bearings_from_iota(iota_right: ArrayLike) -> FloatArray:
    """Eq. 58 in our convention: ζ = π/2 − arctan(x), x the corrected coordinate positive to the right."""
    return np.asarray(np.pi / 2 - np.arctan(np.asarray(iota_right, dtype=np.float64)), dtype=np.float64)


def bearings_from_normalised(
    xn: ArrayLike, *, formula: Literal["exact", "paper"] = "exact", pitch_compensation: bool = False
) -> tuple[FloatArray, float, float]:
    """Normalised centroids (3, 2) of beacons 1, 2, 3 → (ζ (3,), roll_slope, horizon offset c).

    Returns NaN bearings if the fit is degenerate (all X equal).
    """
    p = np.asarray(xn, dtype=float).reshape(-1, 2)
    slope = roll_slope(p[:, 0], p[:, 1])
    if not math.isfinite(slope):
        return np.full(len(p), np.nan), slope, math.nan
    iota = roll_correct(p[:, 0], p[:, 1], slope, formula)
    c = float(line_offset(p[:, 0], p[:, 1], slope).mean())
    if pitch_compensation:
        iota = iota / math.sqrt(1.0 + c * c)
    return bearings_from_iota(iota), slope, c


def coarse_bearings(centroids_px: ArrayLike, camera_matrix: ArrayLike, dist_coeffs: ArrayLike) -> FloatArray:
    """Per-beacon bearings (N,) from pixel centroids (N, 2), NaN where a centroid is NaN (beacon not found).

    Eq. 58 on each beacon's own undistorted image column, without the roll correction of eq. 57 (which needs all
    three): accurate to the roll angle's second order, enough to tell where a partly seen landmark lies.
    """
    c = np.asarray(centroids_px, dtype=np.float64).reshape(-1, 2)
    out = np.full(len(c), np.nan)
    ok = np.isfinite(c).all(axis=1)
    if ok.any():
        xn = undistort_to_normalised(c[ok], camera_matrix, dist_coeffs)
        out[ok] = bearings_from_iota(xn[:, 0])
    return out
