"""The per-frame pipeline of §IV-A: classify → blobs → choose beacons → lens → roll → bearings.

No middleware: :class:`BeaconPipeline` is called with a BGR frame and returns a frozen
:class:`BearingResult`. A frame that cannot give trustworthy bearings gets a specific status and no ζ —
never a plausible wrong answer. Order of the checks: TOO_DARK, MISSING_BEACON, AMBIGUOUS, MERGED,
AT_IMAGE_EDGE, PARTIALLY_OCCLUDED, then geometry (TILTED, NOT_COLLINEAR, OUT_OF_ORDER).

Partial occlusion. A beacon partly hidden behind another (or behind any object) leaves a separate, narrower
blob whose centroid is off the beacon's axis by up to half its width — a bearing error of tenths of a degree
that no other check sees. The beacons are identical cylinders, so their images have the same
area / height² (width / height) up to perspective; a blob whose ratio is below ``min_relative_aspect`` of
the largest one's is reported instead of used (unoccluded frames over the workspace: ratio ≥ 0.71, 1st
percentile 0.86; beacons of different shapes: set it to 0).

Speed (bench/vision.py): classification and components run on a 2× downsampled frame (``cv2.resize``
INTER_AREA, a 2×2 mean), then each chosen beacon's centroid is refined at full resolution inside its
bounding box, so the cost of the full-resolution steps is only paid on the three beacons.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field, replace
from typing import Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from vision.bearings import bearings_from_normalised, coarse_bearings, line_offset, undistort_to_normalised
from vision.blobs import Blob, extract_blobs
from vision.calibration_io import CameraCalibration
from vision.color_lut import BEACON_CLASSES, ColorTable
from vision.errors import ColorTableError, FrameError

FloatArray = NDArray[np.float64]


class Status(enum.Enum):
    """Outcome of one frame. Only OK carries bearings."""

    OK = "OK"
    TOO_DARK = "TOO_DARK"  # mean luminance below PipelineConfig.dark_luma
    MISSING_BEACON = "MISSING_BEACON"  # no blob of some beacon's class (occluded, outside the view, too small)
    AMBIGUOUS = "AMBIGUOUS"  # two blobs of one class of similar size: cannot tell which is the beacon
    MERGED = "MERGED"  # a chosen blob holds two beacons' classes: their images touch or overlap
    AT_IMAGE_EDGE = "AT_IMAGE_EDGE"  # a chosen blob touches the image border: its centroid is biased
    PARTIALLY_OCCLUDED = "PARTIALLY_OCCLUDED"  # a blob is much narrower for its height than the others
    TILTED = "TILTED"  # the fitted beacon line is steeper than PipelineConfig.max_roll_rad
    NOT_COLLINEAR = "NOT_COLLINEAR"  # the three centroids are not on one line: a wrong or partial blob
    OUT_OF_ORDER = "OUT_OF_ORDER"  # not ζ₁ > ζ₂ > ζ₃ (seen from behind the landmark, or a swapped blob)


@dataclass(frozen=True)
class PipelineConfig:
    """Thresholds of the pipeline (pixels are full-resolution pixels).

    ``min_area_px``: smallest blob that can be a beacon. ``ambiguity_ratio``: a second blob of a class with
    at least this fraction of the largest one's area makes the choice AMBIGUOUS. ``merge_fraction`` and
    ``min_area_px``/2: a second class this large inside a chosen blob means MERGED. ``edge_margin_px``: a
    blob whose bounding box comes this close to the border is AT_IMAGE_EDGE. ``dark_luma``: mean Y (0–255)
    below which the frame is TOO_DARK. ``max_roll_rad``: steepest plausible beacon line. ``collinear_tol``:
    largest distance of a centroid from the fitted line, as a fraction of the smallest chosen blob's height.
    ``min_relative_aspect``: smallest area/height² of a chosen blob relative to the largest (0 disables).
    ``min_gap_px``: two beacons' blobs closer than this (horizontal gap between their bounding boxes) count as
    MERGED — the nearer one's blurred edge is then hiding part of the farther one.
    ``downsample``: 1 or 2 (classification and components at full or half resolution). ``refine``: recompute
    each chosen centroid at full resolution. ``roll_formula``/``pitch_compensation``: see vision.bearings.
    """

    min_area_px: float = 40.0
    ambiguity_ratio: float = 0.4
    merge_fraction: float = 0.08
    edge_margin_px: int = 1
    dark_luma: float = 20.0
    max_roll_rad: float = 0.5
    collinear_tol: float = 0.25
    min_relative_aspect: float = 0.75
    min_gap_px: float = 4.0
    downsample: Literal[1, 2] = 2
    refine: bool = True
    roll_formula: Literal["exact", "paper"] = "exact"
    pitch_compensation: bool = False

    def __post_init__(self) -> None:
        if self.downsample not in (1, 2):
            raise ValueError(f"PipelineConfig.downsample must be 1 or 2, got {self.downsample!r}")
        if self.roll_formula not in ("exact", "paper"):
            raise ValueError(f"PipelineConfig.roll_formula must be 'exact' or 'paper', got {self.roll_formula!r}")
        for name in ("min_area_px", "ambiguity_ratio", "merge_fraction", "dark_luma", "max_roll_rad",
                     "collinear_tol", "min_relative_aspect", "min_gap_px"):
            v = getattr(self, name)
            if not math.isfinite(float(v)) or float(v) < 0:
                raise ValueError(f"PipelineConfig.{name} must be a finite number ≥ 0, got {v!r}")


@dataclass(frozen=True, eq=False)
class BearingResult:
    """Bearings of beacons 1, 2, 3 from one frame.

    ``zeta`` (3,) radians, only when ``status`` is OK. ``centroids_px`` (3, 2) distorted-image pixels of the
    chosen blobs (NaN rows for beacons without one) and ``areas_px`` (3,) their areas, also for failed
    frames where known; ``roll_slope`` eq. 59's δ (NaN if not computed); ``detail`` says why, in words.
    ``seen_zeta`` (3,): per-beacon bearings of every beacon whose blob was found (NaN for the others), also
    when the frame fails — ``zeta`` itself when OK, else :func:`vision.bearings.coarse_bearings` of the
    centroids. They tell the search which way the landmark lies; they are never used for control.
    """

    status: Status
    zeta: FloatArray | None
    centroids_px: FloatArray
    areas_px: FloatArray
    roll_slope: float = math.nan
    detail: str = ""
    blobs: tuple[Blob, ...] = field(default=(), repr=False)
    seen_zeta: FloatArray = field(default_factory=lambda: np.full(3, np.nan))

    @property
    def ok(self) -> bool:
        return self.status is Status.OK

    def to_json(self) -> dict[str, object]:
        """Plain values: zeta list or None, centroids with None for unknown, status string."""
        cents = [[None if not math.isfinite(v) else float(v) for v in row] for row in self.centroids_px]
        return {
            "zeta": None if self.zeta is None else [float(z) for z in self.zeta],
            "centroids_px": cents,
            "areas_px": [float(a) for a in self.areas_px],
            "status": self.status.value,
            "detail": self.detail,
            "seen_zeta": [None if not math.isfinite(z) else float(z) for z in self.seen_zeta],
        }


class BeaconPipeline:
    """Frames → bearings for one calibrated camera and colour table (classes b1, b2, b3)."""

    def __init__(self, calibration: CameraCalibration, colors: ColorTable, config: PipelineConfig | None = None
                 ) -> None:
        if tuple(colors.class_names) != BEACON_CLASSES:
            raise ColorTableError(f"colour table classes {list(colors.class_names)} are not {list(BEACON_CLASSES)}")
        self.calibration = calibration
        self.colors = colors
        self.config = config or PipelineConfig()
        self._k = np.asarray(calibration.camera_matrix, dtype=np.float64)
        self._d = np.asarray(calibration.dist_coeffs, dtype=np.float64)

    # ------------------------------------------------------------------------------------------------------

    def check_frame(self, frame: np.ndarray, name: str = "frame") -> None:
        """Raise FrameError (naming ``name``) unless ``frame`` is 8-bit BGR of the calibrated size."""
        if not isinstance(frame, np.ndarray):
            raise FrameError(f"{name}: expected a numpy image, got {type(frame).__name__}")
        w, h = self.calibration.size
        if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
            raise FrameError(f"{name}: image must be 8-bit 3-channel BGR, got dtype {frame.dtype} shape {frame.shape}")
        if frame.shape[:2] != (h, w):
            raise FrameError(
                f"{name}: image size {frame.shape[1]}×{frame.shape[0]} does not match the calibration's "
                f"image_width×image_height {w}×{h}"
            )

    def __call__(self, frame: np.ndarray, name: str = "frame") -> BearingResult:
        """Process one frame. Raises FrameError for a wrong-format frame; every other outcome is a status."""
        result = self._process(frame, name)
        if result.zeta is not None:
            return replace(result, seen_zeta=np.asarray(result.zeta, dtype=float).copy())
        if not np.isfinite(result.centroids_px).any():
            return result
        return replace(result, seen_zeta=coarse_bearings(result.centroids_px, self._k, self._d))

    def _process(self, frame: np.ndarray, name: str) -> BearingResult:
        self.check_frame(frame, name)
        cfg = self.config
        s = cfg.downsample
        h, w = frame.shape[:2]
        small = frame if s == 1 else cv2.resize(frame, (w // s, h // s), interpolation=cv2.INTER_AREA)
        yuv = cv2.cvtColor(small, cv2.COLOR_BGR2YUV)
        nan3 = np.full((3, 2), np.nan)
        mean_y = cv2.mean(yuv)[0]
        if mean_y < cfg.dark_luma:
            return BearingResult(Status.TOO_DARK, None, nan3, np.zeros(3),
                                 detail=f"mean luminance {mean_y:.1f} < {cfg.dark_luma}")
        labels = self.colors.classify_yuv(yuv)
        area_scale = s * s
        min_area = max(1, int(cfg.min_area_px / area_scale))
        blobs = extract_blobs(labels, 3, min_area)
        blobs_t = tuple(blobs)
        merge_px = max(1.0, 0.5 * cfg.min_area_px / area_scale)

        chosen: list[Blob] = []
        cents = nan3.copy()
        areas = np.zeros(3)
        missing: list[int] = []
        ambiguous: tuple[int, str] | None = None  # the first ambiguous class and why
        for c in (1, 2, 3):
            cands = [b for b in blobs if c in b.significant_classes(merge_px, cfg.merge_fraction) or b.cls == c]
            if not cands:  # go on: the beacons that are found tell the search where the landmark is
                missing.append(c)
                continue
            cands.sort(key=lambda b: -b.class_counts[c])
            best = cands[0]
            if ambiguous is None and len(cands) > 1 and (
                cands[1].class_counts[c] >= cfg.ambiguity_ratio * best.class_counts[c]
            ):
                ambiguous = (c, f"b{c}: blobs of {best.class_counts[c] * area_scale} and "
                                f"{cands[1].class_counts[c] * area_scale} px")
            chosen.append(best)
            cents[c - 1] = _to_full(best.centroid, s)
            areas[c - 1] = best.class_counts[c] * area_scale
        if missing:
            names = ", ".join(f"b{c}" for c in missing)
            return BearingResult(Status.MISSING_BEACON, None, cents, areas, blobs=blobs_t,
                                 detail=f"no blob of class {names} with ≥ {cfg.min_area_px:g} px")
        if ambiguous is not None:  # that beacon's position is unknown; the others' are good
            cents[ambiguous[0] - 1] = np.nan
            areas[ambiguous[0] - 1] = 0.0
            return BearingResult(Status.AMBIGUOUS, None, cents, areas, blobs=blobs_t, detail=ambiguous[1])
        for c, b in zip((1, 2, 3), chosen, strict=True):
            others = [k for k in b.significant_classes(merge_px, cfg.merge_fraction) if k != c]
            if others or len({id(x) for x in chosen}) < 3:
                names = ", ".join(f"b{k}" for k in sorted({c, *others}))
                return BearingResult(Status.MERGED, None, cents, areas, blobs=blobs_t,
                                     detail=f"one blob holds the classes {names}")
        for i in range(3):
            for j in range(i + 1, 3):
                (xi, _, wi, _), (xj, _, wj, _) = chosen[i].bbox, chosen[j].bbox
                gap = max(xj - (xi + wi), xi - (xj + wj)) * s
                if gap < cfg.min_gap_px:
                    return BearingResult(Status.MERGED, None, cents, areas, blobs=blobs_t,
                                         detail=f"b{i + 1} and b{j + 1} are {max(gap, 0)} px apart "
                                                f"(< {cfg.min_gap_px:g})")
        m = cfg.edge_margin_px
        for c, b in zip((1, 2, 3), chosen, strict=True):
            x, y, bw, bh = b.bbox
            if x * s <= m or y * s <= m or (x + bw) * s >= w - m or (y + bh) * s >= h - m:
                return BearingResult(Status.AT_IMAGE_EDGE, None, cents, areas, blobs=blobs_t,
                                     detail=f"b{c} touches the image border")
        heights = np.array([b.bbox[3] * s for b in chosen], dtype=float)
        if cfg.refine:
            for i, (c, b) in enumerate(zip((1, 2, 3), chosen, strict=True)):
                ref = self._refine(frame, b, c, s)
                if ref is not None:
                    cents[i], areas[i], heights[i] = ref
        aspect = areas / np.maximum(heights, 1.0) ** 2
        worst = int(np.argmin(aspect))
        if aspect[worst] < cfg.min_relative_aspect * aspect.max():
            return BearingResult(Status.PARTIALLY_OCCLUDED, None, cents, areas, blobs=blobs_t,
                                 detail=f"b{worst + 1} is {aspect[worst] / aspect.max():.2f} as wide for its "
                                        f"height as the widest beacon (< {cfg.min_relative_aspect:g})")
        xn = undistort_to_normalised(cents, self._k, self._d)
        zeta, slope, _ = bearings_from_normalised(xn, formula=cfg.roll_formula,
                                                  pitch_compensation=cfg.pitch_compensation)
        if not math.isfinite(slope) or abs(math.atan(slope)) > cfg.max_roll_rad:
            return BearingResult(Status.TILTED, None, cents, areas, slope, blobs=blobs_t,
                                 detail=f"beacon line slope {slope:.3f} beyond ±{cfg.max_roll_rad} rad")
        off = line_offset(xn[:, 0], xn[:, 1], slope)
        off_px = np.abs(off - off.mean()) * self.calibration.fy  # residuals about the fitted line
        min_h = min(b.bbox[3] for b in chosen) * s
        if off_px.max() > cfg.collinear_tol * min_h:
            return BearingResult(Status.NOT_COLLINEAR, None, cents, areas, slope, blobs=blobs_t,
                                 detail=f"a centroid is {off_px.max():.1f} px off the beacon line "
                                        f"(> {cfg.collinear_tol:g} × {min_h} px)")
        if not (zeta[0] > zeta[1] > zeta[2]):
            return BearingResult(Status.OUT_OF_ORDER, None, cents, areas, slope, blobs=blobs_t,
                                 detail="beacons are not in the order 1, 2, 3 from left to right")
        return BearingResult(Status.OK, zeta, cents, areas, slope, blobs=blobs_t)

    def _refine(self, frame: np.ndarray, blob: Blob, cls: int, s: int
                ) -> tuple[tuple[float, float], float, float] | None:
        """Centroid, area and height (px) of the blob's class-``cls`` pixels at full resolution."""
        x, y, bw, bh = blob.bbox
        fh, fw = frame.shape[:2]
        if s == 1:
            x0, y0 = x, y
            near = blob.mask
        else:
            # the blob's pixels upsampled to full resolution and grown by one pixel on every side
            grown = cv2.resize(blob.mask, (bw * s, bh * s), interpolation=cv2.INTER_NEAREST)
            grown = cv2.dilate(cv2.copyMakeBorder(grown, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0), _K3)
            up = np.asarray(grown, dtype=np.uint8)
            gx0, gy0 = x * s - 1, y * s - 1  # full-resolution position of up[0, 0]
            x0, y0 = max(0, gx0), max(0, gy0)
            x1, y1 = min(fw, gx0 + up.shape[1]), min(fh, gy0 + up.shape[0])
            near = up[y0 - gy0:y1 - gy0, x0 - gx0:x1 - gx0]
        hh, ww = near.shape
        lab = self.colors.classify(frame[y0:y0 + hh, x0:x0 + ww])
        mask = cv2.bitwise_and(near, cv2.compare(lab, cls, cv2.CMP_EQ))  # type: ignore[call-overload]  # cv2 stub: a scalar src2 is valid
        mom = cv2.moments(mask, binaryImage=True)
        if mom["m00"] <= 0:
            return None
        height = cv2.boundingRect(mask)[3]
        return (mom["m10"] / mom["m00"] + x0, mom["m01"] / mom["m00"] + y0), float(mom["m00"]), float(height)


_K3 = np.ones((3, 3), np.uint8)


def _to_full(c: tuple[float, float], s: int) -> tuple[float, float]:
    """Centroid in a 1/s INTER_AREA image → full-resolution pixel coordinates."""
    if s == 1:
        return c
    return (c[0] * s + (s - 1) / 2.0, c[1] * s + (s - 1) / 2.0)
