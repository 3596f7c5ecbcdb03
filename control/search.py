"""Finding the beacons and entering the visibility set Q from outside it: the search and the recovery moves.

The paper's emergency behaviour (§IV-A.4, "rotate in place until the landmark is seen again") assumes the robot
is near Q and knows on which side the beacons were. A robot put down by hand may instead see one or two
beacons, none, or all three from too far away, too close, or too obliquely. This module decides, from the
bearings of what is seen *in the current frame* alone (no pose needed), what is wrong and which move fixes it:

=====================  ===============================================================  ====================
situation              seen                                                              move
=====================  ===============================================================  ====================
``NOTHING_SEEN``       no beacon                                                         sweep a full turn
``BEACONS_LEFT``       part of the landmark beyond (or near) the left limit of Q          turn left in place
``BEACONS_RIGHT``      … beyond (or near) the right limit                                 turn right in place
``TOO_FAR``            all three, subtended angle ζ₁ − ζ₃ at the range barrier ζ_d        walk towards it
                       (too far away *or* seen too obliquely: both shrink ζ₁ − ζ₃)
``TOO_CLOSE``          the landmark is wider than Q's field of view (measured, or          back away
                       predicted from two seen beacons and the landmark's geometry, or
                       the seen beacons already at the opposite edge)
``OUT_OF_ORDER``       all three, not in the order 1, 2, 3 from left to right (seen from   none: report
                       behind the landmark line)
``IN_VIEW``            nothing wrong with the bearings (with ``margin_rad`` to spare)      centre the image
                       but no usable pose (a blob at the image border, merged blobs):      between Q's limits,
                       the search centres ζ₁ and ζ₃ between Q's limits, then walks          then walk (below)
=====================  ===============================================================  ====================

Bearings follow the project's convention: ζ is counter-clockwise from body +x, straight ahead is π/2, beacon
1 is the leftmost (largest ζ). Turning left (positive yaw rate) *decreases* every bearing by the angle turned.

Why the turn direction is the shortest way: the beacons are ordered 1, 2, 3 from left to right, so a missing
beacon with a lower index than every seen one lies to the left of the image and one with a higher index to
the right. Turning towards the missing side brings it in after less than the field of view; turning the other
way would need nearly a full turn.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from control.camera_map import Landmark
from control.errors import ControlError

HALF_PI = math.pi / 2


class Situation(StrEnum):
    NOTHING_SEEN = "NOTHING_SEEN"
    BEACONS_LEFT = "BEACONS_LEFT"
    BEACONS_RIGHT = "BEACONS_RIGHT"
    TOO_FAR = "TOO_FAR"
    TOO_CLOSE = "TOO_CLOSE"
    OUT_OF_ORDER = "OUT_OF_ORDER"
    IN_VIEW = "IN_VIEW"


ROTATIONS = (Situation.NOTHING_SEEN, Situation.BEACONS_LEFT, Situation.BEACONS_RIGHT)
WALKS = (Situation.TOO_FAR, Situation.TOO_CLOSE)


@dataclass(frozen=True)
class ViewGeometry:
    """The image-space limits of Q (rad) and the landmark, as the navigation function uses them."""

    zeta_max: float  # ζ_M: the left field-of-view limit of Q
    zeta_min: float  # ζ_m: the right one
    zeta_d: float  # the range barrier: ζ₁ − ζ₃ > ζ_d
    landmark: Landmark
    margin_rad: float = 0.03  # how far inside those limits a situation counts as fixed

    def __post_init__(self) -> None:
        vals = (self.zeta_max, self.zeta_min, self.zeta_d, self.margin_rad)
        if not all(math.isfinite(v) for v in vals):
            raise ControlError(f"ViewGeometry: non-finite limits {vals}")
        if not self.zeta_min < HALF_PI < self.zeta_max:
            raise ControlError(f"ViewGeometry: need ζ_min < π/2 < ζ_max, got {self.zeta_min}, {self.zeta_max}")
        if not 0 <= self.zeta_d < self.width or self.margin_rad < 0:
            raise ControlError(f"ViewGeometry: need 0 ≤ ζ_d < field of view and margin ≥ 0, got {self.zeta_d}")

    @property
    def width(self) -> float:
        """Angular width of Q's field of view (rad)."""
        return self.zeta_max - self.zeta_min


@dataclass(frozen=True)
class Diagnosis:
    """What is wrong with the view, which way to turn (+1 left, −1 right, 0 none) and why, in words."""

    situation: Situation
    turn_sign: float
    detail: str


def seen_bearings(values: Sequence[float | None] | None) -> tuple[float | None, float | None, float | None]:
    """Normalise per-beacon bearings: three entries, None for a beacon not seen (NaN and ±inf count as not seen)."""
    if values is None:
        return (None, None, None)
    if len(values) != 3:
        raise ControlError(f"expected three per-beacon bearings, got {len(values)}")
    out = tuple(None if v is None or not math.isfinite(float(v)) else float(v) for v in values)
    return out  # type: ignore[return-value]


def predicted_span(seen: tuple[float | None, float | None, float | None], landmark: Landmark) -> float | None:
    """ζ₁ − ζ₃ predicted from two adjacent seen beacons and the landmark's spacing (None if not two adjacent).

    For a view that is not too oblique the angle between two beacons is about proportional to their distance
    apart, so the missing gap is the seen gap scaled by the ratio of the beacon spacings (ρ₁ : ρ₂ of eq. 1).
    """
    z1, z2, z3 = seen
    b = landmark.beacons
    d12, d23 = float(np.hypot(*(b[0] - b[1]))), float(np.hypot(*(b[1] - b[2])))
    if z1 is not None and z2 is not None and z3 is None:
        gap = z1 - z2
        return gap + gap * d23 / d12 if gap > 0 else None
    if z2 is not None and z3 is not None and z1 is None:
        gap = z2 - z3
        return gap + gap * d12 / d23 if gap > 0 else None
    return None


def diagnose(
    seen_values: Sequence[float | None] | None, view: ViewGeometry, last_turn_sign: float = 1.0
) -> Diagnosis:
    """The situation from the per-beacon bearings seen in one frame (None: not seen). Pure.

    ``last_turn_sign`` (+1/−1) is the sweep direction when nothing is seen: the side the beacons were last
    seen on, else left.
    """
    seen = seen_bearings(seen_values)
    m = view.margin_rad
    idx = [i for i, z in enumerate(seen) if z is not None]
    vals = [z for z in seen if z is not None]
    if not idx:
        sign = 1.0 if last_turn_sign >= 0 else -1.0
        return Diagnosis(Situation.NOTHING_SEEN, sign, "no beacon in the image")
    left, right = max(vals), min(vals)  # the leftmost and rightmost seen bearing
    if len(idx) >= 2 and any(a <= b for a, b in itertools.pairwise(vals)):
        names = ", ".join(f"b{i + 1}" for i in idx)
        return Diagnosis(Situation.OUT_OF_ORDER, 0.0, f"beacons {names} not in the order left to right")
    missing_left = idx[0] > 0  # a beacon of lower index (further left) is not seen
    missing_right = idx[-1] < 2
    if seen[0] is not None and seen[2] is not None:  # the extremes seen: the span is measured
        span = float(seen[0] - seen[2])
        if span >= view.width - 2 * m:
            return Diagnosis(
                Situation.TOO_CLOSE, 0.0, f"landmark spans {span:.3f} rad, Q's field of view {view.width:.3f} rad"
            )
        if span <= view.zeta_d + m:
            return Diagnosis(
                Situation.TOO_FAR,
                0.0,
                f"ζ₁ − ζ₃ = {span:.3f} rad at the range barrier ζ_d = {view.zeta_d:.3f} rad (too far or too oblique)",
            )
        if left > view.zeta_max - m:
            return Diagnosis(Situation.BEACONS_LEFT, 1.0, f"b1 at {left:.3f} rad, left limit {view.zeta_max:.3f}")
        if right < view.zeta_min + m:
            return Diagnosis(Situation.BEACONS_RIGHT, -1.0, f"b3 at {right:.3f} rad, right limit {view.zeta_min:.3f}")
        # nothing wrong with the bearings, yet no usable pose (e.g. a blob touching the image border): the most
        # room on both sides is with the landmark's image centred between Q's limits; turn towards that centre
        # (a centred image gives turn_sign 0: rotation cannot help, the caller walks instead)
        off = (float(seen[0]) + float(seen[2])) / 2 - (view.zeta_max + view.zeta_min) / 2
        sign = 0.0 if abs(off) <= max(m, 0.02) else (1.0 if off > 0 else -1.0)
        return Diagnosis(Situation.IN_VIEW, sign, f"all three inside Q, image centre {off:+.3f} rad off Q's")
    seen_names = ", ".join(f"b{i + 1}" for i in idx)
    if missing_left and missing_right:
        return Diagnosis(Situation.TOO_CLOSE, 0.0, f"only {seen_names} seen, beacons missing on both sides")
    predicted = predicted_span(seen, view.landmark)
    if predicted is not None and predicted >= view.width - 2 * m:
        return Diagnosis(
            Situation.TOO_CLOSE, 0.0,
            f"{seen_names} seen; the landmark would span ~{predicted:.3f} rad > {view.width:.3f}"
        )
    if missing_left:
        if right < view.zeta_min + m:  # turning left would push the rightmost seen beacon out
            return Diagnosis(Situation.TOO_CLOSE, 0.0, f"{seen_names} at the right edge, beacons missing on the left")
        return Diagnosis(Situation.BEACONS_LEFT, 1.0, f"{seen_names} seen, the rest beyond the left edge")
    if left > view.zeta_max - m:
        return Diagnosis(Situation.TOO_CLOSE, 0.0, f"{seen_names} at the left edge, beacons missing on the right")
    return Diagnosis(Situation.BEACONS_RIGHT, -1.0, f"{seen_names} seen, the rest beyond the right edge")


def heading_window(seen: tuple[float | None, float | None, float | None], view: ViewGeometry) -> tuple[float, float]:
    """The rotations Δ (rad, left positive) that keep every seen beacon inside Q's limits with the margin.

    A rotation by Δ moves every bearing to ζ − Δ. Empty (lo > hi) when the seen beacons are wider than that.
    """
    vals = [z for z in seen if z is not None]
    if not vals:
        return (-math.pi, math.pi)
    m = view.margin_rad
    return (max(vals) - (view.zeta_max - m), min(vals) - (view.zeta_min + m))


def walk_turn(
    seen_values: Sequence[float | None] | None,
    view: ViewGeometry,
    pose: tuple[float, float, float] | None,
    target_xy: tuple[float, float] | None,
    backwards: bool,
    gain: float = 1.5,
) -> float:
    """Yaw rate (rad/s, before limits) for a recovery walk: towards ``target_xy`` if the pose is known, else
    keeping the seen beacons centred; always clamped to the headings that keep them in view.

    Walking forwards the robot heads for the target; backwards it points its back at it. Without a pose (or a
    target) the desired rotation centres the mean seen bearing on π/2.
    """
    seen = seen_bearings(seen_values)
    vals = [z for z in seen if z is not None]
    if not vals:
        return 0.0
    desired = float(np.mean(vals)) - HALF_PI  # centre the beacons
    if pose is not None and target_xy is not None:
        x, y, th = pose
        dx, dy = target_xy[0] - x, target_xy[1] - y
        if math.hypot(dx, dy) > 1e-6:
            # body-frame bearing of the target (CCW from body +x, eq. 2's convention): world angle − θ
            beta = math.atan2(dy, dx) - th
            if backwards:
                beta += math.pi
            desired = math.atan2(math.sin(beta - HALF_PI), math.cos(beta - HALF_PI))
    lo, hi = heading_window(seen, view)
    delta = (lo + hi) / 2 if lo > hi else min(max(desired, lo), hi)
    return gain * delta
