"""The vision pipeline's centroid error, as a statistical model for the bearings level of the twin.

What was measured (``rhex-servo bench bearing-noise``, docs/results/bearing-noise): on frames rendered by the
simulated camera, the pipeline's centroid of a beacon differs in image column from the projection of the
beacon's centre by a mean of about +0.09 px and a standard deviation of about 0.26 px — a bearing error of
about 0.03°, nearly flat with distance. Almost none of it is sensor noise: the same pose rendered with fresh
noise moves the centroid by ~0.03 px. It is a deterministic function of where the beacon's blob falls on the
pixel grid — periodic, with a period of one pixel, in the beacon's image column ``u`` and in its image
radius ``r`` (moving either by exactly 1 px brings the error back, correlation ≈ 0.8–0.98), and gone within a
fraction of a pixel (correlation ≈ 0.5 after 0.1 px of ``r``, ≈ 0.3 after 0.25 px of ``u``). So near the goal,
where a millimetre of motion moves a beacon by a third of a pixel, the error neither averages away over
frames (it is not white) nor stays fixed (it is not a constant bias).

The model: ``du = bias(tilt) + sigma(tilt) · F_b(u mod 1, r mod 1) + white``, where ``F_b`` is a random field of unit
variance on the torus, one per beacon, drawn once per run — value noise: independent standard normal values
on a ``CELLS_U × CELLS_R`` lattice, interpolated with smoothstep weights and normalised by the root of the
weights' squares so that the variance is one everywhere. ``white`` is a fresh N(0, noise²) per frame. The
error is largest when the beacon stands upright in the image (std ≈ 0.25 px) and smaller when its edges
cross the pixel grid at a slant (≈ 0.14 px once its axis leans by a pixel or more over the blob's height):
the gait's roll and, off the image centre, its pitch lean it while walking; standing at the goal it is
upright. The
row error (``dv``) is not modelled: through the roll correction (eq. 57) it moves the bearings by far less
than ``du`` does (the bench shows the bearing error is the column error over the focal length).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from control.checks import check_numbers

FloatArray = NDArray[np.float64]

CELLS_U = 4
"""Lattice cells per pixel of image column: one cell is 0.2 px, where the measured correlation is ≈ 0.5."""
CELLS_R = 5
"""Lattice cells per pixel of image radius: 0.1 px, where the measured correlation is ≈ 0.5."""


def _smoothstep(t: FloatArray) -> FloatArray:
    return t * t * (3.0 - 2.0 * t)


@dataclass(frozen=True)
class CentroidErrorModel:
    """The model's figures, in pixels of image column; ``scale`` multiplies every one (0 switches it off).

    Upright (the beacon's vertical edges along pixel columns, as when the robot stands level) the error has
    mean ``bias_px`` and std ``sigma_px``; when the edges are tilted across the pixel grid (the gait's roll, or
    pitch seen off the image centre), their quantisation averages along the blob and the error falls towards
    ``tilted_bias_px`` / ``tilted_sigma_px``, as exp(−tilt / ``tilt_scale_px``), where the tilt is how far the
    beacon's axis moves in column from the bottom of its blob to the top (px). Beacons whose image radius
    exceeds ``near_radius_px`` (nearer than about 1.5 m with the default beacons and lens) have a larger error:
    the std grows by 1 for every ``near_growth_px`` of radius beyond it (measured: about ×1.2 at 16–20 px and
    ×1.7 beyond 20 px).
    """

    bias_px: float = 0.085
    sigma_px: float = 0.25
    tilted_bias_px: float = 0.045
    tilted_sigma_px: float = 0.14
    tilt_scale_px: float = 0.45
    near_radius_px: float = 14.0
    near_growth_px: float = 9.0
    noise_px: float = 0.03
    scale: float = 1.0

    def __post_init__(self) -> None:
        check_numbers(self, finite=("bias_px", "tilted_bias_px", "near_radius_px"),
                      nonnegative=("sigma_px", "tilted_sigma_px", "noise_px", "scale"),
                      positive=("tilt_scale_px", "near_growth_px"))  # fmt: skip

    @property
    def off(self) -> bool:
        return self.scale == 0

    def draw(self, rng: np.random.Generator, beacons: int = 3) -> CentroidErrorField:
        """One run's fields (one per beacon), drawn from ``rng``."""
        return CentroidErrorField(self, rng.standard_normal((beacons, CELLS_U, CELLS_R)))

    def bias_and_sigma(self, tilt_px: ArrayLike, r_px: ArrayLike = 0.0) -> tuple[FloatArray, FloatArray]:
        """The mean and std of the column error at this edge tilt and image radius (px), per beacon."""
        k = np.exp(-np.abs(np.asarray(tilt_px, dtype=np.float64)) / self.tilt_scale_px)
        bias = self.tilted_bias_px + (self.bias_px - self.tilted_bias_px) * k
        sigma = self.tilted_sigma_px + (self.sigma_px - self.tilted_sigma_px) * k
        near = 1.0 + np.maximum(np.asarray(r_px, dtype=np.float64) - self.near_radius_px, 0.0) / self.near_growth_px
        return self.scale * bias, self.scale * sigma * near


@dataclass(frozen=True, eq=False)
class CentroidErrorField:
    """One run's error field: :meth:`column_error` maps each beacon's (u, r, tilt) to its column error."""

    model: CentroidErrorModel
    values: FloatArray  # (beacons, CELLS_U, CELLS_R) standard normals

    def unit_field(self, u_px: ArrayLike, r_px: ArrayLike) -> FloatArray:
        """``F_b(u, r)`` for beacon b = 0, 1, … (one (u, r) per beacon): unit variance at every point."""
        u = np.asarray(u_px, dtype=np.float64)
        r = np.asarray(r_px, dtype=np.float64)
        b = np.arange(len(u))
        su, sr = np.mod(u, 1.0) * CELLS_U, np.mod(r, 1.0) * CELLS_R
        i0, j0 = np.floor(su).astype(np.int64) % CELLS_U, np.floor(sr).astype(np.int64) % CELLS_R
        i1, j1 = (i0 + 1) % CELLS_U, (j0 + 1) % CELLS_R
        wu, wr = _smoothstep(su - np.floor(su)), _smoothstep(sr - np.floor(sr))
        w00, w10, w01, w11 = (1 - wu) * (1 - wr), wu * (1 - wr), (1 - wu) * wr, wu * wr
        g = self.values
        num = w00 * g[b, i0, j0] + w10 * g[b, i1, j0] + w01 * g[b, i0, j1] + w11 * g[b, i1, j1]
        return np.asarray(num / np.sqrt(w00**2 + w10**2 + w01**2 + w11**2), dtype=np.float64)

    def column_error(self, u_px: ArrayLike, r_px: ArrayLike, tilt_px: ArrayLike, rng: np.random.Generator
                     ) -> FloatArray:  # fmt: skip
        """The column error (px) of each beacon's centroid at image column ``u_px``, radius ``r_px`` and edge
        tilt ``tilt_px``; finite inputs only. The white part is drawn from ``rng`` (nothing drawn when off)."""
        m = self.model
        bias, sigma = m.bias_and_sigma(tilt_px, r_px)
        du = bias + sigma * self.unit_field(u_px, r_px)
        if m.noise_px > 0 and m.scale > 0:
            du = du + rng.normal(0.0, m.scale * m.noise_px, du.shape)
        return np.asarray(du, dtype=np.float64)
