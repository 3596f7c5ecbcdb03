"""Start poses nobody picked: reproducible random draws over named regions of the plane in front of the landmark.

World frame: the beacons on the x axis, the robot in front of them (y < 0) looking along +y at θ = 0.

* ``box`` — x ∈ [−2.5, 2.5] m, y ∈ [−4, −0.5] m, θ ∈ [−0.8, 0.8] rad: a robot put down by hand roughly
  facing the landmark (issue "Start anywhere");
* ``disc`` — within 4 m of the middle beacon, in front of the landmark (y ≤ −0.3 m), θ ∈ [−0.8, 0.8] rad;
* ``uniform-q`` — uniform over the visibility set Q of a navigation function (a predicate passed in): drawn
  from x ∈ [−3, 3] m, y ∈ [−4.5, −0.3] m, θ ∈ [−π/2, π/2] rad and kept when inside Q.

Every region rejects starts within ``min_goal_distance_m`` of the goal's position. Draws are one pose at a time
from ``numpy.random.default_rng(seed)``, so the first n starts of a seed do not depend on how many are asked.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

REGIONS = ("box", "disc", "uniform-q")
Pose = tuple[float, float, float]


def draw_starts(
    n: int,
    seed: int,
    region: str,
    goal: Pose,
    min_goal_distance_m: float = 0.3,
    inside_q: Callable[[Pose], bool] | None = None,
    max_tries: int = 1_000_000,
) -> list[Pose]:
    """``n`` start poses of ``region`` (see the module docstring), rounded to mm and mrad."""
    if region not in REGIONS:
        raise ValueError(f"region must be one of {', '.join(REGIONS)}, got {region!r}")
    if region == "uniform-q" and inside_q is None:
        raise ValueError("region 'uniform-q' needs the visibility predicate inside_q")
    rng = np.random.default_rng(seed)
    out: list[Pose] = []
    tries = 0
    while len(out) < n:
        tries += 1
        if tries > max_tries:
            raise ValueError(f"{region}: only {len(out)} of {n} starts found in {max_tries} draws")
        if region == "box":
            x, y, th = rng.uniform(-2.5, 2.5), rng.uniform(-4.0, -0.5), rng.uniform(-0.8, 0.8)
        elif region == "disc":
            r, a, th = 4.0 * math.sqrt(rng.uniform()), rng.uniform(-math.pi, 0.0), rng.uniform(-0.8, 0.8)
            x, y = r * math.cos(a), r * math.sin(a)
            if y > -0.3:
                continue
        else:
            x, y, th = rng.uniform(-3.0, 3.0), rng.uniform(-4.5, -0.3), rng.uniform(-math.pi / 2, math.pi / 2)
        if math.hypot(x - goal[0], y - goal[1]) < min_goal_distance_m:
            continue
        q = (round(float(x), 3), round(float(y), 3), round(float(th), 3))
        if region == "uniform-q" and not inside_q(q):  # type: ignore[misc]
            continue
        out.append(q)
    return out


def read_starts(path: str) -> list[Pose]:
    """Starts from a file: one ``x y theta`` (or ``x,y,theta``) per line; ``#`` comments. ValueError names the line."""
    out: list[Pose] = []
    with open(path, encoding="utf-8") as fh:
        for i, line in enumerate(fh, 1):
            text = line.split("#", 1)[0].replace(",", " ").split()
            if not text:
                continue
            try:
                vals = tuple(float(v) for v in text)
            except ValueError:
                raise ValueError(f"{path}:{i}: expected three numbers x y theta, got {line.strip()!r}") from None
            if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
                raise ValueError(f"{path}:{i}: expected three finite numbers x y theta, got {line.strip()!r}")
            out.append(vals)
    if not out:
        raise ValueError(f"{path}: no start poses in it")
    return out
