"""An explicit visible path near the planar infimum: the relaxed geodesic, realised by short zigzags.

``control.shortest_path`` computes the infimum of the planar length of visible paths as a Finsler distance
(docs/shortest_path.md): at a position p the headings in Q form a window (c − w, c + w), and with rotation in
place free, a motion along a unit direction u costs F_p(u) = max(1, |sin δ| / sin w), δ the angle of u from
the window's axis — reached by chattering between the window's two edges. The lattice path has few cusps and
stays 10–30 % above that infimum; this module builds the path that chattering describes:

1. the geodesic of the relaxed problem — the chain of lattice positions the 2-D Dijkstra found, from the
   start's entry position to the goal — cut into pieces of at most ``leg_m``;
2. each piece, with the window at its midpoint shrunk by ``edge_margin_rad``: if u or −u lies in the window,
   one straight drive along it (forward or backward); else the unique decomposition u·L = x·f(c − w) +
   y·f(c + w) into a drive along each edge (x, y signed: negative is backward). The planar length is then
   exactly L·F_p(u) for the shrunk window;
3. the drives in order, the two of a piece swapped whenever that puts equal headings next to each other, so
   that consecutive pieces share a leg (a zigzag of legs about 2 × ``leg_m`` long instead of 2 cusps per
   piece); a rotation in place between drives, turning through the window (its edges are less than π apart);
4. every sample (``step_m``, ``step_rad``) checked with the visibility predicate. A path with a sample outside
   Q is not returned: the caller keeps the lattice path.

Pure functions over arrays: the relaxed field's chain and windows come from the caller.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from control.camera_map import wrap_angle

FloatArray = NDArray[np.float64]
PoseLike = Sequence[float] | FloatArray
Windows = Callable[[FloatArray], "tuple[FloatArray, FloatArray]"]
"""Positions (P, 2) → the windows of headings in Q there: (centre (P,), half-width (P,)), NaN where none."""


@dataclass(frozen=True)
class Drive:
    """A straight drive of signed planar length ``length_m`` along heading ``heading`` (forward (−sin, cos))."""

    heading: float
    length_m: float


def forward(theta: float) -> tuple[float, float]:
    return -math.sin(theta), math.cos(theta)


def decompose(v: tuple[float, float], centre: float, half: float) -> list[Drive]:
    """Drives realising displacement ``v`` with headings in the window (centre ± half), at the least planar
    length F_p(u)·|v|: one drive if ±v points into the window, else one along each edge of the window."""
    length = math.hypot(*v)
    if length < 1e-12:
        return []
    psi = math.atan2(-v[0], v[1])  # the heading whose forward direction is v
    if abs(float(wrap_angle(psi - centre))) <= half:
        return [Drive(float(centre + wrap_angle(psi - centre)), length)]
    back = psi + math.pi
    if abs(float(wrap_angle(back - centre))) <= half:
        return [Drive(float(centre + wrap_angle(back - centre)), -length)]
    ta, tb = centre - half, centre + half
    (ax, ay), (bx, by) = forward(ta), forward(tb)
    det = ax * by - bx * ay  # sin(2·half) > 0 for 0 < half < π/2
    if abs(det) < 1e-9:
        return []
    x = (v[0] * by - bx * v[1]) / det
    y = (ax * v[1] - v[0] * ay) / det
    return [Drive(ta, x), Drive(tb, y)]


def pieces_of(chain: FloatArray, leg_m: float) -> list[tuple[FloatArray, FloatArray]]:
    """The chain of positions (M, 2) cut into straight pieces of at most ``leg_m``: (from, to) pairs."""
    out: list[tuple[FloatArray, FloatArray]] = []
    for a, b in itertools.pairwise(chain):
        n = max(1, math.ceil(float(np.hypot(*(b - a))) / leg_m - 1e-9))
        for k in range(n):
            out.append((a + (b - a) * k / n, a + (b - a) * (k + 1) / n))
    return out


def _ordered(here: list[Drive], heading: float) -> list[Drive]:
    """The two drives of a piece, the one whose heading the robot already faces first (the leg goes on)."""
    if len(here) == 2 and abs(float(wrap_angle(here[1].heading - heading))) < abs(
        float(wrap_angle(here[0].heading - heading))
    ):
        return [here[1], here[0]]
    return here


def _append(drives: list[Drive], starts: list[tuple[float, float, float]], d: Drive) -> None:
    """Append ``d`` (merged into the last drive when it goes on along the same heading and direction)."""
    if abs(d.length_m) < 1e-9:
        return
    if drives and abs(float(wrap_angle(drives[-1].heading - d.heading))) < 1e-9 and (
        (drives[-1].length_m > 0) == (d.length_m > 0)
    ):
        drives[-1] = Drive(drives[-1].heading, drives[-1].length_m + d.length_m)
        return
    x, y, _ = starts[-1] if drives else starts[0]
    if drives:  # the new drive starts where the last one ends
        fx, fy = forward(drives[-1].heading)
        x, y = x + fx * drives[-1].length_m, y + fy * drives[-1].length_m
        starts.append((x, y, drives[-1].heading))
    drives.append(d)


def zigzag_drives(start: PoseLike, chain: FloatArray, windows: Windows,
                  inside: Callable[[FloatArray], NDArray[np.bool_]], *, leg_m: float,
                  margins_rad: Sequence[float], step_m: float, step_rad: float, max_splits: int = 3,
                  last_resort_rad: Sequence[float] = (0.04, 0.07, 0.1)) -> list[Drive] | None:  # fmt: skip
    """The drives along ``chain`` (positions from the start's to the goal's) from a robot at ``start``, each
    checked for visibility as it is laid: a piece whose drives leave Q is tried again with the window shrunk
    by the next of ``margins_rad``, then cut in two (at most ``max_splits`` times: shorter legs follow a
    varying window more closely, at no cost in length), and only then with the wider ``last_resort_rad``
    (legs further from the edges, but longer: F_p grows as the window shrinks). None when a piece cannot be
    laid (or a midpoint has no heading in Q)."""
    drives: list[Drive] = []
    starts: list[tuple[float, float, float]] = [(float(start[0]), float(start[1]), float(start[2]))]
    todo = [(a, b, 0) for a, b in pieces_of(chain, leg_m)]
    cache: dict[tuple[float, float], tuple[float, float]] = {}
    mids = np.asarray([(a + b) / 2 for a, b, _ in todo])
    for (mx, my), c, w in zip(mids.tolist(), *windows(mids), strict=True):
        cache[(mx, my)] = (float(c), float(w))
    while todo:
        a, b, depth = todo.pop(0)
        mid = (a + b) / 2
        key = (float(mid[0]), float(mid[1]))
        if key not in cache:
            c, w = windows(mid[None, :])
            cache[key] = (float(c[0]), float(w[0]))
        centre, half = cache[key]
        if not (math.isfinite(centre) and math.isfinite(half)):
            return None
        heading = drives[-1].heading if drives else float(start[2])
        laid = False
        for margin in (*margins_rad, *last_resort_rad) if depth >= max_splits else margins_rad:
            if half - margin <= 1e-3:
                break
            here = _ordered(decompose((float(b[0] - a[0]), float(b[1] - a[1])), centre, half - margin), heading)
            trial, trial_starts = list(drives), list(starts)
            for d in here:
                _append(trial, trial_starts, d)
            first = max(0, len(drives) - 1)  # the last drive may have grown: check it again, and the new ones
            poses = sample(trial_starts[first], None, trial[first:], step_m, step_rad)
            if bool(np.all(inside(poses))):
                drives, starts, laid = trial, trial_starts, True
                break
        if laid:
            continue
        if depth >= max_splits:
            return None
        halves = [(a, mid, depth + 1), (mid, b, depth + 1)]
        new = np.asarray([(p + q) / 2 for p, q, _ in halves])  # both halves' windows in one call
        for (mx, my), c, w in zip(new.tolist(), *windows(new), strict=True):
            cache.setdefault((mx, my), (float(c), float(w)))
        todo[:0] = halves
    return drives


def sample(start: PoseLike, goal_heading: float | None, drives: Sequence[Drive], step_m: float,
           step_rad: float) -> FloatArray:  # fmt: skip
    """Poses (N, 3) of rotate–drive–…–rotate from ``start`` through ``drives``, ending at ``goal_heading`` (or
    after the last drive when None); θ continuous (each rotation the short way)."""
    x, y, th = (float(v) for v in start)
    out = [(x, y, th)]

    def rotate_to(target: float) -> None:
        nonlocal th
        d = float(wrap_angle(target - th))
        n = max(1, math.ceil(abs(d) / step_rad)) if abs(d) > 1e-12 else 0
        for k in range(1, n + 1):
            out.append((x, y, th + d * k / n))
        th += d

    for dr in drives:
        rotate_to(dr.heading)
        fx, fy = forward(th)
        n = max(1, math.ceil(abs(dr.length_m) / step_m))
        x0, y0 = x, y
        for k in range(1, n + 1):
            s = dr.length_m * k / n
            out.append((x0 + fx * s, y0 + fy * s, th))
        x, y = x0 + fx * dr.length_m, y0 + fy * dr.length_m
    if goal_heading is not None:
        rotate_to(goal_heading)
    return np.asarray(out, dtype=np.float64)


def zigzag_path(start: PoseLike, goal: PoseLike, chain: FloatArray, windows: Windows,
                inside: Callable[[FloatArray], NDArray[np.bool_]], *, leg_m: float = 0.25,
                margins_rad: Sequence[float] = (0.01, 0.02), step_m: float = 0.01,
                step_rad: float = 0.02) -> tuple[FloatArray, float] | None:  # fmt: skip
    """The zigzag path's poses (N, 3) and planar length, or None if it cannot be laid inside Q.

    ``chain``: positions (M, 2), the first the start's position, the last the goal's.
    """
    drives = zigzag_drives(start, chain, windows, inside, leg_m=leg_m, margins_rad=margins_rad, step_m=step_m,
                           step_rad=step_rad)  # fmt: skip
    if drives is None:
        return None
    poses = sample(start, float(goal[2]), drives, step_m, step_rad)
    err = np.asarray(goal[:2], dtype=float) - poses[-1, :2]
    if float(np.hypot(*err)) > 1e-6 or not bool(np.all(inside(poses))):
        return None
    return poses, float(sum(abs(d.length_m) for d in drives))
