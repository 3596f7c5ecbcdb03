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
three ways with identical decisions (``bench/vision.py`` measures them): 256³ expanded fancy indexing,
256³ flat index + ``np.take``, and the 64³ flat index + ``np.take`` this module uses (the fastest: the
262 KB table stays in the CPU cache).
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
        """Per-pixel labels (0 = none, i = class_names[i − 1]) of an 8-bit BGR image."""
        return self.classify_yuv(cv2.cvtColor(bgr, cv2.COLOR_BGR2YUV))

    def classify_yuv(self, yuv: np.ndarray) -> NDArray[np.uint8]:
        """Per-pixel labels of an 8-bit YUV image (as produced by ``cv2.COLOR_BGR2YUV``)."""
        return np.take(self._flat, flat_index(yuv))  # type: ignore[attr-defined]

    def expanded(self) -> NDArray[np.uint8]:
        """The same decisions as a full 256³ table (16 MB; for benchmarks and cross-checks)."""
        r = 1 << QUANT_SHIFT
        return np.ascontiguousarray(self.table.repeat(r, 0).repeat(r, 1).repeat(r, 2))


def flat_index(yuv: np.ndarray) -> NDArray[np.int32]:
    """(Y>>2)<<12 | (U>>2)<<6 | (V>>2) for an (..., 3) uint8 array (int32: 3× faster than intp here)."""
    q = yuv >> QUANT_SHIFT
    return (q[..., 0].astype(np.int32) << 12) | (q[..., 1].astype(np.int32) << 6) | q[..., 2]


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


def load_color_table(path: str | Path, expected_classes: Sequence[str] | None = BEACON_CLASSES) -> ColorTable:
    """Read a colour table; with ``expected_classes`` its class names must be exactly those (in order)."""
    p = Path(path)
    if not p.is_file():
        raise ColorTableError(f"{p}: colour table file does not exist or is not a file")
    try:
        with np.load(p, allow_pickle=False) as npz:
            data = {k: npz[k] for k in npz.files}
    except (OSError, ValueError, EOFError) as e:
        raise ColorTableError(f"{p}: not a readable .npz colour table: {e}") from e
    for key in ("format", "class_names", "quant_shift", "table"):
        if key not in data:
            raise ColorTableError(f"{p}: missing field '{key}'")
    if str(data["format"]) != FORMAT:
        raise ColorTableError(f"{p}: field 'format' is {str(data['format'])!r}, expected {FORMAT!r}")
    if data["quant_shift"].shape != () or int(data["quant_shift"]) != QUANT_SHIFT:
        raise ColorTableError(f"{p}: field 'quant_shift' must be {QUANT_SHIFT}, got {data['quant_shift']}")
    names = tuple(str(n) for n in np.atleast_1d(data["class_names"]))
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
        try:
            raw = json.loads(str(data["summaries"]))
            summaries = tuple(ClassSummary(s["name"], int(s["n_pixels"]), tuple(s["luma_range"]),
                                           int(s["chroma_bins"]), int(s["table_cells"])) for s in raw)
        except (ValueError, KeyError, TypeError) as e:
            raise ColorTableError(f"{p}: field 'summaries' is not valid: {e}") from e
    return ColorTable(names, t, summaries)
