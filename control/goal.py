"""Goal planning: a goal pose q* or bearings ζ* → the navigation function φ and the σ heuristic built for it.

Pure and configuration-free: :class:`GoalSettings` carries what the planner needs (the landmark, Q's limits,
φ's exponents, which σ); ``runtime.processes.supervisor.goal_settings`` builds it from ``[landmark]`` and
``[supervisor]``. The supervisor core, the lockstep twin, replay and the campaigns all plan through
:func:`plan_goal`.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from control.camera_map import Landmark, camera_map
from control.errors import ControlError
from control.navigation import ThreeBeaconNavigation
from control.pose_estimate import BearingsLike
from control.shortest_path import FloatArray, LatticeSpec, ShortestPathField, navigation_bounds
from control.sigma import DivergenceSigma, ManifoldSigma, Sigma, XiAscentSigma, destabilising_sign
from control.stable_manifold import stable_manifold_for_navigation

SNAPSHOT_WINDOW_S = 0.25
"""A bearings snapshot is the per-beacon median of the OK bearings received in this window before the query."""

SigmaName = Literal["sigma1", "sigma2", "sigma3"]
ControllerName = Literal["paper", "shortest"]


class GoalRefusedError(ValueError):
    """A goal the supervisor cannot adopt; the message is the reason sent back in the GoalReply."""


@dataclass(frozen=True)
class WholeBeacons:
    """Where every beacon's whole height is in the image: the planner's extra constraint on Q.

    Q bounds the bearings (left and right) and the distance to the middle beacon, not how near the robot comes to
    an outer one; within ~0.6 m of it the beacon's nearest rim reaches past the top or bottom of the image, and the
    vision refuses the frame (``AT_IMAGE_EDGE``), frame after frame. A beacon at horizontal distance d from the
    optical centre and bearing β off the optical axis has its near rim at depth Z ≈ d·cos β − r; its top (``top_m``
    above the optical centre) is in the image while atan(top / Z) ≤ ``up_rad`` − ``margin_rad`` (``up_rad``: the
    angle from the optical axis to the image's first row, plus the mount's pitch), its bottom (``bottom_m``
    below) likewise with ``down_rad``. ``margin_rad`` leaves room for the gait's pitch. Pure."""

    top_m: float  # a beacon's top above the optical centre
    bottom_m: float  # its bottom below it
    up_rad: float  # optical axis → the image's first row, plus the mount's pitch
    down_rad: float  # optical axis → the last row, less the mount's pitch
    radius_m: float  # the beacons' radius
    margin_rad: float = 0.05  # room for the gait's pitch

    def __post_init__(self) -> None:
        for name in ("top_m", "bottom_m", "up_rad", "down_rad", "radius_m", "margin_rad"):
            if not np.isfinite(getattr(self, name)):
                raise ControlError(f"WholeBeacons.{name} must be finite, got {getattr(self, name)}")
        if min(self.up_rad, self.down_rad) - self.margin_rad <= 0:
            raise ControlError(f"WholeBeacons: the margin {self.margin_rad} rad leaves no room above or below the "
                               f"optical axis ({self.up_rad:.3f} / {self.down_rad:.3f} rad)")  # fmt: skip

    def ok(self, q: FloatArray, landmark: Landmark, zeta: FloatArray | None = None) -> NDArray[np.bool_]:
        """Per pose (N, 3): every beacon's near rim, top to bottom, is inside the image with the margin.
        ``zeta``: the poses' bearings (N, 3) when the caller has them (else computed here)."""
        qq = np.atleast_2d(np.asarray(q, dtype=float))
        z = np.atleast_2d(camera_map(qq, landmark) if zeta is None else zeta)  # ζ (rad); π/2 is the optical axis
        d = np.hypot(landmark.beacons[None, :, 0] - qq[:, :1], landmark.beacons[None, :, 1] - qq[:, 1:2])
        depth = d * np.cos(z - np.pi / 2) - self.radius_m
        fits = depth > 0
        with np.errstate(divide="ignore", invalid="ignore"):
            if self.top_m > 0:
                fits &= self.top_m <= depth * np.tan(self.up_rad - self.margin_rad)
            if self.bottom_m > 0:
                fits &= self.bottom_m <= depth * np.tan(self.down_rad - self.margin_rad)
        return np.asarray(fits.all(axis=1), dtype=bool)


@dataclass(frozen=True)
class GoalSettings:
    """What goal planning needs: the landmark (eq. 1), Q's half field of view (rad; the lens's minus a margin)
    and range barrier distance (m), φ's exponent k and squashing κ (eq. 8), σ (§III-F) with its order, and the
    controller: ``paper`` (the hybrid controller alone) or ``shortest`` (track the shortest visible path,
    planned inside Q shrunk by ``plan_margin_rad`` on a lattice of ``plan_resolution_m``)."""

    landmark: Landmark
    fov_half_rad: float
    d_max_m: float
    nav_k: int
    nav_kappa: float
    sigma: SigmaName
    sigma_order: int
    controller: ControllerName = "paper"
    plan_margin_rad: float = 0.02
    plan_resolution_m: float = 0.04
    plan_zigzag_leg_m: float = 0.0
    whole_beacons: WholeBeacons | None = None
    """Plan only where every beacon's whole height is in the image (None: Q alone)."""


@dataclass(frozen=True)
class GoalPlan:
    """A goal ready to hand to the state machine: the pose q* (m, m, rad), ζ* (rad), φ and σ built for it."""

    kind: str
    pose: tuple[float, float, float]
    zeta_goal: tuple[float, float, float]
    nav: ThreeBeaconNavigation
    sigma: Sigma
    paths: ShortestPathField | None = None
    """``controller = "shortest"``: the shortest visible paths to this goal inside Q shrunk by
    ``plan_margin_rad`` (:func:`path_field`), which the supervisor tracks; None for the paper's controller."""
    fallback_paths: ShortestPathField | None = None
    """With ``whole_beacons``: the same paths without it (and without the zigzag), for a start where a beacon is
    too near to be whole in the image (no path of ``paths`` leaves from there; this one walks out, as before the
    constraint)."""

    def path_from(self, q: tuple[float, float, float]) -> FloatArray | None:
        """Poses (N, 3) of the planned path from ``q`` to the goal; None without paths or from where none is."""
        for field in (self.paths, self.fallback_paths):
            if field is None:
                continue
            try:
                return field.path(q)
            except ControlError:  # NoPathError: outside the shrunk Q, or not connected
                continue
        return None


def navigation_for(settings: GoalSettings, zeta_goal: object) -> ThreeBeaconNavigation:
    """The three-beacon navigation function (§II-B) for the image-space goal ζ* (rad). Raises ControlError."""
    return ThreeBeaconNavigation(
        settings.landmark,
        np.asarray(zeta_goal, dtype=float),
        fov_half_rad=settings.fov_half_rad,
        d_max_m=settings.d_max_m,
        k=settings.nav_k,
        kappa=settings.nav_kappa,
    )


def sigma_for(settings: GoalSettings, nav: ThreeBeaconNavigation) -> Sigma:
    """The σ heuristic (§III-F): σ₁, σ₂, or σ₃ of order ``sigma_order``."""
    if settings.sigma == "sigma1":
        return DivergenceSigma()
    if settings.sigma == "sigma2":
        return XiAscentSigma(nav)
    manifold = stable_manifold_for_navigation(nav, settings.sigma_order)
    return ManifoldSigma(manifold, destabilising_sign(nav, manifold))


def plan_goal(
    settings: GoalSettings, *, pose: object = None, zeta_goal: object = None, with_paths: bool = True
) -> GoalPlan:
    """Build φ and σ for a goal given as a world pose or as bearings ζ*; raise GoalRefusedError saying why.

    ``with_paths``: also the short controller's paths (:func:`add_paths`; about a second), when the settings
    choose it; the supervisor process builds them in the background instead."""
    if (pose is None) == (zeta_goal is None):
        raise GoalRefusedError("give exactly one of a pose or bearings")
    values = np.asarray(pose if pose is not None else zeta_goal, dtype=float)
    if values.shape != (3,) or not np.isfinite(values).all():
        raise GoalRefusedError(f"expected three finite numbers, got {values.tolist()}")
    try:
        if pose is not None:
            nav = ThreeBeaconNavigation.from_goal_pose(
                settings.landmark,
                values,
                fov_half_rad=settings.fov_half_rad,
                d_max_m=settings.d_max_m,
                k=settings.nav_k,
                kappa=settings.nav_kappa,
            )
        else:
            nav = navigation_for(settings, values)
        sigma = sigma_for(settings, nav)
    except (ControlError, ValueError) as e:
        what = "pose" if pose is not None else "bearings"
        raise GoalRefusedError(f"{what} {np.round(values, 4).tolist()}: {e}") from None
    q = values if pose is not None else nav.goal
    z = nav.zeta_goal
    plan = GoalPlan(
        "pose" if pose is not None else "snapshot",
        (float(q[0]), float(q[1]), float(q[2])),
        (float(z[0]), float(z[1]), float(z[2])),
        nav,
        sigma,
    )
    return add_paths(plan, settings) if with_paths else plan


def add_paths(plan: GoalPlan, settings: GoalSettings) -> GoalPlan:
    """``plan`` with the short controller's paths when the settings choose it (else ``plan`` itself); a goal
    too near the edge of Q for the margin gets none: the paper's controller takes it there."""
    if settings.controller != "shortest" or plan.paths is not None:
        return plan
    try:
        paths = path_field(settings, plan.nav)
    except ControlError:
        return plan
    fallback = None
    if settings.whole_beacons is not None:
        try:  # without the zigzag: it lingers near the landmark, where the fallback is to walk out of the zone
            fallback = path_field(replace(settings, whole_beacons=None, plan_zigzag_leg_m=0.0), plan.nav)
        except ControlError:
            fallback = None
    return replace(plan, paths=paths, fallback_paths=fallback)


def path_field(settings: GoalSettings, nav: ThreeBeaconNavigation) -> ShortestPathField:
    """The shortest visible paths to ``nav``'s goal inside Q shrunk by ``plan_margin_rad`` (the outermost
    beacons that far inside the field-of-view limits, ζ₁ − ζ₃ half that above the range barrier; and, with
    ``whole_beacons``, every beacon's whole height in the image), so that a
    tracked path keeps a margin for the pose's noise and the gaits' overshoot. Cached per goal and settings
    (about a second to build on a 2-core machine at 4 cm): the supervisor, the twin and replay build it the same
    way, deterministically."""
    return _path_field(settings, tuple(float(v) for v in nav.zeta_goal))


@lru_cache(maxsize=8)
def _path_field(settings: GoalSettings, zeta_goal: tuple[float, float, float]) -> ShortestPathField:
    nav = navigation_for(settings, zeta_goal)
    m = settings.plan_margin_rad

    def inside(q: FloatArray) -> NDArray[np.bool_]:
        z = np.atleast_2d(camera_map(q, nav.landmark))
        margin = (nav.zeta_max - z[:, 0] > m) & (z[:, 2] - nav.zeta_min > m) & (z[:, 0] - z[:, 2] - nav.zeta_d > m / 2)
        if settings.whole_beacons is not None:
            margin &= settings.whole_beacons.ok(q, nav.landmark, z)  # the bearings just computed
        return np.asarray(nav.inside_image(z), dtype=bool) & margin  # nav.inside(q), without a second camera_map

    # shortcuts over at most 12 vertices: the same paths from the pixel campaign's 40 frontal and lateral starts
    # as over any span, at half the query time (~50 ms, inside the supervisor's step: docs/results/soak)
    spec = LatticeSpec(resolution_m=settings.plan_resolution_m, zigzag_leg_m=settings.plan_zigzag_leg_m,
                       refine_span=12)  # fmt: skip
    return ShortestPathField(nav.goal, inside, navigation_bounds(nav), spec)


def snapshot_bearings(
    history: Iterable[BearingsLike], now_ns: int, window_s: float = SNAPSHOT_WINDOW_S, ok: str = "OK"
) -> tuple[float, float, float]:
    """ζ* for a snapshot goal: the per-beacon median of the OK bearings stamped within ``window_s`` of ``now_ns``.

    ``history``: bearings messages (any order). Raises GoalRefusedError if none is recent and OK.
    """
    recent = [
        b.zeta for b in history if b.zeta is not None and b.status == ok and now_ns - b.frame_stamp_ns <= window_s * 1e9
    ]
    if not recent:
        raise GoalRefusedError(f"snapshot: no OK bearings in the last {window_s:g} s (is the landmark in view?)")
    z = np.median(np.asarray(recent, dtype=float), axis=0)
    return (float(z[0]), float(z[1]), float(z[2]))
