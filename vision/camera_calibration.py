"""Camera calibration from views of a flat checkerboard (§IV-A.2 "calibration is performed at startup using a
flat checkerboard surface"): cv2.findChessboardCorners + cornerSubPix + calibrateCamera.

``board`` is the number of *inner* corners (cols, rows), as OpenCV counts them; ``square_m`` the side of one
square in metres (it only scales the board poses, not the intrinsics).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from vision.calibration_io import CameraCalibration
from vision.errors import CalibrationFailedError, FrameError

FloatArray = NDArray[np.float64]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm")
_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 40, 1e-4)


@dataclass(frozen=True, eq=False)
class CalibrationResult:
    """Calibration and how it was obtained: RMS reprojection error (px), images used and rejected."""

    calibration: CameraCalibration
    rms_px: float
    used: tuple[str, ...]
    rejected: tuple[str, ...]


def parse_board(spec: str) -> tuple[int, int]:
    """'COLSxROWS' (inner corners) → (cols, rows). Raises ValueError naming the problem."""
    parts = spec.lower().replace("×", "x").split("x")
    if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
        raise ValueError(f"--board must be COLSxROWS inner corners, e.g. 9x6; got {spec!r}")
    cols, rows = int(parts[0]), int(parts[1])
    if cols < 2 or rows < 2:
        raise ValueError(f"--board needs at least 2×2 inner corners, got {spec!r}")
    return cols, rows


def board_points(board: tuple[int, int], square_m: float) -> NDArray[np.float32]:
    """Inner-corner coordinates (N, 3) on the board plane z = 0, in OpenCV's row-by-row order (m)."""
    cols, rows = board
    grid = np.zeros((rows * cols, 3), np.float32)
    grid[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square_m
    return grid


def find_board_corners(image: np.ndarray, board: tuple[int, int]) -> NDArray[np.float32] | None:
    """Sub-pixel inner corners (N, 1, 2) of the board in an 8-bit image, or None if the board is not found."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    found, corners = cv2.findChessboardCorners(gray, board, flags=flags)
    if not found:
        return None
    return np.asarray(cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), _SUBPIX_CRITERIA), dtype=np.float32)


def list_images(directory: str | Path) -> list[Path]:
    """Image files in ``directory`` (by suffix), sorted by name."""
    d = Path(directory)
    if not d.is_dir():
        raise FrameError(f"{d}: not a directory of calibration images")
    return sorted(p for p in d.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())


def read_image(path: str | Path) -> np.ndarray:
    """Read an image as 8-bit BGR; raises FrameError naming the file if it cannot be decoded."""
    p = Path(path)
    if not p.is_file():
        raise FrameError(f"{p}: image file does not exist")
    img = cv2.imread(str(p), cv2.IMREAD_COLOR)
    if img is None:
        raise FrameError(f"{p}: cannot read the image (not a supported image format, or corrupt)")
    return img


def calibrate_camera(
    images: Sequence[tuple[str, np.ndarray]], board: tuple[int, int], square_m: float, *,
    min_views: int = 5, fix_k3: bool = True,
) -> CalibrationResult:
    """Calibrate from (name, image) pairs; all images must have one size. Raises CalibrationFailedError if
    fewer than ``min_views`` show the whole board. ``fix_k3`` keeps k3 = 0 (well-posed for mild lenses)."""
    if not square_m > 0:
        raise ValueError(f"square size must be > 0 m, got {square_m}")
    obj = board_points(board, square_m)
    size: tuple[int, int] | None = None
    first = ""
    obj_pts: list[NDArray[np.float32]] = []
    img_pts: list[NDArray[np.float32]] = []
    used: list[str] = []
    rejected: list[str] = []
    for name, image in images:
        h, w = image.shape[:2]
        if size is None:
            size, first = (w, h), name
        elif (w, h) != size:
            raise FrameError(f"{name}: image size {w}×{h} differs from {first}'s {size[0]}×{size[1]}")
        corners = find_board_corners(image, board)
        if corners is None:
            rejected.append(name)
            continue
        obj_pts.append(obj)
        img_pts.append(corners)
        used.append(name)
    if size is None:
        raise CalibrationFailedError("no images given")
    if len(used) < min_views:
        raise CalibrationFailedError(
            f"the {board[0]}x{board[1]} board was found in {len(used)} of {len(used) + len(rejected)} images; "
            f"at least {min_views} are needed"
        )
    flags = cv2.CALIB_FIX_K3 if fix_k3 else 0
    rms, k, d, _, _ = cv2.calibrateCamera(obj_pts, img_pts, size, None, None, flags=flags)
    k64 = np.asarray(k, dtype=np.float64)
    calib = CameraCalibration(size[0], size[1], k64, np.asarray(d, dtype=np.float64).reshape(1, -1)[:, :5])
    return CalibrationResult(calib, float(rms), tuple(used), tuple(rejected))
