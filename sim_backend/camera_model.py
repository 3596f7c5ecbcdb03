"""The robot's camera: pinhole intrinsics, OpenCV lens distortion and how the camera is mounted on the body.

Frames (``docs/paper-corrections.md``): world pose q = (x, y, θ), body +y is the direction of motion, body +x the
robot's right, body +z up. The camera looks along body +y from height ``mount_height_m`` above the robot's
origin; its OpenCV frame has x to the right (body +x), y down (body −z) and z forward (body +y).

Disturbances are rotations of the camera about body axes, applied after the yaw θ:
``R_wc = R_z(θ) · R_x(pitch) · R_y(roll) · R_bc0``, so a positive pitch tilts the optical axis up and a
positive roll turns the camera clockwise about its optical axis as seen from behind it (its x axis dips
towards the ground), which rotates the scene counter-clockwise in the image. Distortion is OpenCV's
radial/tangential model (k1, k2, p1, p2, k3), the Heikkilä model of the paper's [45].
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from vision.calibration_io import CameraCalibration

FloatArray = NDArray[np.float64]

# Body ← camera for a level camera: columns are the camera's x, y, z axes in body coordinates.
R_BC0: FloatArray = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])

# Points closer than this to the camera plane are not projected (m).
NEAR_PLANE_M = 0.02


def rot_x(a: float) -> FloatArray:
    """Rotation about +x by a radians."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> FloatArray:
    """Rotation about +y by a radians."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> FloatArray:
    """Rotation about +z by a radians."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class CameraModel:
    """Pinhole camera with OpenCV distortion, mounted on the robot looking along body +y.

    Pixel coordinates follow OpenCV: the centre of the top-left pixel is (0, 0), so the image centre of a
    640×480 image is (319.5, 239.5). ``dist_coeffs`` = (k1, k2, p1, p2, k3).
    """

    width_px: int = 640
    height_px: int = 480
    fx_px: float = 520.0
    fy_px: float = 520.0
    cx_px: float | None = None  # None: the image centre (width − 1)/2
    cy_px: float | None = None  # None: the image centre (height − 1)/2
    dist_coeffs: tuple[float, float, float, float, float] = (-0.08, 0.02, 0.0, 0.0, 0.0)
    mount_height_m: float = 0.25
    mount_roll_rad: float = 0.0
    mount_pitch_rad: float = 0.0

    def __post_init__(self) -> None:
        for name in ("width_px", "height_px"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v < 16:
                raise ValueError(f"CameraModel.{name} must be an integer ≥ 16, got {v!r}")
            object.__setattr__(self, name, int(v))
        if self.cx_px is None:
            object.__setattr__(self, "cx_px", (self.width_px - 1) / 2.0)
        if self.cy_px is None:
            object.__setattr__(self, "cy_px", (self.height_px - 1) / 2.0)
        for name in ("fx_px", "fy_px", "cx_px", "cy_px", "mount_height_m", "mount_roll_rad", "mount_pitch_rad"):
            v = getattr(self, name)
            if not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(v):
                raise ValueError(f"CameraModel.{name} must be a finite number, got {v!r}")
            object.__setattr__(self, name, float(v))
        if self.fx_px <= 0 or self.fy_px <= 0:
            raise ValueError(f"CameraModel focal lengths must be > 0 px, got fx={self.fx_px}, fy={self.fy_px}")
        if self.mount_height_m <= 0:
            raise ValueError(f"CameraModel.mount_height_m must be > 0 m, got {self.mount_height_m}")
        d = tuple(float(v) for v in self.dist_coeffs)
        if len(d) != 5 or not all(math.isfinite(v) for v in d):
            raise ValueError(f"CameraModel.dist_coeffs must be 5 finite numbers (k1,k2,p1,p2,k3), got {d!r}")
        object.__setattr__(self, "dist_coeffs", d)

    # ------------------------------------------------------------------------------------------------------
    # intrinsics

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels, the order OpenCV's functions take."""
        return self.width_px, self.height_px

    @property
    def principal_point(self) -> tuple[float, float]:
        """(cx, cy) in pixels: ``cx_px``, ``cy_px`` as ``__post_init__`` set them (None became the image centre)."""
        assert self.cx_px is not None and self.cy_px is not None
        return self.cx_px, self.cy_px

    @property
    def camera_matrix(self) -> FloatArray:
        """K, 3×3 (pixels)."""
        cx, cy = self.principal_point
        return np.array([[self.fx_px, 0.0, cx], [0.0, self.fy_px, cy], [0.0, 0.0, 1.0]])

    @property
    def dist_array(self) -> FloatArray:
        """Distortion coefficients as the 1×5 array OpenCV takes."""
        return np.array([self.dist_coeffs], dtype=float)

    @property
    def has_distortion(self) -> bool:
        return any(v != 0.0 for v in self.dist_coeffs)

    def calibration(self) -> CameraCalibration:
        """The calibration a perfect calibration of this camera would produce (for the vision pipeline)."""
        return CameraCalibration(self.width_px, self.height_px, self.camera_matrix, self.dist_array)

    # ------------------------------------------------------------------------------------------------------
    # extrinsics

    def rotation_world_from_camera(self, theta_rad: float, roll_rad: float = 0.0, pitch_rad: float = 0.0) -> FloatArray:
        """R_wc for robot heading θ and extra camera roll/pitch (added to the mount's), radians."""
        pitch = self.mount_pitch_rad + pitch_rad
        roll = self.mount_roll_rad + roll_rad
        return rot_z(theta_rad) @ rot_x(pitch) @ rot_y(roll) @ R_BC0

    def camera_position_world(self, q: ArrayLike) -> FloatArray:
        """Optical centre in world coordinates (m): (x, y, mount height)."""
        qq = np.asarray(q, dtype=float)
        return np.array([qq[0], qq[1], self.mount_height_m])

    def world_to_camera(
        self, points_w: ArrayLike, q: ArrayLike, roll_rad: float = 0.0, pitch_rad: float = 0.0
    ) -> FloatArray:
        """World points (N, 3) → camera-frame points (N, 3) (m; z is depth along the optical axis)."""
        qq = np.asarray(q, dtype=float)
        r_wc = self.rotation_world_from_camera(float(qq[2]), roll_rad, pitch_rad)
        p = np.asarray(points_w, dtype=float).reshape(-1, 3)
        points_c: FloatArray = (p - self.camera_position_world(qq)) @ r_wc
        return points_c

    def project_camera_points(self, points_c: ArrayLike, *, distort: bool = True) -> FloatArray:
        """Camera-frame points (N, 3) with z > 0 → pixels (N, 2); with ``distort`` the lens model is applied."""
        p = np.asarray(points_c, dtype=float).reshape(-1, 3)
        xn = p[:, :2] / p[:, 2:3]
        if distort:
            xn = self.distort_normalised(xn)
        cx, cy = self.principal_point
        return np.stack([self.fx_px * xn[:, 0] + cx, self.fy_px * xn[:, 1] + cy], axis=-1)

    def project_world(
        self, points_w: ArrayLike, q: ArrayLike, roll_rad: float = 0.0, pitch_rad: float = 0.0,
        *, distort: bool = True,
    ) -> tuple[FloatArray, FloatArray]:
        """World points → (pixels (N, 2), depth (N,)). Points behind the near plane get NaN pixels."""
        pc = self.world_to_camera(points_w, q, roll_rad, pitch_rad)
        px = np.full((pc.shape[0], 2), np.nan)
        front = pc[:, 2] > NEAR_PLANE_M
        if front.any():
            px[front] = self.project_camera_points(pc[front], distort=distort)
        return px, pc[:, 2]

    # ------------------------------------------------------------------------------------------------------
    # the lens model

    def distort_normalised(self, xn: ArrayLike) -> FloatArray:
        """Ideal normalised coordinates (N, 2) → distorted normalised coordinates (OpenCV's model)."""
        k1, k2, p1, p2, k3 = self.dist_coeffs
        p = np.asarray(xn, dtype=float).reshape(-1, 2)
        x, y = p[:, 0], p[:, 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return np.stack([xd, yd], axis=-1)

    def undistort_pixels(self, px: ArrayLike) -> FloatArray:
        """Distorted pixels (N, 2) → ideal normalised coordinates (N, 2) (iterative, accurate to ~1e-9)."""
        pts = np.asarray(px, dtype=np.float64).reshape(-1, 1, 2)
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
        out = cv2.undistortPoints(pts, self.camera_matrix, self.dist_array, None, None, None, crit)
        # float64 in, float64 out (asarray does not copy); cv2's stub only promises an integer-or-float array
        return np.asarray(out, dtype=np.float64).reshape(-1, 2)

    @cached_property
    def canvas(self) -> tuple[int, int, float, float]:
        """Ideal (undistorted) render canvas that covers every pixel of the distorted image.

        Returns (width, height, cx, cy) of a pinhole image with the same focal lengths; the distorted image
        is sampled from it by :attr:`distortion_maps`.
        """
        cx, cy = self.principal_point
        if not self.has_distortion:
            return self.width_px, self.height_px, float(cx), float(cy)
        w, h = self.width_px, self.height_px
        xs = np.linspace(0, w - 1, 33)
        ys = np.linspace(0, h - 1, 25)
        border = np.concatenate([
            np.stack([xs, np.zeros_like(xs)], 1), np.stack([xs, np.full_like(xs, h - 1)], 1),
            np.stack([np.zeros_like(ys), ys], 1), np.stack([np.full_like(ys, w - 1), ys], 1),
        ])
        xn = self.undistort_pixels(border)
        u = self.fx_px * xn[:, 0] + cx
        v = self.fy_px * xn[:, 1] + cy
        pad_l = max(0, math.ceil(-u.min()) + 2)
        pad_r = max(0, math.ceil(u.max() - (w - 1)) + 2)
        pad_t = max(0, math.ceil(-v.min()) + 2)
        pad_b = max(0, math.ceil(v.max() - (h - 1)) + 2)
        return w + pad_l + pad_r, h + pad_t + pad_b, float(cx) + pad_l, float(cy) + pad_t

    @property
    def canvas_matrix(self) -> FloatArray:
        """K of the ideal render canvas."""
        _, _, cx, cy = self.canvas
        return np.array([[self.fx_px, 0.0, cx], [0.0, self.fy_px, cy], [0.0, 0.0, 1.0]])

    @cached_property
    def distortion_maps(self) -> tuple[np.ndarray, np.ndarray] | None:
        """cv2.remap maps (fixed point) from the ideal canvas to the distorted image; None without distortion."""
        if not self.has_distortion:
            return None
        w, h = self.width_px, self.height_px
        gu, gv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        xn = self.undistort_pixels(np.stack([gu.ravel(), gv.ravel()], axis=-1))
        _, _, cx, cy = self.canvas
        mx = (self.fx_px * xn[:, 0] + cx).reshape(h, w).astype(np.float32)
        my = (self.fy_px * xn[:, 1] + cy).reshape(h, w).astype(np.float32)
        m1, m2 = cv2.convertMaps(mx, my, cv2.CV_16SC2)
        return m1, m2

    def apply_distortion(
        self, canvas_img: np.ndarray, *, nearest: bool = False, dst: np.ndarray | None = None
    ) -> np.ndarray:
        """Sample the distorted camera image from an image rendered on :attr:`canvas` (into ``dst`` if given)."""
        maps = self.distortion_maps
        if maps is None:
            return canvas_img
        interp = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
        return cv2.remap(canvas_img, maps[0], maps[1], interp, dst=dst, borderMode=cv2.BORDER_REPLICATE)
