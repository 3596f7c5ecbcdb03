"""Tracking the beacons' regions of interest from frame to frame: an explicit state that the caller owns.

:class:`~vision.pipeline.BeaconPipeline` is stateless; :meth:`~vision.pipeline.BeaconPipeline.search` can
search a frame inside given regions of interest (ROIs) and gives the whole frame's result bit for bit whenever
it uses them (else it searches the whole frame itself). What this module adds is only *where to look*:

- after an OK frame, one ROI per beacon: its blob's box moved by the box's motion since the frame before (a
  constant-velocity prediction) and grown by ``margin_px`` plus ``margin_frac`` of its size plus the motion
  (plus ``unknown_motion_px`` while the motion is not known yet);
  and one per other blob of that frame (up to ``MAX_OTHER_ROIS``, largest first: beacon-coloured things that
  are not beacons), moved by the beacons' mean motion — else their pixels outside the beacons' ROIs would
  send every frame to the whole-frame search;
- no ROIs — a whole-frame search — on the first frame, after any frame that is not OK, and on at least one
  frame in every ``full_search_every``.

Because a tracked result equals the untracked one, the state never changes *what* is reported, only how long
it takes: replay (``rhex-servo replay``, which sees one recorded frame in 30) runs untracked and still agrees
with the live, tracked vision process. :func:`track` is the pure step (state in, state out);
:class:`BeaconTracker` holds the state of one camera stream.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from vision.pipeline import BeaconPipeline, BearingResult, FrameSearch, Roi

DEFAULT_FULL_SEARCH_EVERY = 30
"""One whole-frame search per second at 30 frames/s (``[vision] full_search_every``)."""
MAX_OTHER_ROIS = 6


@dataclass(frozen=True)
class TrackMargins:
    """How much larger than the predicted box an ROI is, on each side (pixels of the classified image):
    ``margin_px`` + ``margin_frac`` × the box's width (height) + the box's last motion along that axis.

    On the walking sequence of ``bench/vision.py`` the constant-velocity prediction of a box centre is off by
    ≤ 1 px across and ≤ 3 px up or down at the 95th percentile (≤ 5.5 px: the gait's bobbing), box sizes
    change by ≤ 2 px a frame; these margins miss none of its frames. A miss only costs a whole-frame search.
    """

    margin_px: int = 3
    margin_frac: float = 0.05
    unknown_motion_px: int = 6
    """Added while the motion is unknown (the first frame after a whole-frame search without a state)."""

    def __post_init__(self) -> None:
        if self.margin_px < 1 or self.unknown_motion_px < 0 or not 0.0 <= self.margin_frac <= 4.0:
            raise ValueError(f"TrackMargins: margin_px ≥ 1, unknown_motion_px ≥ 0 and 0 ≤ margin_frac ≤ 4 "
                             f"required, got {self}")


@dataclass(frozen=True)
class TrackState:
    """What the last frame taught about where to look next.

    ``boxes``: the chosen blobs' boxes of b1, b2, b3 in the last frame (:data:`~vision.pipeline.Roi`);
    ``motion``: each box centre's displacement (dx, dy) since the frame before, None when unknown (no
    previous state); ``since_full``: frames since the last whole-frame search; ``others``: the boxes of the
    frame's other blobs.
    """

    boxes: tuple[Roi, ...]
    motion: tuple[tuple[float, float], ...] | None
    since_full: int
    others: tuple[Roi, ...] = ()

    def rois(self, margins: TrackMargins | None = None) -> list[Roi]:
        """The ROIs to search in the next frame (not clipped: the pipeline clips and merges them)."""
        m = margins or TrackMargins()
        motion = self.motion if self.motion is not None else ((0.0, 0.0),) * len(self.boxes)
        base = m.margin_px + (m.unknown_motion_px if self.motion is None else 0)
        out: list[Roi] = []
        mean = (sum(d[0] for d in motion) / max(len(motion), 1), sum(d[1] for d in motion) / max(len(motion), 1))
        for (x0, y0, x1, y1), (dx, dy) in zip(self.boxes + self.others, motion + (mean,) * len(self.others),
                                              strict=True):
            gx = base + math.ceil(m.margin_frac * (x1 - x0) + abs(dx))
            gy = base + math.ceil(m.margin_frac * (y1 - y0) + abs(dy))
            sx, sy = round(dx), round(dy)
            out.append((x0 + sx - gx, y0 + sy - gy, x1 + sx + gx, y1 + sy + gy))
        return out


def _centre(box: Roi) -> tuple[float, float]:
    return ((box[0] + box[2]) / 2.0, (box[1] + box[3]) / 2.0)


def next_state(state: TrackState | None, found: FrameSearch) -> TrackState | None:
    """The state after a frame: boxes of an OK frame, or None (search the next frame whole)."""
    if not found.result.ok or len(found.chosen) != 3:
        return None
    motion: tuple[tuple[float, float], ...] | None = None
    if state is not None and len(state.boxes) == 3:
        motion = tuple((c[0] - p[0], c[1] - p[1])
                       for c, p in zip(map(_centre, found.chosen), map(_centre, state.boxes), strict=True))
    since = state.since_full + 1 if (state is not None and found.from_rois) else 0
    chosen = set(found.chosen)
    others = [r for r in ((b.bbox[0], b.bbox[1], b.bbox[0] + b.bbox[2], b.bbox[1] + b.bbox[3])
                          for b in found.result.blobs) if r not in chosen]
    return TrackState(found.chosen, motion, since, tuple(others[:MAX_OTHER_ROIS]))


def track(pipeline: BeaconPipeline, frame: np.ndarray, state: TrackState | None, *,
          full_search_every: int = DEFAULT_FULL_SEARCH_EVERY, margins: TrackMargins | None = None,
          name: str = "frame") -> tuple[FrameSearch, TrackState | None]:
    """One frame with tracking: the search (its result is the untracked one) and the next state.

    The frame is searched whole when ``state`` is None or ``state.since_full + 1 ≥ full_search_every``.
    Raises FrameError like the pipeline for a wrong-format frame.
    """
    if full_search_every < 1:
        raise ValueError(f"full_search_every must be ≥ 1, got {full_search_every}")
    rois = None
    if state is not None and state.since_full + 1 < full_search_every:
        rois = state.rois(margins)
    found = pipeline.search(frame, name, rois)
    return found, next_state(state, found)


class BeaconTracker:
    """The pipeline plus the tracking state of one camera stream: call it like the pipeline.

    ``searches`` counts the frames by how they were searched (``rois``, ``whole frame``, ``whole frame
    (fallback)``); ``fallbacks`` counts the reasons the ROIs were not enough. :meth:`reset` forgets the state
    (the next frame is searched whole), e.g. after a gap in the stream.
    """

    def __init__(self, pipeline: BeaconPipeline, full_search_every: int = DEFAULT_FULL_SEARCH_EVERY,
                 margins: TrackMargins | None = None) -> None:
        if full_search_every < 1:
            raise ValueError(f"full_search_every must be ≥ 1, got {full_search_every}")
        self.pipeline = pipeline
        self.full_search_every = full_search_every
        self.margins = margins or TrackMargins()
        self.state: TrackState | None = None
        self.last: FrameSearch | None = None
        self.searches: Counter[str] = Counter()
        self.fallbacks: Counter[str] = Counter()

    def __call__(self, frame: np.ndarray, name: str = "frame") -> BearingResult:
        """The frame's result (identical to ``pipeline(frame)``), updating the state."""
        found, self.state = track(self.pipeline, frame, self.state, full_search_every=self.full_search_every,
                                  margins=self.margins, name=name)
        self.last = found
        if found.from_rois:
            self.searches["rois"] += 1
        elif found.fallback:
            self.searches["whole frame (fallback)"] += 1
            self.fallbacks[found.fallback] += 1
        else:
            self.searches["whole frame"] += 1
        return found.result

    def reset(self) -> None:
        self.state = None
