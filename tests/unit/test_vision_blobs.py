"""Blob extraction: column-run restricted components equal OpenCV's whole-frame components."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vision.blobs import DIRECT_MAX_PX, blob_order, extract_blobs


def random_labels(rng: np.random.Generator, h: int = 120, w: int = 160) -> np.ndarray:
    lab = np.zeros((h, w), np.uint8)
    for _ in range(rng.integers(3, 12)):
        x, y = rng.integers(0, w - 5), rng.integers(0, h - 5)
        cv2.rectangle(lab, (int(x), int(y)), (int(x + rng.integers(1, 25)), int(y + rng.integers(1, 40))),
                      int(rng.integers(1, 4)), -1)
    speck = rng.random((h, w)) < 0.01
    lab[speck] = rng.integers(1, 4, speck.sum())
    return lab


@pytest.mark.parametrize("seed", range(8))
def test_same_components_as_whole_frame(seed: int) -> None:
    rng = np.random.default_rng(seed)
    lab = random_labels(rng)
    min_area = 6
    blobs = extract_blobs(lab, 3, min_area)
    n, comp, stats, cents = cv2.connectedComponentsWithStats((lab > 0).astype(np.uint8), connectivity=4)
    ref = sorted(
        ((int(stats[k, 4]), tuple(int(v) for v in stats[k, :4]), (float(cents[k, 0]), float(cents[k, 1])),
          tuple(np.bincount(lab[comp == k], minlength=4)[:4].tolist()))
         for k in range(1, n) if stats[k, 4] >= min_area),
        key=lambda t: (-t[0], t[1]),
    )
    got = sorted(((b.area, b.bbox, b.centroid, b.class_counts) for b in blobs), key=lambda t: (-t[0], t[1]))
    assert len(got) == len(ref)
    for g, r in zip(got, ref, strict=True):
        assert g[0] == r[0] and g[1] == r[1] and g[3] == r[3]
        assert g[2] == pytest.approx(r[2])
    assert [b.area for b in blobs] == sorted((b.area for b in blobs), reverse=True)


def test_four_connectivity_and_classes() -> None:
    lab = np.zeros((20, 20), np.uint8)
    lab[2:6, 2:6] = 1
    lab[6:10, 6:10] = 2  # touches the first only diagonally: separate under 4-connectivity
    lab[12:16, 2:10] = 3
    lab[12:16, 10:14] = 1  # touches class 3 along an edge: one blob with two classes
    blobs = extract_blobs(lab, 3, 4)
    assert len(blobs) == 3
    mixed = blobs[0]
    assert mixed.area == 48 and mixed.class_counts == (0, 16, 0, 32) and mixed.cls == 3
    assert mixed.significant_classes(10, 0.2) == [1, 3]
    assert mixed.mask.shape == (4, 12) and (mixed.mask == 255).all()
    assert {b.cls for b in blobs[1:]} == {1, 2}


def test_empty_and_small() -> None:
    assert extract_blobs(np.zeros((10, 10), np.uint8), 3, 1) == []
    lab = np.zeros((10, 10), np.uint8)
    lab[3, 3] = 2
    assert extract_blobs(lab, 3, 2) == []
    assert len(extract_blobs(lab, 3, 1)) == 1


def _exact(b_mask: np.ndarray, bbox: tuple[int, int, int, int]) -> tuple[float, float]:
    """Mean pixel coordinate from integer sums relative to the box, then the box's origin added."""
    ys, xs = np.nonzero(b_mask)
    n = len(xs)
    return int(xs.sum()) / n + bbox[0], int(ys.sum()) / n + bbox[1]


@pytest.mark.parametrize("seed", range(6))
def test_centroids_are_exact_and_do_not_depend_on_where_the_search_started(seed: int) -> None:
    """A blob found in a window around it (``origin``: the direct path) is the blob found in the whole image
    (the column-run path), bit for bit: a whole component inside a window is still one component there."""
    rng = np.random.default_rng(100 + seed)
    lab = random_labels(rng, 200, 260)  # 52 000 px: the column-run path
    assert lab.size > DIRECT_MAX_PX
    whole = extract_blobs(lab, 3, 6)
    assert whole and [blob_order(b) for b in whole] == sorted(blob_order(b) for b in whole)
    for b in whole:
        assert b.centroid == _exact(b.mask, b.bbox)
        x, y, w, h = b.bbox
        x0, y0 = max(0, x - int(rng.integers(1, 9))), max(0, y - int(rng.integers(1, 9)))
        x1, y1 = min(lab.shape[1], x + w + int(rng.integers(1, 9))), min(lab.shape[0], y + h + 9)
        (c,) = [c for c in extract_blobs(lab[y0:y1, x0:x1], 3, 6, origin=(x0, y0)) if c.bbox == b.bbox]
        assert (c.cls, c.area, c.centroid, c.class_counts) == (b.cls, b.area, b.centroid, b.class_counts)
        assert np.array_equal(c.mask, b.mask)
