"""The vision pipeline's centroid error, as a statistical model for the bearings level of the twin.

What was measured (``rhex-servo bench bearing-noise``, docs/results/bearing-noise): on frames rendered by the
simulated camera, the pipeline's centroid of a beacon differs in image column from the projection of the
beacon's centre in two ways.

1. **Geometry** (exact, not fitted). A beacon is a vertical cylinder; its silhouette is bounded by the two
   rays tangent to it, at angles β ± δ (δ = asin(R/d)) about the ray to its axis at β. On the image plane
   tan(β + δ) and tan(β − δ) are not symmetric about tan β: the blob's centre lies *outwards* of the
   projection of the axis, by ≈ f·tan β·sec²β·δ² — 0.1 px at the goal for the outer beacons, up to ~0.6 px
   at 1 m. The model places each beacon's centroid at the midpoint of the projections of its two tangent
   points (:func:`silhouette_centre_points`), which removes that bias from the fit below: it explains the
   outer beacons' opposite offsets near the landmark (−0.56 / +0.46 px mean beyond an image radius of 18 px;
   0.1 / 0.06 px left after it) and most of the larger spread there (std 0.41 → 0.25 px).
2. **The pixel grid** (fitted). What remains is a deterministic function of where the blob falls on the
   pixel grid — periodic, with a period of one pixel, in the beacon's image column ``u`` and in its image
   radius ``r`` (moving either by exactly 1 px brings the error back, correlation ≈ 0.8–0.98), gone within
   a fraction of a pixel (correlation ≈ 0.5 after 0.1 px of ``r``, ≈ 0.3 after 0.25 px of ``u``) — and a
   little sensor noise (the same pose rendered with fresh noise moves the centroid by ~0.03 px). So near the
   goal, where a millimetre of motion moves a beacon by a third of a pixel, it neither averages away over
   frames (it is not white) nor stays fixed (it is not a constant bias). Its size depends on the beacon's
   colour (the three colours segment differently against the background: red has the largest spread,
   green and blue leaning have half of it) and on how its edges meet the pixel grid: largest when the
   beacon stands upright in the image (as when the robot stands still), smaller once its axis leans by half
   a pixel or more over the blob's height (the gait's roll and, off the image centre, its pitch).

The model: ``du = bias_b(tilt) + sigma_b(tilt) · F_b(u mod 1, r mod 1) + white``, where ``F_b`` is a random
field of unit variance on the torus, one per beacon, drawn once per run — value noise: independent standard
normal values on a ``CELLS_U × CELLS_R`` lattice, interpolated with smoothstep weights and normalised by the
root of the weights' squares so that the variance is one everywhere, plus (variance share ``fine_share``, 0.2)
the same on a ``FINE_U × FINE_R`` lattice: the measured correlation falls to 0.8 within 0.05 px of column,
faster than one lattice can while keeping 0.24 at 0.25 px (one 4 × 5 lattice gives 0.94 / 0.21; the mixture
0.83 / 0.17). It should matter at the end of a run (walking slowly towards the goal, a beacon moves by ~0.03
px a frame, and the faster the error decorrelates the more of it the fine approach's averaging removes), but
over 300 campaign starts it changed the final error by −0.002 ± 0.016 cm (docs/results/model-agreement).
``white`` is a fresh N(0, noise²) per frame; ``bias_b`` and ``sigma_b`` are per beacon (fitted for the default
landmark's colours: another landmark should re-run the bench). The three beacons' errors are independent
(measured cross-correlations ≤ 0.04 near the goal). The row error (``dv``) is not modelled: through the roll
correction (eq. 57) it moves the bearings by far less than ``du`` does (the bench shows the bearing error is
the column error over the focal length).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from control.checks import check_numbers

FloatArray = NDArray[np.float64]

CELLS_U = 4
"""Lattice cells per pixel of image column: one cell is 0.2 px, where the measured correlation is ≈ 0.5."""
CELLS_R = 5
"""Lattice cells per pixel of image radius: 0.1 px, where the measured correlation is ≈ 0.5."""
FINE_U = 16
"""Cells per pixel of column of the fine lattice: the part of the error that is gone within 0.05 px."""
FINE_R = 20
"""... and per pixel of radius."""


def silhouette_centre_points(camera_xy: ArrayLike, beacons_w: ArrayLike, radius_m: float) -> FloatArray:
    """The two points where the rays from the camera touch each vertical cylinder of radius ``radius_m``
    standing at ``beacons_w`` (N, 3), at the beacons' heights: (2N, 3), beacon i's at rows 2i and 2i + 1.
    The midpoint of their projections is the column centre of the beacon's silhouette (item 1 above); a
    camera inside a cylinder gets NaN points."""
    b = np.asarray(beacons_w, dtype=np.float64).reshape(-1, 3)
    v = np.asarray(camera_xy, dtype=np.float64)[:2] - b[:, :2]
    d = np.hypot(v[:, 0], v[:, 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        a = np.arccos(radius_m / d)  # the tangent point's angle from the direction to the camera
        base = np.arctan2(v[:, 1], v[:, 0])
    ang = np.stack([base + a, base - a], axis=1).reshape(-1)
    out = np.repeat(b, 2, axis=0)
    out[:, 0] += radius_m * np.cos(ang)
    out[:, 1] += radius_m * np.sin(ang)
    return out


def _smoothstep(t: FloatArray) -> FloatArray:
    return t * t * (3.0 - 2.0 * t)


def _value_noise(g: FloatArray, u: FloatArray, r: FloatArray) -> FloatArray:
    """Value noise of unit variance, periodic with 1 px in u and r: the lattice ``g`` (beacons, cells_u, cells_r)
    of standard normals per pixel, interpolated with smoothstep weights and divided by the root of the
    weights' squares; beacon b at (u[b], r[b])."""
    cu, cr = g.shape[1], g.shape[2]
    b = np.arange(len(u))
    su, sr = np.mod(u, 1.0) * cu, np.mod(r, 1.0) * cr
    i0, j0 = np.floor(su).astype(np.int64) % cu, np.floor(sr).astype(np.int64) % cr
    i1, j1 = (i0 + 1) % cu, (j0 + 1) % cr
    wu, wr = _smoothstep(su - np.floor(su)), _smoothstep(sr - np.floor(sr))
    w00, w10, w01, w11 = (1 - wu) * (1 - wr), wu * (1 - wr), (1 - wu) * wr, wu * wr
    num = w00 * g[b, i0, j0] + w10 * g[b, i1, j0] + w01 * g[b, i0, j1] + w11 * g[b, i1, j1]
    return np.asarray(num / np.sqrt(w00**2 + w10**2 + w01**2 + w11**2), dtype=np.float64)


Triple = tuple[float, float, float]


@dataclass(frozen=True)
class CentroidErrorModel:
    """The model's figures, in pixels of image column, per beacon (left to right, the landmark's order);
    ``scale`` multiplies every one (0 switches the model off, the silhouette geometry included).

    Upright (the beacon's vertical edges along pixel columns, as when the robot stands level) the error of
    beacon b has mean ``bias_px[b]`` and std ``sigma_px[b]``; when the edges are tilted across the pixel grid
    (the gait's roll, or pitch seen off the image centre), their quantisation averages along the blob and the
    error falls towards ``tilted_bias_px[b]`` / ``tilted_sigma_px[b]``, as exp(−tilt / ``tilt_scale_px``),
    where the tilt is how far the beacon's axis moves in column from the bottom of its blob to the top (px).
    ``fine_share`` is the share of the field's variance on the fine lattice (0: the coarse one alone).
    The sigmas are the field's alone (the measured std less the white part ``noise_px``, in quadrature). Fit:
    1200 poses (900 uniform over Q, 300 near the goal), rolls 0 … 0.02 rad; docs/results/bearing-noise.
    """

    bias_px: Triple = (0.158, 0.100, 0.029)  # upright: mean error per beacon
    sigma_px: Triple = (0.270, 0.213, 0.223)  # upright: the field's std per beacon
    tilted_bias_px: Triple = (0.111, 0.057, -0.008)  # tilted edges: the mean it falls towards
    tilted_sigma_px: Triple = (0.165, 0.089, 0.083)  # tilted edges: the std it falls towards
    tilt_scale_px: float = 0.45  # ... as exp(−tilt / this)
    noise_px: float = 0.03  # the white part of the error (std)
    fine_share: float = 0.2  # share of the field's variance on the fine lattice
    scale: float = 1.0  # multiplies every figure (0: the model off)

    def __post_init__(self) -> None:
        check_numbers(self, finite=("bias_px", "tilted_bias_px"),
                      nonnegative=("sigma_px", "tilted_sigma_px", "noise_px", "fine_share", "scale"),
                      positive=("tilt_scale_px",))  # fmt: skip
        if self.fine_share > 1:
            raise ValueError(f"CentroidErrorModel.fine_share must lie in [0, 1], got {self.fine_share!r}")
        for name in ("bias_px", "sigma_px", "tilted_bias_px", "tilted_sigma_px"):
            if len(getattr(self, name)) != 3:
                raise ValueError(f"CentroidErrorModel.{name} must hold one figure per beacon (3), "
                                 f"got {getattr(self, name)!r}")  # fmt: skip

    @property
    def off(self) -> bool:
        return self.scale == 0

    def draw(self, rng: np.random.Generator, beacons: int = 3) -> CentroidErrorField:
        """One run's fields (one per beacon), drawn from ``rng``."""
        coarse = rng.standard_normal((beacons, CELLS_U, CELLS_R))
        return CentroidErrorField(self, coarse, rng.standard_normal((beacons, FINE_U, FINE_R)))

    def bias_and_sigma(self, tilt_px: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """The mean and std of each beacon's column error at its edge tilt (px; one per beacon)."""
        k = np.exp(-np.abs(np.asarray(tilt_px, dtype=np.float64)) / self.tilt_scale_px)
        b0, b1 = np.asarray(self.bias_px), np.asarray(self.tilted_bias_px)
        s0, s1 = np.asarray(self.sigma_px), np.asarray(self.tilted_sigma_px)
        return self.scale * (b1 + (b0 - b1) * k), self.scale * (s1 + (s0 - s1) * k)


@dataclass(frozen=True, eq=False)
class CentroidErrorField:
    """One run's error field: :meth:`column_error` maps each beacon's (u, r, tilt) to its column error."""

    model: CentroidErrorModel
    values: FloatArray  # (beacons, CELLS_U, CELLS_R) standard normals: the coarse lattice
    fine: FloatArray  # (beacons, FINE_U, FINE_R) standard normals: the fine lattice

    def unit_field(self, u_px: ArrayLike, r_px: ArrayLike) -> FloatArray:
        """``F_b(u, r)`` for beacon b = 0, 1, … (one (u, r) per beacon): unit variance at every point — the
        coarse lattice's value noise plus, with the variance share ``fine_share``, the fine one's."""
        u = np.asarray(u_px, dtype=np.float64)
        r = np.asarray(r_px, dtype=np.float64)
        share = self.model.fine_share
        coarse = _value_noise(self.values, u, r)
        if share == 0:
            return coarse
        return np.asarray(math.sqrt(1.0 - share) * coarse + math.sqrt(share) * _value_noise(self.fine, u, r),
                          dtype=np.float64)  # fmt: skip

    def column_error(self, u_px: ArrayLike, r_px: ArrayLike, tilt_px: ArrayLike, rng: np.random.Generator
                     ) -> FloatArray:  # fmt: skip
        """The column error (px) of each beacon's centroid at image column ``u_px``, radius ``r_px`` and edge
        tilt ``tilt_px``; finite inputs only. The white part is drawn from ``rng`` (nothing drawn when off)."""
        m = self.model
        bias, sigma = m.bias_and_sigma(tilt_px)
        du = bias + sigma * self.unit_field(u_px, r_px)
        if m.noise_px > 0 and m.scale > 0:
            du = du + rng.normal(0.0, m.scale * m.noise_px, du.shape)
        return np.asarray(du, dtype=np.float64)
