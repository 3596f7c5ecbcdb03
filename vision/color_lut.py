"""Colour classification by a YUV lookup table (§IV-A.2) and its calibration from sample images and masks.

A class is learnt from the sample pixels of one beacon and widened along luminance so that it survives the
change from shade to direct sun, the paper's footnote 13: "the colour's acquired volume is projected into
the hue and saturation plane and then spread over an interval in the luminance axis". Our chroma plane is
the central projection of YUV from black onto the plane Y = 1:

    c = ((U − 128) / Y, (V − 128) / Y)

which a brightness factor g (shade ↔ sun scales B, G, R, hence Y, U − 128, V − 128 by g) leaves unchanged,
just as HLS hue and saturation are unchanged for L ≤ ½. A class is then {(Y, U, V) : c ∈ P, Y ∈ [Y₀, Y₁]}
with P the occupied chroma bins of the samples (outliers dropped, holes closed, dilated by a margin) and
[Y₀, Y₁] the samples' luminance range spread by factors (default ×0.4 … ×2.2).

The decisions are tabulated on a 64³ grid of YUV cells (each channel >> 2). The table can be evaluated
several ways with identical decisions (``bench/vision.py`` measures them): 256³ expanded fancy indexing,
256³ flat index + ``np.take``, the 64³ flat index + ``np.take`` (the fastest of those: the 262 KB table stays
in the CPU cache, but the index costs seven array passes), and the one the pipeline uses:
:class:`BgrClassifier`, the table compiled for BGR pixels, indexed by the image itself read as uint32 (no YUV
image, no index arithmetic).

Where the table need not be applied. :meth:`ColorTable.facets` gives, per class, one linear function of
(Y, U, V) that is ≥ 1 on every colour of the class (a half-space of the chroma plane through the luminance
axis, tangent to the class's cells, found once per table); :class:`BgrClassifier` carries the same half-spaces
for BGR pixels. One ``cv2.transform`` and a ``cv2.countNonZero`` bound the number of beacon-coloured pixels in
a region from above at a fraction of the cost of classifying it — how the tracked search (vision/pipeline.py)
proves that no blob exists outside its regions of interest. The bound holds for every colour: the YUV one is
derived from the cells' corners, the BGR one from all 2²⁴ colours (``tests/unit/test_vision_tracking.py``
checks both on every colour).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from vision.errors import ColorTableError

FORMAT = "rhex-servo colour table v1"
QUANT_SHIFT = 2  # bits dropped per channel: 64 levels
LEVELS = 256 >> QUANT_SHIFT
BEACON_CLASSES: tuple[str, str, str] = ("b1", "b2", "b3")
_MAX_CLASSES = 255

_CHROMA_RANGE = 2.5  # chroma coordinates are clipped to ±this
_CHROMA_BINS = 100  # bins per chroma axis (0.05 per bin)
_Y_FLOOR = 1.0  # keeps the projection finite at Y = 0 (larger values would break its scale invariance)
_BGR_MIN_PX = 256  # smaller images use the 64³ table (no need to compile the 16 MB one for a few pixels)
# OpenCV's BGR → Y weights (B, G, R); only used for a bound whose error is measured, never assumed
_LUMA_BGR = (0.114, 0.587, 0.299)
# BGR → (Y, U − 128, V − 128) for turning the YUV facets' directions into BGR ones (offsets are recomputed)
_BGR_TO_YUV = np.array([[0.114, 0.587, 0.299], [0.436, -0.289, -0.147], [-0.100, -0.515, 0.615]])
_FACET_GAIN = 4.0  # cv2.transform output per unit of the facet function: sharp edges, no saturation inside
_FACET_ANGLES = 720  # directions tried for each class's facet (0.5° apart)


@dataclass(frozen=True)
class ClassParams:
    """How a class is grown from its samples.

    ``luma_spread`` multiplies the samples' luminance range (robust 0.5–99.5 % percentiles), the paper's
    widening along luminance; ``min_luma`` is an absolute floor below which chroma is too noisy to trust;
    ``chroma_margin_bins`` dilates the chroma footprint (bins of 0.05); ``min_count`` drops chroma bins
    with fewer samples than max(min_count, min_fraction · n) as outliers.
    """

    luma_spread: tuple[float, float] = (0.4, 2.2)
    min_luma: float = 14.0
    chroma_margin_bins: int = 1
    min_count: int = 2
    min_fraction: float = 2e-4

    def __post_init__(self) -> None:
        lo, hi = self.luma_spread
        if not (0 < lo <= 1 <= hi) or not all(map(math.isfinite, (lo, hi))):
            raise ColorTableError(f"ClassParams.luma_spread must be (lo ≤ 1, hi ≥ 1), positive, got {self.luma_spread}")
        if self.chroma_margin_bins < 0 or self.min_count < 1:
            raise ColorTableError(f"ClassParams: chroma_margin_bins ≥ 0 and min_count ≥ 1 required, got {self}")


@dataclass(frozen=True)
class ClassSummary:
    """What calibration learnt for one class (for the user and the file's metadata)."""

    name: str
    n_pixels: int
    luma_range: tuple[float, float]
    chroma_bins: int
    table_cells: int


@dataclass(frozen=True, eq=False)
class ColorTable:
    """A quantised YUV lookup table: ``table[Y >> 2, U >> 2, V >> 2]`` = 0 (no class) or 1 + class index."""

    class_names: tuple[str, ...]
    table: NDArray[np.uint8]
    summaries: tuple[ClassSummary, ...] = field(default=())

    def __post_init__(self) -> None:
        t = np.asarray(self.table)
        if t.shape != (LEVELS, LEVELS, LEVELS) or t.dtype != np.uint8:
            raise ColorTableError(f"ColorTable.table must be uint8 of shape {(LEVELS,) * 3}, got {t.dtype} {t.shape}")
        names = tuple(str(n) for n in self.class_names)
        if not names or len(set(names)) != len(names) or len(names) > _MAX_CLASSES:
            raise ColorTableError(f"ColorTable.class_names must be distinct and non-empty, got {names!r}")
        if int(t.max()) > len(names):
            raise ColorTableError(
                f"ColorTable.table holds class {int(t.max())} but only {len(names)} classes are named")
        flat = np.ascontiguousarray(t).reshape(-1)
        flat.setflags(write=False)
        object.__setattr__(self, "class_names", names)
        object.__setattr__(self, "table", flat.reshape(t.shape))
        object.__setattr__(self, "_flat", flat)

    @property
    def flat(self) -> NDArray[np.uint8]:
        """The table as a flat array indexed by (Y>>2)<<12 | (U>>2)<<6 | (V>>2)."""
        return self._flat  # type: ignore[attr-defined,no-any-return]

    def class_index(self, name: str) -> int:
        """Label value (1-based) of class ``name``."""
        return self.class_names.index(name) + 1

    def classify(self, bgr: np.ndarray) -> NDArray[np.uint8]:
        """Per-pixel labels (0 = none, i = class_names[i − 1]) of an 8-bit BGR image.

        Images of at least ``_BGR_MIN_PX`` pixels go through :meth:`bgr` (same decisions, no YUV image).
        """
        if bgr.ndim == 3 and bgr.shape[2] == 3 and bgr.shape[0] * bgr.shape[1] >= _BGR_MIN_PX:
            return self.bgr().classify(bgr)
        return self.classify_yuv(cv2.cvtColor(bgr, cv2.COLOR_BGR2YUV))

    def classify_yuv(self, yuv: np.ndarray) -> NDArray[np.uint8]:
        """Per-pixel labels of an 8-bit YUV image (as produced by ``cv2.COLOR_BGR2YUV``)."""
        return np.take(self._flat, flat_index(yuv))  # type: ignore[attr-defined]

    def bgr(self) -> BgrClassifier:
        """This table compiled for 8-bit BGR pixels (made on first use, ~0.2 s, 16 MB; see BgrClassifier)."""
        cached: BgrClassifier | None = self.__dict__.get("_bgr")
        if cached is None:
            cached = compile_bgr(self)
            object.__setattr__(self, "_bgr", cached)
        return cached

    def facets(self) -> NDArray[np.float32]:
        """(3, 4) matrix for ``cv2.transform`` of a YUV image: channel c − 1 of the output is ≥ 1 wherever the
        table says class c (c = 1, 2, 3; a row of zeros with offset −1 for classes the table lacks).

        A superset, not a classification: the output may also be ≥ 1 for colours outside the class. Computed
        on first use (~20 ms) and kept.
        """
        cached: NDArray[np.float32] | None = self.__dict__.get("_facets")
        if cached is None:
            cached = superset_facets(self.table, min(len(self.class_names), 3))
            cached.setflags(write=False)
            object.__setattr__(self, "_facets", cached)
        return cached

    def expanded(self) -> NDArray[np.uint8]:
        """The same decisions as a full 256³ table (16 MB; for benchmarks and cross-checks)."""
        r = 1 << QUANT_SHIFT
        return np.ascontiguousarray(self.table.repeat(r, 0).repeat(r, 1).repeat(r, 2))


@dataclass(frozen=True, eq=False)
class BgrClassifier:
    """A colour table compiled for 8-bit BGR pixels: what the table says of ``cv2.cvtColor(·, BGR2YUV)``.

    ``table`` (2²⁴,) is indexed by B | G << 8 | R << 16 and was made by converting every BGR colour with
    OpenCV itself, so :meth:`classify` gives exactly ``ColorTable.classify_yuv(cv2.cvtColor(bgr, BGR2YUV))``
    without the YUV image: the image padded to 4 channels by ``cv2.cvtColor`` is read as one uint32 per pixel,
    already the index once masked to 24 bits (the beacons' colours touch few cache lines of the 16 MB table).

    ``facets`` (3, 4): for ``cv2.transform`` of a BGR image, channel c − 1 is ≥ 1 on every colour of class c
    (each offset is the exact minimum over all 2²⁴ colours, with 1 of margin for the transform's rounding); a
    bound on how many pixels of a region may be classified, at a fraction of the cost of classifying it.
    ``luma_error``: the largest difference between OpenCV's Y and ``_LUMA_BGR`` · (B, G, R) over all colours,
    so the mean Y of an image lies within it of the weighted channel means (:meth:`mean_luma_bounds`).
    """

    table: NDArray[np.uint8]
    facets: NDArray[np.float32]
    luma_error: float
    sides: tuple[NDArray[np.float32], NDArray[np.float32]]
    """The side facets (:func:`side_facets`) for BGR: with ``facets``, channel by channel the minimum of the
    three outputs is ≥ 1 on every colour of the class — a tighter bound, for a second look."""

    def classify(self, bgr: np.ndarray) -> NDArray[np.uint8]:
        """Per-pixel labels of an 8-bit BGR image (H, W, 3), a view or not."""
        v = cv2.cvtColor(bgr, cv2.COLOR_BGR2BGRA).view(np.uint32)[..., 0]
        v &= np.uint32(0xFFFFFF)
        return np.take(self.table, v)

    def mean_luma_bounds(self, bgr: np.ndarray) -> tuple[float, float]:
        """Bounds on ``cv2.mean(cv2.cvtColor(bgr, BGR2YUV))[0]`` from the exact channel sums."""
        b, g, r, _ = cv2.sumElems(bgr)
        n = bgr.shape[0] * bgr.shape[1]
        est = (_LUMA_BGR[0] * b + _LUMA_BGR[1] * g + _LUMA_BGR[2] * r) / n
        slack = self.luma_error + 1e-9 * (1.0 + abs(est))
        return est - slack, est + slack


def compile_bgr(colors: ColorTable) -> BgrClassifier:
    """Convert every BGR colour with OpenCV, classify it, and derive the BGR facets (see BgrClassifier)."""
    table = np.empty(1 << 24, np.uint8)
    ramp = np.arange(256, dtype=np.uint8)
    img = np.empty((256, 256, 3), np.uint8)
    img[..., 0] = ramp[None, :]  # B along a row, G down the rows: pixel (g, b) is index b | g << 8
    img[..., 1] = ramp[:, None]
    lin_bg = _LUMA_BGR[0] * img[..., 0].astype(np.float64) + _LUMA_BGR[1] * img[..., 1]
    err = 0.0
    for r in range(256):
        img[..., 2] = r
        yuv = cv2.cvtColor(img, cv2.COLOR_BGR2YUV)
        table[r << 16:(r + 1) << 16] = colors.classify_yuv(yuv).reshape(-1)
        err = max(err, float(np.abs(yuv[..., 0] - (lin_bg + _LUMA_BGR[2] * r)).max()))
    table.setflags(write=False)
    n = min(len(colors.class_names), 3)
    members = [np.flatnonzero(table == c) for c in range(1, n + 1)]
    radial = _bgr_rows(colors.facets(), members)
    left, right = side_facets(colors.table, n)
    return BgrClassifier(table, radial, err, (_bgr_rows(left, members), _bgr_rows(right, members)))


def _bgr_rows(yuv_rows: NDArray[np.float32], members: list[NDArray[np.intp]]) -> NDArray[np.float32]:
    """YUV facet rows → BGR rows: the same directions, each offset the exact minimum over the class's colours
    (``members``: their indices B | G << 8 | R << 16) plus 1.5."""
    rows = np.zeros((3, 4), np.float64)
    rows[:, 3] = -1.0  # "never": classes the table lacks
    yuv = yuv_rows.astype(np.float64)
    for c, idx in enumerate(members, start=1):
        if not len(idx):
            continue
        if not yuv[c - 1, :3].any():  # no half-space holds this class: always "may be"
            rows[c - 1] = (0.0, 0.0, 0.0, 255.0)
            continue
        w = yuv[c - 1, :3] @ _BGR_TO_YUV  # the YUV facet's direction, in BGR
        f = w[0] * (idx & 255) + w[1] * ((idx >> 8) & 255) + w[2] * (idx >> 16)
        rows[c - 1] = (*w, 1.5 - float(f.min()))
    out = rows.astype(np.float32)
    out.setflags(write=False)
    return out


def flat_index(yuv: np.ndarray) -> NDArray[np.int32]:
    """(Y>>2)<<12 | (U>>2)<<6 | (V>>2) for an (..., 3) uint8 array (int32: 3× faster than intp here)."""
    q = yuv >> QUANT_SHIFT
    return (q[..., 0].astype(np.int32) << 12) | (q[..., 1].astype(np.int32) << 6) | q[..., 2]


def superset_facets(table: NDArray[np.uint8], n_classes: int = 3) -> NDArray[np.float32]:
    """Per class c ≤ 3 the tightest half-space p·(U − 128) + q·(V − 128) − r·Y ≥ 0 holding every YUV value of
    every cell ``table == c``, as a row (−k·r, k·p, k·q, −128·k·(p + q) + 1.5) of a ``cv2.transform`` matrix.

    For a direction (p, q) the half-space holds a cell [Y₀, Y₁] × [U₀, U₁] × [V₀, V₁] iff r·Y ≤ m for all Y
    in [Y₀, Y₁], with m = min p·(U − 128) + min q·(V − 128) over the cell's corners; r is the smallest such
    bound over the cells, and the direction is the one of the largest r (most of the neutral colours outside).
    On the class the function is ≥ 0, so k·f + 1.5 ≥ 1.5 and the uint8 output is ≥ 1 (1.5 leaves 1 of margin
    for cv2.transform's rounding, fixed-point or float). A class whose cells no half-space holds (a cell
    reaching Y = 0 with colour on both sides) gets an output that is always 255: no region is then ever
    proved free of it.
    """
    if not 1 <= n_classes <= 3:
        raise ColorTableError(f"superset_facets: 1 to 3 classes (one cv2.transform), got {n_classes}")
    rows = np.zeros((3, 4), np.float64)
    rows[:, 3] = -1.0  # "never": classes the table lacks
    theta = np.linspace(0.0, 2.0 * math.pi, _FACET_ANGLES, endpoint=False)
    p, q = np.cos(theta)[:, None], np.sin(theta)[:, None]
    step = 1 << QUANT_SHIFT
    for c in range(1, n_classes + 1):
        cells = np.argwhere(table == c).astype(np.float64)
        if not len(cells):
            continue
        y0, y1 = cells[:, 0] * step, cells[:, 0] * step + step - 1
        u0, v0 = cells[:, 1] * step - 128.0, cells[:, 2] * step - 128.0
        u1, v1 = u0 + step - 1, v0 + step - 1
        m = np.minimum(p * u0, p * u1) + np.minimum(q * v0, q * v1)  # (angles, cells)
        with np.errstate(divide="ignore", invalid="ignore"):
            bound = np.where(m >= 0, m / y1, np.where(y0 > 0, m / np.maximum(y0, 1.0), -np.inf))
        r_of_angle = bound.min(axis=1)
        best = int(np.argmax(r_of_angle))
        r = float(r_of_angle[best])
        if not math.isfinite(r):
            rows[c - 1] = (0.0, 0.0, 0.0, 255.0)
            continue
        k, pb, qb = _FACET_GAIN, float(p[best, 0]), float(q[best, 0])
        rows[c - 1] = (-k * r, k * pb, k * qb, -128.0 * k * (pb + qb) + 1.5)
    return rows.astype(np.float32)


def side_facets(table: NDArray[np.uint8], n_classes: int = 3) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Per class c ≤ 3 two half-spaces n·(U − 128, V − 128) ≥ m through (near) the grey axis, at the largest
    and the smallest hue of the class's cells: with :func:`superset_facets` a wedge of the chroma plane (the
    radial facet alone lets through colours of the class's saturation but another hue). Rows as there; m is
    the minimum of n·(U − 128, V − 128) over the cells' corners, so every YUV value of the class gives ≥ 1.5.
    """
    if not 1 <= n_classes <= 3:
        raise ColorTableError(f"side_facets: 1 to 3 classes (one cv2.transform), got {n_classes}")
    sides = (np.zeros((3, 4), np.float64), np.zeros((3, 4), np.float64))
    for rows in sides:
        rows[:, 3] = -1.0
    step = 1 << QUANT_SHIFT
    for c in range(1, n_classes + 1):
        cells = np.argwhere(table == c).astype(np.float64)
        if not len(cells):
            continue
        u0, v0 = cells[:, 1] * step - 128.0, cells[:, 2] * step - 128.0
        u1, v1 = u0 + step - 1, v0 + step - 1
        mid = math.atan2(float((v0 + v1).sum()), float((u0 + u1).sum()))
        corners_u = np.concatenate([u0, u0, u1, u1])
        corners_v = np.concatenate([v0, v1, v0, v1])
        rel = (np.arctan2(corners_v, corners_u) - mid + math.pi) % (2 * math.pi) - math.pi
        for rows, edge, turn in ((sides[0], float(rel.max()), -math.pi / 2), (sides[1], float(rel.min()), math.pi / 2)):
            a = mid + edge + turn  # the inward normal of the line at the extreme hue
            p, q = math.cos(a), math.sin(a)
            m = float((np.minimum(p * u0, p * u1) + np.minimum(q * v0, q * v1)).min())
            k = _FACET_GAIN
            rows[c - 1] = (0.0, k * p, k * q, -128.0 * k * (p + q) - k * m + 1.5)
    return sides[0].astype(np.float32), sides[1].astype(np.float32)


def _chroma_bins(y: NDArray[np.float64], u: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.intp]:
    """Flat chroma bin of each colour: central projection from black onto Y = 1, clipped and binned."""
    denom = y + _Y_FLOOR
    a = np.clip((u - 128.0) / denom, -_CHROMA_RANGE, _CHROMA_RANGE)
    b = np.clip((v - 128.0) / denom, -_CHROMA_RANGE, _CHROMA_RANGE)
    scale = (_CHROMA_BINS - 1) / (2 * _CHROMA_RANGE)
    ia = np.rint((a + _CHROMA_RANGE) * scale).astype(np.intp)
    ib = np.rint((b + _CHROMA_RANGE) * scale).astype(np.intp)
    return ia * _CHROMA_BINS + ib


def _cell_centres() -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    c = (np.arange(LEVELS) << QUANT_SHIFT) + ((1 << QUANT_SHIFT) - 1) / 2.0
    y, u, v = np.meshgrid(c, c, c, indexing="ij")
    return y, u, v


def learn_class(yuv_pixels: NDArray[np.uint8], params: ClassParams) -> tuple[NDArray[np.bool_], tuple[float, float]]:
    """Chroma footprint (bins × bins bool) and widened luminance interval of one class's sample pixels (N, 3)."""
    px = np.asarray(yuv_pixels, dtype=np.float64).reshape(-1, 3)
    n = len(px)
    bins = _chroma_bins(px[:, 0], px[:, 1], px[:, 2])
    counts = np.bincount(bins, minlength=_CHROMA_BINS ** 2).reshape(_CHROMA_BINS, _CHROMA_BINS)
    keep = counts >= max(params.min_count, params.min_fraction * n)
    if not keep.any():
        keep = counts > 0
    occ = keep.astype(np.uint8)
    closed = cv2.morphologyEx(occ, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))  # a "simply connected" volume
    occ = np.asarray(closed, dtype=np.uint8)
    m = params.chroma_margin_bins
    if m > 0:
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * m + 1, 2 * m + 1))
        occ = np.asarray(cv2.dilate(occ, kernel), dtype=np.uint8)
    y_lo, y_hi = np.percentile(px[:, 0], [0.5, 99.5])
    lo = max(params.min_luma, y_lo * params.luma_spread[0])
    hi = min(255.0, y_hi * params.luma_spread[1])
    return occ.astype(bool), (float(lo), float(hi))


def build_color_table(
    samples: Sequence[tuple[np.ndarray, np.ndarray, str]],
    class_names: Sequence[str] = BEACON_CLASSES,
    params: ClassParams | None = None,
) -> ColorTable:
    """Learn a table from (BGR image, mask, class name) samples; non-zero mask pixels belong to the class.

    Cells claimed by more than one class are left unclassified (an ambiguous colour must not pick a beacon).
    """
    prm = params or ClassParams()
    names = tuple(class_names)
    pixels: dict[str, list[np.ndarray]] = {n: [] for n in names}
    for k, (image, mask, name) in enumerate(samples):
        if name not in pixels:
            raise ColorTableError(f"sample {k}: class {name!r} is not one of {names}")
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ColorTableError(f"sample {k}: image must be 8-bit BGR, got {image.dtype} {image.shape}")
        if mask.shape[:2] != image.shape[:2]:
            raise ColorTableError(f"sample {k}: mask size {mask.shape[:2]} differs from image size {image.shape[:2]}")
        m = mask if mask.ndim == 2 else mask.max(axis=2)
        yuv = cv2.cvtColor(image, cv2.COLOR_BGR2YUV)
        pixels[name].append(yuv[m != 0])
    missing = [n for n, p in pixels.items() if sum(len(a) for a in p) == 0]
    if missing:
        raise ColorTableError(
            f"no sample pixels for class(es) {missing}; give at least one sample with a non-empty mask")
    y, u, v = _cell_centres()
    cell_bins = _chroma_bins(y, u, v)
    table = np.zeros((LEVELS,) * 3, np.uint8)
    claimed = np.zeros((LEVELS,) * 3, np.uint8)
    summaries = []
    masks = []
    for i, name in enumerate(names):
        px = np.concatenate(pixels[name])
        occ, (lo, hi) = learn_class(px, prm)
        member = occ.reshape(-1)[cell_bins] & (y >= lo) & (y <= hi)
        masks.append(member)
        claimed += member
        table[member] = i + 1
        summaries.append((name, len(px), (lo, hi), int(occ.sum())))
    table[claimed > 1] = 0
    out = [ClassSummary(n, cnt, lr, cb, int(((table == i + 1)).sum()))
           for i, (n, cnt, lr, cb) in enumerate(summaries)]
    return ColorTable(names, table, tuple(out))


# ----------------------------------------------------------------------------------------------------------
# files


def save_color_table(path: str | Path, table: ColorTable) -> None:
    """Write a colour table as .npz: format, class_names, quant_shift, table (64³ uint8), summaries (JSON)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    summaries = json.dumps([s.__dict__ for s in table.summaries])
    with open(p, "wb") as fh:
        np.savez_compressed(fh, format=np.array(FORMAT), class_names=np.array(table.class_names),
                            quant_shift=np.array(QUANT_SHIFT), table=table.table, summaries=np.array(summaries))


def _shown(field: np.ndarray) -> str:
    """A field's value for a message: the string itself, or what kind of array it is (never all of it)."""
    if field.shape == () and field.dtype.kind in "US":
        return repr(str(field))
    return f"an array of {field.dtype} {field.shape}"


def load_color_table(path: str | Path, expected_classes: Sequence[str] | None = BEACON_CLASSES) -> ColorTable:
    """Read a colour table; with ``expected_classes`` its class names must be exactly those (in order)."""
    p = Path(path)
    if not p.is_file():
        raise ColorTableError(f"{p}: colour table file does not exist or is not a file")
    try:
        loaded = np.load(p, allow_pickle=False)
        if not isinstance(loaded, np.lib.npyio.NpzFile):
            raise ColorTableError(f"{p}: not a readable .npz colour table: a single array, not an .npz archive")
        with loaded as npz:
            data = {k: npz[k] for k in npz.files}
    except ColorTableError:
        raise
    except Exception as e:  # zipfile, zlib and numpy's .npy header parser fail in many ways on a corrupt file
        raise ColorTableError(f"{p}: not a readable .npz colour table: {type(e).__name__}: {e}") from e
    for key in ("format", "class_names", "quant_shift", "table"):
        if key not in data:
            raise ColorTableError(f"{p}: missing field '{key}'")
    for key in ("format", "class_names", "quant_shift", "table", "summaries"):
        if key in data and not isinstance(data[key], np.ndarray):  # NpzFile gives a non-.npy member as bytes
            raise ColorTableError(f"{p}: field '{key}' is not a .npy array")
    fmt = data["format"]
    if fmt.shape != () or fmt.dtype.kind not in "US" or str(fmt) != FORMAT:
        raise ColorTableError(f"{p}: field 'format' is {_shown(fmt)}, expected {FORMAT!r}")
    shift = data["quant_shift"]
    if shift.shape != () or shift.dtype.kind not in "biuf" or shift != QUANT_SHIFT:
        raise ColorTableError(f"{p}: field 'quant_shift' must be {QUANT_SHIFT}, got {shift}")
    listed = np.atleast_1d(data["class_names"])
    if listed.ndim != 1 or listed.dtype.kind not in "US" or not 0 < listed.size <= _MAX_CLASSES:
        raise ColorTableError(f"{p}: field 'class_names' must list 1 to {_MAX_CLASSES} names, got {_shown(listed)}")
    names = tuple(str(n) for n in listed)
    if expected_classes is not None and names != tuple(expected_classes):
        raise ColorTableError(
            f"{p}: field 'class_names' is {list(names)}, but this use needs the classes {list(expected_classes)}"
        )
    t = data["table"]
    if t.dtype != np.uint8 or t.shape != (LEVELS,) * 3:
        raise ColorTableError(f"{p}: field 'table' must be uint8 of shape {(LEVELS,) * 3}, got {t.dtype} {t.shape}")
    if int(t.max()) > len(names):
        raise ColorTableError(f"{p}: field 'table' holds class {int(t.max())} but only {len(names)} classes are named")
    summaries: tuple[ClassSummary, ...] = ()
    if "summaries" in data:
        text = data["summaries"]
        if text.shape != () or text.dtype.kind not in "US":
            raise ColorTableError(f"{p}: field 'summaries' is not valid: expected a JSON text, got {_shown(text)}")
        try:
            raw = json.loads(str(text))
            summaries = tuple(ClassSummary(s["name"], int(s["n_pixels"]), tuple(s["luma_range"]),
                                           int(s["chroma_bins"]), int(s["table_cells"])) for s in raw)
        except (ValueError, KeyError, TypeError, OverflowError, RecursionError) as e:  # Infinity, deep nesting
            raise ColorTableError(f"{p}: field 'summaries' is not valid: {type(e).__name__}: {e}") from e
    return ColorTable(names, t, summaries)
