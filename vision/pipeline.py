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

Speed (bench/vision.py): classification and components run on a 2× downsampled frame (the 2×2 block means,
:func:`downsample`), classified by the colour table compiled for BGR pixels (``ColorTable.bgr``: no YUV image),
then each chosen beacon's centroid is refined at full resolution inside its bounding box (the three in one
mosaic), so the cost of the full-resolution steps is only paid on the three beacons.

Regions of interest (:meth:`BeaconPipeline.search` with ``rois``; the state that chooses them is the caller's,
:mod:`vision.tracking`): the colour table and the components run only inside the given rectangles, and the
result is used only when it is provably the whole frame's blob list — then the one decision below gives the
whole frame's result bit for bit; otherwise the frame is searched whole. ``__call__`` never uses regions.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from vision.bearings import bearings_from_normalised, coarse_bearings, line_offset, undistort_to_normalised
from vision.blobs import Blob, blob_order, blobs_of_components, extract_blobs, label_components
from vision.calibration_io import CameraCalibration
from vision.color_lut import BEACON_CLASSES, ColorTable
from vision.errors import ColorTableError, FrameError

FloatArray = NDArray[np.float64]
Roi = tuple[int, int, int, int]
"""(x0, y0, x1, y1), x1 and y1 exclusive, in the pixels of the classified (downsampled) image."""

# why regions of interest were not enough (FrameSearch.fallback)
FALLBACK_OUTSIDE = "beacon-coloured pixels outside the regions"  # ≥ a blob's area of them may exist there
FALLBACK_BORDER = "classified pixels on a region's border"  # a blob may cross it
FALLBACK_TIE = "two blobs of the same area and box origin"  # their order would depend on the search
FALLBACK_EMPTY = "no region inside the image"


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


@dataclass(frozen=True, eq=False)
class FrameSearch:
    """One frame's result and how it was found — what a tracker needs, kept out of the result itself.

    ``chosen``: boxes (:data:`Roi`) of the blobs chosen for b1, b2, b3 once all three were chosen (also for
    the statuses after that choice), else (). ``from_rois``: the blobs were found inside the regions of
    interest given (the result is then the whole frame's); ``fallback``: why regions given were not enough.
    """

    result: BearingResult
    chosen: tuple[Roi, ...]
    from_rois: bool
    fallback: str


def downsample(frame: np.ndarray, s: int) -> np.ndarray:
    """The s×s block means of ``frame`` (rounded half up), i.e. ``cv2.resize`` INTER_AREA by 1/s.

    For s = 2, ``cv2.INTER_LINEAR`` samples exactly between the four pixels of each block with weights ½ in
    fixed point, which gives ⌊(a + b + c + d + 2) / 4⌋ — the same image, 40 % faster
    (``tests/unit/test_vision_tracking.py`` checks the equality on every possible sum).
    """
    h, w = frame.shape[:2]
    flag = cv2.INTER_LINEAR if s == 2 and h % 2 == 0 and w % 2 == 0 else cv2.INTER_AREA
    return cv2.resize(frame, (w // s, h // s), interpolation=flag)


def merge_rois(rois: Sequence[Roi], width: int, height: int) -> list[Roi]:
    """``rois`` clipped to the image, empty ones dropped, overlapping ones replaced by their bounding box
    until none overlap (so each pixel is searched once)."""
    rects = []
    for x0, y0, x1, y1 in rois:
        r = (max(0, int(x0)), max(0, int(y0)), min(width, int(x1)), min(height, int(y1)))
        if r[0] < r[2] and r[1] < r[3]:
            rects.append(r)
    merged = True
    while merged:
        merged = False
        for i in range(len(rects)):
            for j in range(i + 1, len(rects)):
                a, b = rects[i], rects[j]
                if a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]:
                    rects[i] = (min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3]))
                    del rects[j]
                    merged = True
                    break
            if merged:
                break
    return rects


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
        return self.search(frame, name).result

    def search(self, frame: np.ndarray, name: str = "frame", rois: Sequence[Roi] | None = None) -> FrameSearch:
        """Process one frame, searching for blobs only inside ``rois`` when that provably changes nothing.

        ``rois``: (x0, y0, x1, y1) rectangles in the pixels of the classified image (full resolution divided
        by ``downsample``, so their full-resolution origins are on the same 2×2 grid as the whole frame's).
        The colour table is then applied only inside them; the result is the whole frame's, bit for bit,
        because the blob list handed to the one decision below is the whole frame's, which holds when

        - no pixel outside the regions can have a beacon class, except fewer than a blob's minimum area
          (``BgrClassifier.facets``, then if needed ``.sides``: bounds from above, so there is no blob
          outside them),
        - no classified pixel lies on a region's border (except on the image's), so no blob crosses it,
        - no two blobs have the same area and box origin (``vision.blobs.blob_order`` would not decide).

        Otherwise the frame is searched whole (``FrameSearch.fallback`` says why). Darkness is checked on the
        whole frame either way. Without ``rois`` this is the whole-frame search of ``__call__``.
        """
        self.check_frame(frame, name)
        cfg = self.config
        s = cfg.downsample
        small = frame if s == 1 else downsample(frame, s)
        colors = self.colors.bgr()
        if colors.mean_luma_bounds(small)[0] < cfg.dark_luma:  # not proved bright: the exact mean of Y
            mean_y = cv2.mean(cv2.cvtColor(small, cv2.COLOR_BGR2YUV))[0]
            if mean_y < cfg.dark_luma:
                dark = BearingResult(Status.TOO_DARK, None, np.full((3, 2), np.nan), np.zeros(3),
                                     detail=f"mean luminance {mean_y:.1f} < {cfg.dark_luma}")
                return FrameSearch(self._finish(dark), (), False, "")
        min_area = max(1, int(cfg.min_area_px / (s * s)))
        blobs: list[Blob] | None = None
        fallback = ""
        if rois:
            blobs, fallback = self._roi_blobs(small, rois, min_area)
        from_rois = blobs is not None
        if blobs is None:
            blobs = extract_blobs(colors.classify(small), 3, min_area)
        result, chosen = self._decide(frame, blobs)
        boxes = tuple((b.bbox[0], b.bbox[1], b.bbox[0] + b.bbox[2], b.bbox[1] + b.bbox[3]) for b in chosen)
        return FrameSearch(self._finish(result), boxes, from_rois, fallback)

    def _finish(self, result: BearingResult) -> BearingResult:
        """``seen_zeta``: the bearings when OK (set by the decision), else the coarse bearings of the centroids
        found."""
        if result.zeta is not None:
            return result
        if not np.isfinite(result.centroids_px).any():
            return result
        return replace(result, seen_zeta=coarse_bearings(result.centroids_px, self._k, self._d))

    def _roi_blobs(self, small: np.ndarray, rois: Sequence[Roi], min_area: int) -> tuple[list[Blob] | None, str]:
        """The whole frame's blob list found inside ``rois`` only, or None and why it cannot be proved.

        ``small``: the BGR image that is classified (the downsampled frame).
        """
        h, w = small.shape[:2]
        rects = merge_rois(rois, w, h)
        if not rects:
            return None, FALLBACK_EMPTY
        colors = self.colors.bgr()
        # pixels that may be classified outside the regions' interiors (their borders count as outside,
        # except where they are the image's)
        possible = cv2.transform(small, colors.facets)
        for x0, y0, x1, y1 in rects:
            possible[y0 + (y0 > 0):y1 - (y1 < h), x0 + (x0 > 0):x1 - (x1 < w)] = 0
        n_out = cv2.countNonZero(possible.reshape(h, -1))
        if n_out >= min_area:  # a second look, through the wedges (other hues of the classes' saturation out)
            left, right = (cv2.transform(small, side) for side in colors.sides)
            possible = cv2.min(possible, cv2.min(left, right))  # the regions' interiors stay 0
            n_out = cv2.countNonZero(possible.reshape(h, -1))
            if n_out >= min_area:
                return None, FALLBACK_OUTSIDE
        # the regions stacked in one image, an unclassified row between them and on the right: one
        # classification and one labelling for all (components cannot cross unclassified pixels)
        tops: list[int] = []
        rows = 0
        for _, y0, _, y1 in rects:
            tops.append(rows)
            rows += y1 - y0 + 1
        mosaic = np.zeros((rows - 1, max(x1 - x0 for x0, _, x1, _ in rects), 3), np.uint8)
        for (x0, y0, x1, y1), top in zip(rects, tops, strict=True):
            mosaic[top:top + y1 - y0, :x1 - x0] = small[y0:y1, x0:x1]
        lab = colors.classify(mosaic)
        if colors.table[0]:  # a table that classifies black: clear the gaps
            for (x0, y0, x1, y1), top in zip(rects, tops, strict=True):
                lab[top + y1 - y0:top + y1 - y0 + 1] = 0
                lab[top:top + y1 - y0, x1 - x0:] = 0
        if n_out:  # some of them may be on a region's border: is any classified pixel there?
            for (x0, y0, x1, y1), top in zip(rects, tops, strict=True):
                r = lab[top:top + y1 - y0, :x1 - x0]
                if ((y0 > 0 and r[0].any()) or (y1 < h and r[-1].any()) or (x0 > 0 and r[:, 0].any())
                        or (x1 < w and r[:, -1].any())):
                    return None, FALLBACK_BORDER  # a blob there may go on outside its region
        comp, stats, cents = label_components(lab)
        ids: list[int] = []
        origins: list[tuple[int, int]] = []
        for k, (_, top_k, _, _, area) in enumerate(stats[1:, :5].tolist(), start=1):
            if area < min_area:
                continue
            i = len(tops) - 1
            while tops[i] > top_k:
                i -= 1
            ids.append(k)
            origins.append((rects[i][0], rects[i][1] - tops[i]))
        blobs = blobs_of_components(comp, stats, cents, lab, ids, origins, 3)
        blobs.sort(key=blob_order)
        if len({blob_order(b) for b in blobs}) < len(blobs):
            return None, FALLBACK_TIE
        return blobs, ""

    def _decide(self, frame: np.ndarray, blobs: list[Blob]) -> tuple[BearingResult, list[Blob]]:
        """The decision on the frame's blob list (largest first): choose b1, b2, b3, check, refine, bearings.

        The one implementation for both searches. Also returns the chosen blobs once all three are chosen.
        """
        cfg = self.config
        s = cfg.downsample
        h, w = frame.shape[:2]
        nan3 = np.full((3, 2), np.nan)
        area_scale = s * s
        blobs_t = tuple(blobs)
        merge_px = max(1.0, 0.5 * cfg.min_area_px / area_scale)

        chosen: list[Blob] = []
        cents = nan3.copy()
        areas = np.zeros(3)
        missing: list[int] = []
        ambiguous: tuple[int, str] | None = None  # the first ambiguous class and why
        sig = {id(b): b.significant_classes(merge_px, cfg.merge_fraction) for b in blobs}
        for c in (1, 2, 3):
            cands = [b for b in blobs if c in sig[id(b)] or b.cls == c]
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
                                 detail=f"no blob of class {names} with ≥ {cfg.min_area_px:g} px"), []
        if ambiguous is not None:  # that beacon's position is unknown; the others' are good
            cents[ambiguous[0] - 1] = np.nan
            areas[ambiguous[0] - 1] = 0.0
            return BearingResult(Status.AMBIGUOUS, None, cents, areas, blobs=blobs_t, detail=ambiguous[1]), []
        for c, b in zip((1, 2, 3), chosen, strict=True):
            others = [k for k in sig[id(b)] if k != c]
            if others or len({id(x) for x in chosen}) < 3:
                names = ", ".join(f"b{k}" for k in sorted({c, *others}))
                return BearingResult(Status.MERGED, None, cents, areas, blobs=blobs_t,
                                     detail=f"one blob holds the classes {names}"), chosen
        for i in range(3):
            for j in range(i + 1, 3):
                (xi, _, wi, _), (xj, _, wj, _) = chosen[i].bbox, chosen[j].bbox
                gap = max(xj - (xi + wi), xi - (xj + wj)) * s
                if gap < cfg.min_gap_px:
                    return BearingResult(Status.MERGED, None, cents, areas, blobs=blobs_t,
                                         detail=f"b{i + 1} and b{j + 1} are {max(gap, 0)} px apart "
                                                f"(< {cfg.min_gap_px:g})"), chosen
        m = cfg.edge_margin_px
        for c, b in zip((1, 2, 3), chosen, strict=True):
            x, y, bw, bh = b.bbox
            if x * s <= m or y * s <= m or (x + bw) * s >= w - m or (y + bh) * s >= h - m:
                return BearingResult(Status.AT_IMAGE_EDGE, None, cents, areas, blobs=blobs_t,
                                     detail=f"b{c} touches the image border"), chosen
        heights = np.array([b.bbox[3] * s for b in chosen], dtype=float)
        if cfg.refine:
            for i, ref in enumerate(self._refine(frame, chosen, s)):
                if ref is not None:
                    cents[i], areas[i], heights[i] = ref
        aspect = areas / np.maximum(heights, 1.0) ** 2
        worst = int(np.argmin(aspect))
        if aspect[worst] < cfg.min_relative_aspect * aspect.max():
            return BearingResult(Status.PARTIALLY_OCCLUDED, None, cents, areas, blobs=blobs_t,
                                 detail=f"b{worst + 1} is {aspect[worst] / aspect.max():.2f} as wide for its "
                                        f"height as the widest beacon (< {cfg.min_relative_aspect:g})"), chosen
        xn = undistort_to_normalised(cents, self._k, self._d)
        zeta, slope, _ = bearings_from_normalised(xn, formula=cfg.roll_formula,
                                                  pitch_compensation=cfg.pitch_compensation)
        if not math.isfinite(slope) or abs(math.atan(slope)) > cfg.max_roll_rad:
            return BearingResult(Status.TILTED, None, cents, areas, slope, blobs=blobs_t,
                                 detail=f"beacon line slope {slope:.3f} beyond ±{cfg.max_roll_rad} rad"), chosen
        off = line_offset(xn[:, 0], xn[:, 1], slope)
        off_px = np.abs(off - off.mean()) * self.calibration.fy  # residuals about the fitted line
        min_h = min(b.bbox[3] for b in chosen) * s
        if off_px.max() > cfg.collinear_tol * min_h:
            return BearingResult(Status.NOT_COLLINEAR, None, cents, areas, slope, blobs=blobs_t,
                                 detail=f"a centroid is {off_px.max():.1f} px off the beacon line "
                                        f"(> {cfg.collinear_tol:g} × {min_h} px)"), chosen
        if not (zeta[0] > zeta[1] > zeta[2]):
            return BearingResult(Status.OUT_OF_ORDER, None, cents, areas, slope, blobs=blobs_t,
                                 detail="beacons are not in the order 1, 2, 3 from left to right"), chosen
        return BearingResult(Status.OK, zeta, cents, areas, slope, blobs=blobs_t, seen_zeta=zeta.copy()), chosen

    def _refine(self, frame: np.ndarray, chosen: list[Blob], s: int
                ) -> list[tuple[tuple[float, float], float, float] | None]:
        """Centroid, area and height (px) of each chosen blob's pixels of its beacon's class (b1, b2, b3 in
        order) at full resolution, near the blob: its pixels upsampled and grown by one pixel on every side.

        All blobs in one pass: their neighbourhoods are stacked in one mask (one upsampling, one dilation; a
        blob's is separated from the next by empty rows, so the dilation does not mix them) and their frame
        pixels in one image (one colour conversion and classification); then each blob's moments are taken
        on its own block, in coordinates relative to its box in the frame (clipped to the frame).
        """
        fh, fw = frame.shape[:2]
        blocks: list[tuple[int, int, int, int, int, int]] = []  # mosaic row, col; frame y, x; height, width
        if s == 1:
            rows = 0
            for b in chosen:
                x, y, bw, bh = b.bbox
                blocks.append((rows, 0, y, x, bh, bw))
                rows += bh + 1
            near = np.zeros((rows, max(b.bbox[2] for b in chosen)), np.uint8)
            for b, (r, _, _, _, bh, bw) in zip(chosen, blocks, strict=True):
                near[r:r + bh, :bw] = b.mask
        else:
            # masks at rows a, a + bh + 1, … and column 1 of a half-resolution image: upsampled, each blob's
            # grown block is rows [s·a − 1, s·a + s·bh + 1) × columns [1, s·bw + 1], blocks touching only
            rows = 1
            for b in chosen:
                x, y, bw, bh = b.bbox
                blocks.append((s * rows - 1, 1, y * s - 1, x * s - 1, bh * s + 2, bw * s + 2))
                rows += bh + 1
            small = np.zeros((rows, max(b.bbox[2] for b in chosen) + 2), np.uint8)
            r = 1
            for b in chosen:
                small[r:r + b.bbox[3], 1:1 + b.bbox[2]] = b.mask
                r += b.bbox[3] + 1
            up = cv2.resize(small, (small.shape[1] * s, small.shape[0] * s), interpolation=cv2.INTER_NEAREST)
            near = np.asarray(cv2.dilate(up, _K3), dtype=np.uint8)
        crops = np.zeros((*near.shape, 3), np.uint8)
        classes = np.zeros(near.shape[0], np.uint8)
        views: list[tuple[int, int, int, int, int, int]] = []
        for c, (r, col, gy0, gx0, bh, bw) in zip((1, 2, 3), blocks, strict=True):
            x0, y0 = max(0, gx0), max(0, gy0)
            x1, y1 = max(x0, min(fw, gx0 + bw)), max(y0, min(fh, gy0 + bh))  # empty if wholly outside the frame
            r0, c0 = r + y0 - gy0, col + x0 - gx0
            crops[r0:r0 + y1 - y0, c0:c0 + x1 - x0] = frame[y0:y1, x0:x1]
            if (x0, y0, x1, y1) != (gx0, gy0, gx0 + bw, gy0 + bh):  # the block leaves the frame: clip it
                inside = near[r0:r0 + y1 - y0, c0:c0 + x1 - x0].copy()
                near[r:r + bh, col:col + bw] = 0
                near[r0:r0 + y1 - y0, c0:c0 + x1 - x0] = inside
            classes[r:r + bh] = c
            views.append((r0, c0, y1 - y0, x1 - x0, x0, y0))
        mask = np.bitwise_and(near, self.colors.classify(crops) == classes[:, None])  # 1: near and of its class
        out: list[tuple[tuple[float, float], float, float] | None] = []
        for r0, c0, hh, ww, x0, y0 in views:
            block = mask[r0:r0 + hh, c0:c0 + ww]
            mom = cv2.moments(block, binaryImage=True)
            if mom["m00"] <= 0:
                out.append(None)
                continue
            height = cv2.boundingRect(block)[3]
            out.append(((mom["m10"] / mom["m00"] + x0, mom["m01"] / mom["m00"] + y0), float(mom["m00"]),
                        float(height)))
        return out


_K3 = np.ones((3, 3), np.uint8)


def _to_full(c: tuple[float, float], s: int) -> tuple[float, float]:
    """Centroid in a 1/s INTER_AREA image → full-resolution pixel coordinates."""
    if s == 1:
        return c
    return (c[0] * s + (s - 1) / 2.0, c[1] * s + (s - 1) / 2.0)
