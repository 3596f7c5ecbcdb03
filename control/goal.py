"""Goal planning: a goal pose q* or bearings ζ* → the navigation function φ and the σ heuristic built for it.

Pure and configuration-free: :class:`GoalSettings` carries what the planner needs (the landmark, Q's limits,
φ's exponents, which σ); ``runtime.processes.supervisor.goal_settings`` builds it from ``[landmark]`` and
``[supervisor]``. The supervisor core, the lockstep twin, replay and the campaigns all plan through
:func:`plan_goal`.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np

from control.camera_map import Landmark
from control.errors import ControlError
from control.navigation import ThreeBeaconNavigation
from control.sigma import DivergenceSigma, ManifoldSigma, Sigma, XiAscentSigma, destabilising_sign
from control.stable_manifold import stable_manifold_for_navigation

SNAPSHOT_WINDOW_S = 0.25
"""A bearings snapshot is the per-beacon median of the OK bearings received in this window before the query."""

SigmaName = Literal["sigma1", "sigma2", "sigma3"]


class GoalRefusedError(ValueError):
    """A goal the supervisor cannot adopt; the message is the reason sent back in the GoalReply."""


@dataclass(frozen=True)
class GoalSettings:
    """What goal planning needs: the landmark (eq. 1), Q's half field of view (rad; the lens's minus a margin)
    and range barrier distance (m), φ's exponent k and squashing κ (eq. 8), and σ (§III-F) with its order."""

    landmark: Landmark
    fov_half_rad: float
    d_max_m: float
    nav_k: int
    nav_kappa: float
    sigma: SigmaName
    sigma_order: int


@dataclass(frozen=True)
class GoalPlan:
    """A goal ready to hand to the state machine: the pose q* (m, m, rad), ζ* (rad), φ and σ built for it."""

    kind: str
    pose: tuple[float, float, float]
    zeta_goal: tuple[float, float, float]
    nav: ThreeBeaconNavigation
    sigma: Sigma


class BearingsLike(Protocol):
    """The fields of a bearings message a snapshot reads (``runtime.messages.Bearings`` has them)."""

    @property
    def zeta(self) -> tuple[float, float, float] | None: ...
    @property
    def status(self) -> str: ...
    @property
    def frame_stamp_ns(self) -> int: ...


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


def plan_goal(settings: GoalSettings, *, pose: object = None, zeta_goal: object = None) -> GoalPlan:
    """Build φ and σ for a goal given as a world pose or as bearings ζ*; raise GoalRefusedError saying why."""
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
    return GoalPlan(
        "pose" if pose is not None else "snapshot",
        (float(q[0]), float(q[1]), float(q[2])),
        (float(z[0]), float(z[1]), float(z[2])),
        nav,
        sigma,
    )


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
