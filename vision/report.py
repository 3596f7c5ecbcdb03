"""A pipeline result as the Bearings message's fields, and the statuses the vision process adds to the pipeline's.

Pure: the vision process and the lockstep twin both call :func:`bearings_fields`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from vision.pipeline import BearingResult

STALE_FRAME = "STALE_FRAME"  # no fresh camera frame within the allowed age: said explicitly, never old bearings
BAD_FRAME = "BAD_FRAME"  # a frame of the wrong format
NO_BEARINGS = "NO_BEARINGS"  # the pipeline said OK without usable numbers: must not pass as OK


def bearings_fields(
    result: BearingResult, frame_seq: int, capture_stamp_ns: int, *, replayed: bool = False
) -> dict[str, Any]:
    """The Bearings payload for one pipeline result on the frame ``frame_seq`` captured at ``capture_stamp_ns``
    (pure).

    ``roll_rad`` is atan of eq. 59's slope δ (the beacon line's angle in the image), None if not computed;
    ``centroids_px`` the chosen blobs' centroids of the beacons that have one, in beacon order;
    ``seen_zeta`` the per-beacon bearings of the beacons found (None for the others); ``replayed``: the frame
    was a recording played back (the mark travels on to the pose and the gait command).
    """
    zeta = None
    status = result.status.value
    if result.ok:
        if result.zeta is not None and np.isfinite(result.zeta).all():
            zeta = tuple(float(z) for z in result.zeta)
        else:
            status = NO_BEARINGS  # an OK without usable numbers must not pass as OK
    roll = result.roll_slope
    centroids = tuple(
        (float(u), float(v)) for u, v in np.asarray(result.centroids_px, dtype=float) if math.isfinite(u + v)
    )
    seen = tuple(float(z) if math.isfinite(z) else None for z in np.asarray(result.seen_zeta, dtype=float))
    return {
        "status": status,
        "zeta": zeta,
        "seen_zeta": seen if zeta is None else zeta,
        "roll_rad": math.atan(roll) if math.isfinite(roll) else None,
        "centroids_px": centroids,
        "frame_seq": frame_seq,
        "frame_stamp_ns": capture_stamp_ns,
        "replayed": replayed,
    }
