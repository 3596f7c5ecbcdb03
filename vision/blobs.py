"""Blob extraction: 4-connected components of classified pixels with mass, centroid and class (§IV-A.2).

Components are found on the union of all classes, so two beacons whose images touch form one component
whose class histogram has two significant classes — which is how a merge is recognised instead of
silently returning one biased centroid.

Speed: OpenCV's component statistics pass costs ~5× the labelling itself on a whole frame. Components
cannot cross a column without foreground pixels, so the frame is cut into runs of foreground columns; a
run with fewer foreground pixels than ``min_area`` cannot hold a blob and is skipped, and
``cv2.connectedComponentsWithStats`` runs only on the remaining runs' bounding boxes. A small label image (a
tracked region of interest) is labelled in one call. Either way the result is identical to one call on the
whole frame (``tests/unit/test_vision_blobs.py`` checks it).

Every field of a :class:`Blob` depends only on the component's own pixels, never on where the search that
found it started: the centroid is the mean of the pixel coordinates relative to the blob's bounding box plus
the box's origin. So a blob found in a region of interest (``origin``) is bit for bit the blob found in the
whole frame — what the tracked search of :mod:`vision.pipeline` relies on.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

DIRECT_MAX_PX = 24_000
"""Label images up to this many pixels are labelled in one call (faster than column runs for small images)."""


@dataclass(frozen=True)
class Blob:
    """One connected component, in the coordinates of the label image it was found in (plus ``origin``).

    ``class_counts[c]`` is the number of its pixels of class c (index 0 unused); ``cls`` the majority class;
    ``bbox`` = (x, y, w, h) in pixels; ``centroid`` = (x, y) of all its pixels; ``mask`` its pixels inside
    ``bbox`` (uint8, 255 = in the blob), for refinements.
    """

    cls: int
    area: int
    centroid: tuple[float, float]
    bbox: tuple[int, int, int, int]
    class_counts: tuple[int, ...]
    mask: NDArray[np.uint8]

    def significant_classes(self, min_pixels: float, min_fraction: float) -> list[int]:
        """Classes with at least ``min_pixels`` and ``min_fraction`` of the blob's pixels."""
        return [c for c, n in enumerate(self.class_counts)
                if c > 0 and n >= min_pixels and n >= min_fraction * self.area]


def _column_runs(mask01: NDArray[np.uint8], min_area: int) -> list[tuple[int, int]]:
    """[x0, x1) runs of columns holding foreground, with at least ``min_area`` foreground pixels each."""
    counts = cv2.reduce(mask01, 0, cv2.REDUCE_SUM, dtype=cv2.CV_32S).ravel()
    occupied = counts > 0
    if not occupied.any():
        return []
    edges = np.flatnonzero(np.diff(np.concatenate([[False], occupied, [False]]).astype(np.int8)))
    starts, stops = edges[0::2], edges[1::2]
    csum = np.concatenate([[0], np.cumsum(counts)])
    keep = (csum[stops] - csum[starts]) >= min_area
    return list(zip(starts[keep].tolist(), stops[keep].tolist(), strict=True))


def blobs_of_components(comp: np.ndarray, stats: np.ndarray, cents: np.ndarray, labels: NDArray[np.uint8],
                        ids: list[int], origins: list[tuple[int, int]], n_classes: int) -> list[Blob]:
    """Blobs of the components ``ids`` of :func:`label_components` (``comp``, ``stats``, ``cents``) of
    ``labels``; ``origins[i]`` is added to component ``ids[i]``'s coordinates (where its part of ``labels``
    lies in the frame).

    The centroid: OpenCV's centroid is the exact integer sum of the coordinates divided by the area, so
    rounding centroid × area gives the sum back exactly; relative to the box it is then divided again and the
    box's frame origin added — the same float whichever image the component was found in.
    """
    out: list[Blob] = []
    st = stats.tolist()
    cs = cents.tolist()
    for k, (ox, oy) in zip(ids, origins, strict=True):
        x, y, w, h, area = st[k][:5]
        box = comp[y:y + h, x:x + w]
        mask = cv2.compare(box, k, cv2.CMP_EQ)  # type: ignore[call-overload]  # 255 in the blob
        # the box's labels with the other components' pixels zeroed: counts of classes 1.. are the blob's
        counts = np.bincount(cv2.bitwise_and(labels[y:y + h, x:x + w], mask).ravel(),
                             minlength=n_classes + 1)[: n_classes + 1].tolist()
        counts[0] = 0  # a blob's pixels are all classified
        cls = max(range(1, n_classes + 1), key=lambda c: (counts[c], -c))  # the first of the largest
        m10 = round(cs[k][0] * area) - area * x  # sums of box-relative coordinates: exact integers
        m01 = round(cs[k][1] * area) - area * y
        bx, by = x + ox, y + oy  # integer box origin first, then the fraction: no rounding
        out.append(Blob(cls, area, (m10 / area + bx, m01 / area + by), (bx, by, w, h), tuple(counts), mask))
    return out


def label_components(labels: NDArray[np.uint8]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """4-connected components of the classified pixels of ``labels``: (component image, stats, centroids)."""
    _, comp, stats, cents = cv2.connectedComponentsWithStats(labels, connectivity=4, ltype=cv2.CV_32S)
    return comp, stats, cents


def _components(labels: NDArray[np.uint8], origin: tuple[int, int], n_classes: int, min_area: int,
                out: list[Blob]) -> None:
    """Append the blobs of ``labels`` to ``out``, coordinates plus ``origin``."""
    comp, stats, cents = label_components(labels)
    ids = (np.flatnonzero(stats[1:, cv2.CC_STAT_AREA] >= min_area) + 1).tolist()
    out.extend(blobs_of_components(comp, stats, cents, labels, ids, [origin] * len(ids), n_classes))


def extract_blobs(labels: NDArray[np.uint8], n_classes: int, min_area: int,
                  origin: tuple[int, int] = (0, 0)) -> list[Blob]:
    """Blobs of at least ``min_area`` pixels in a class-label image (0 = background), in :func:`blob_order`.

    ``origin`` (x, y) is added to every coordinate: the position of ``labels`` in a larger image.
    """
    found: list[Blob] = []
    if labels.size <= DIRECT_MAX_PX:
        _components(labels, origin, n_classes, min_area, found)
    else:
        mask01 = np.minimum(labels, 1)
        for x0, x1 in _column_runs(mask01, min_area):
            rows = np.flatnonzero(cv2.reduce(mask01[:, x0:x1], 1, cv2.REDUCE_MAX).ravel())
            y0, y1 = int(rows[0]), int(rows[-1]) + 1
            _components(labels[y0:y1, x0:x1], (origin[0] + x0, origin[1] + y0), n_classes, min_area, found)
    found.sort(key=blob_order)
    return found


def blob_order(b: Blob) -> tuple[int, int, int]:
    """Largest first, then top to bottom, then left to right (the box's origin): an order of the blobs that
    depends only on them, not on where the search for them started."""
    return (-b.area, b.bbox[1], b.bbox[0])
