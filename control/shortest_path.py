"""The shortest path that keeps the beacons in view: a backward lattice search over (x, y, θ).

The robot is the unicycle of the paper: it drives forward or backward along its heading, forward being
(−sin θ, cos θ) (θ = 0 faces world +y), or rotates in place. A path is *visible* if every pose on it lies in a
visibility set Q, given as a predicate ``inside(poses (N, 3)) -> bool (N,)`` — for the three-beacon problem
``ThreeBeaconNavigation.inside`` (ζ_M > ζ₁ > ζ₂ > ζ₃ > ζ_m and ζ₁ − ζ₃ > ζ_d, §II-B), for a single point
landmark with a limited field of view :class:`PointLandmarkVisibility`. The same search serves both.

Method (docs/shortest_path.md):

- **Lattice.** Positions on a square grid of spacing Δ whose origin is the goal position; headings are the
  directions of the primitive integer vectors (a, b) with a² + b² ≤ K² (K = ``heading_radius``), so that a
  straight step along a heading lands exactly on a grid point. A node is a lattice pose inside Q.
- **Primitives.** A straight step (i, j, k) → (i + aₖ, j + bₖ, k) of planar length |(aₖ, bₖ)|Δ (driven
  forward; the graph is undirected, so the reverse is the backward step); a rotation in place to the next
  heading; optionally (``arcs``) an arc followed or preceded by a straight piece to a lattice pose one heading
  further. Every primitive is sampled densely (``sample_step_m``, ``sample_step_rad``) and kept only if all its
  samples are in Q.
- **Costs.** ``objective="planar"``: planar length, plus ``rotation_weight`` m per rad of rotation (a tie-break
  among paths of equal planar length; rotating in place is otherwise free). ``objective="metric"``: the length
  ∫√(dx² + dy² + dθ²) in (m, m, rad) of the paper's arc-length ratio (eq. 56); arcs are then on by default,
  since driving while turning is cheaper in that metric than turning, then driving.
- **Search.** One Dijkstra from the goal (scipy.sparse.csgraph) gives the cost to go of every node; the goal
  pose joins the lattice through rotate–drive–rotate connectors to the nodes around it (a virtual source).
- **Query.** A start pose joins the lattice the same way (the cheapest of connector + cost to go, or the
  direct connector to the goal if visible); the node chain is read off the predecessors and refined by
  shortcutting: a dynamic programme over the path's vertices that replaces any stretch by a visible
  rotate–drive–rotate connector when that is cheaper. Lengths are those of the returned path, exactly.
"""

from __future__ import annotations

import itertools
import math
import threading
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from control.camera_map import as_poses, bearing_parts, camera_map_parts, wrap_angle
from control.errors import ControlError
from control.navigation import ThreeBeaconNavigation
from control.zigzag import zigzag_path

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]
Visibility = Callable[[FloatArray], BoolArray]
Margins = Callable[[FloatArray], FloatArray]  # poses (N, 3) -> (N, m), all > 0 exactly inside Q

OBJECTIVES = ("planar", "metric")
_CHUNK = 1 << 20  # poses per call of the visibility predicate
_TINY = 1e-12  # edge weight standing for zero (a sparse graph drops explicit zeros)
SOLVE_CACHE_SIZE = 1024  # solved paths kept per field (a path is a few kB)


class NoPathError(ControlError):
    """No visible path from a start pose: it lies outside Q, cannot join the lattice, or Q does not connect it.

    ``reason`` says which, in words.
    """

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True)
class LatticeSpec:
    """Resolution and options of the search (module docstring)."""

    resolution_m: float = 0.02  # grid spacing Δ
    heading_radius: int = 8  # K: headings are the primitive (a, b) with a² + b² ≤ K² (K = 8: 120 headings)
    objective: str = "planar"  # planar | metric
    arcs: bool | None = None  # arc primitives; None: on for the metric objective, off for the planar one
    rotation_weight: float = 1e-3  # planar objective: cost of in-place rotation, m per rad (tie-break)
    sample_step_m: float | None = None  # visibility samples along translations; None: Δ / 2
    sample_step_rad: float = 0.02  # visibility samples along rotations
    connect_radius_cells: int = 3  # start/goal connect to the nodes within this many cells
    refine: bool = True  # shortcut the lattice path
    refine_span: int = 0  # shortcuts skip at most this many path vertices (0: any; fewer is faster)
    polish: bool = True  # metric objective with margins: optimise the path's controls locally (SLSQP)
    polish_segments: int = 40  # number of constant-control segments of the polished path
    polish_iterations: int = 300  # SLSQP iteration limit
    zigzag_leg_m: float = 0.0  # planar objective: also realise the relaxed geodesic (control.zigzag); 0: off

    def __post_init__(self) -> None:
        if not (self.resolution_m > 0 and math.isfinite(self.resolution_m)):
            raise ControlError(f"resolution_m must be finite and > 0, got {self.resolution_m}")
        if int(self.heading_radius) != self.heading_radius or self.heading_radius < 1:
            raise ControlError(f"heading_radius must be a positive integer, got {self.heading_radius}")
        if self.objective not in OBJECTIVES:
            raise ControlError(f"objective must be one of {OBJECTIVES}, got {self.objective!r}")
        if not self.rotation_weight >= 0:
            raise ControlError(f"rotation_weight must be ≥ 0, got {self.rotation_weight}")
        if self.sample_step_m is not None and not self.sample_step_m > 0:
            raise ControlError(f"sample_step_m must be > 0, got {self.sample_step_m}")
        if not self.sample_step_rad > 0:
            raise ControlError(f"sample_step_rad must be > 0, got {self.sample_step_rad}")
        if self.connect_radius_cells < 1:
            raise ControlError(f"connect_radius_cells must be ≥ 1, got {self.connect_radius_cells}")
        if int(self.refine_span) != self.refine_span or self.refine_span < 0:
            raise ControlError(f"refine_span must be an integer ≥ 0, got {self.refine_span}")
        if not (math.isfinite(self.zigzag_leg_m) and self.zigzag_leg_m >= 0):
            raise ControlError(f"zigzag_leg_m must be finite and ≥ 0, got {self.zigzag_leg_m}")

    @property
    def use_arcs(self) -> bool:
        return self.objective == "metric" if self.arcs is None else bool(self.arcs)

    @property
    def step_m(self) -> float:
        return self.resolution_m / 2 if self.sample_step_m is None else float(self.sample_step_m)


@dataclass(frozen=True)
class PathLength:
    """Lengths of a path from a start to the goal.

    ``planar_m``: ∫√(dx² + dy²) (m); ``metric``: ∫√(dx² + dy² + dθ²) in (m, m, rad) (eq. 56 numerator);
    ``rotation_rad``: ∫|dθ|; ``straight_m`` = ‖p₀ − p*‖ and ``straight_metric`` = ‖q₀ − q*‖ with the angle
    difference wrapped to (−π, π] (eq. 56 denominator); ``lattice_*``: the same for the unrefined lattice path.
    """

    planar_m: float
    metric: float
    rotation_rad: float
    straight_m: float
    straight_metric: float
    lattice_planar_m: float
    lattice_metric: float
    planar_infimum_m: float

    @property
    def ratio(self) -> float:
        """planar_m / straight_m (1 when both vanish)."""
        return _ratio(self.planar_m, self.straight_m)

    @property
    def infimum_ratio(self) -> float:
        """planar_infimum_m / straight_m."""
        return _ratio(self.planar_infimum_m, self.straight_m)

    @property
    def metric_ratio(self) -> float:
        """metric / straight_metric: the arc-length ratio of eq. 56 for this path."""
        return _ratio(self.metric, self.straight_metric)


def _ratio(a: float, b: float) -> float:
    if b > 1e-12:
        return a / b
    return 1.0 if a <= 1e-12 else math.inf


@dataclass(frozen=True)
class _Route:
    """A solved path and the lengths that come with it (:meth:`ShortestPathField.solve` adds the rest)."""

    poses: FloatArray
    planar: float
    metric: float
    rotation: float
    lattice_planar: float
    lattice_metric: float


@dataclass(frozen=True)
class ShortestPath:
    """A path (poses (N, 3), θ unwrapped, from the start to the goal) and its lengths."""

    poses: FloatArray
    length: PathLength
    objective: str


@dataclass(frozen=True)
class PointLandmarkVisibility:
    """A point landmark seen within ±``fov_half_rad`` of straight ahead (bearing π/2) at a distance in (d_min, d_max).

    The single-landmark, limited-field-of-view visibility of Bhattacharya et al. (2007) and Salaris et al.
    (2010), as a predicate over poses (N, 3); bearings as in control.camera_map.
    """

    fov_half_rad: float
    position: tuple[float, float] = (0.0, 0.0)
    d_min_m: float = 0.0
    d_max_m: float = math.inf

    def __post_init__(self) -> None:
        if not 0 < self.fov_half_rad < np.pi / 2:
            raise ControlError(f"fov_half_rad must lie in (0, π/2), got {self.fov_half_rad}")
        if not 0 <= self.d_min_m < self.d_max_m:
            raise ControlError(f"need 0 ≤ d_min_m < d_max_m, got {self.d_min_m}, {self.d_max_m}")

    def __call__(self, q: FloatArray) -> BoolArray:
        poses, _ = as_poses(q)
        bx, by = self.position
        zeta = bearing_parts(poses[:, 0], poses[:, 1], poses[:, 2], bx, by)
        d = np.hypot(poses[:, 0] - bx, poses[:, 1] - by)
        return (np.abs(wrap_angle(zeta - np.pi / 2)) < self.fov_half_rad) & (d > self.d_min_m) & (d < self.d_max_m)

    def margins(self, q: FloatArray) -> FloatArray:
        """h − |ζ − π/2|, d − d_min and (if finite) d_max − d: positive exactly inside."""
        bx, by = self.position
        zeta = bearing_parts(q[:, 0], q[:, 1], q[:, 2], bx, by)
        d = np.hypot(q[:, 0] - bx, q[:, 1] - by)
        cols = [self.fov_half_rad - np.abs(wrap_angle(zeta - np.pi / 2)), d - self.d_min_m]
        if math.isfinite(self.d_max_m):
            cols.append(self.d_max_m - d)
        return np.stack(cols, axis=-1)


def lattice_directions(radius: int) -> IntArray:
    """Primitive integer vectors (a, b), a² + b² ≤ radius², sorted by the heading θ = atan2(−a, b) they face."""
    r = int(radius)
    out = [
        (a, b)
        for a in range(-r, r + 1)
        for b in range(-r, r + 1)
        if (a, b) != (0, 0) and a * a + b * b <= r * r and math.gcd(abs(a), abs(b)) == 1
    ]
    dirs = np.array(out, dtype=np.int64)
    order = np.argsort(np.arctan2(-dirs[:, 0], dirs[:, 1]), kind="stable")
    return dirs[order]


def navigation_margins(nav: ThreeBeaconNavigation) -> Margins:
    """The five factors of the denominator of φ̄ (§II-B) as margins: Q is where all are positive."""

    def margins(q: FloatArray) -> FloatArray:
        z1, z2, z3 = camera_map_parts(q[:, 0], q[:, 1], q[:, 2], nav.landmark)
        return np.stack([nav.zeta_max - z1, z1 - z2, z2 - z3, z3 - nav.zeta_min, z1 - z3 - nav.zeta_d], axis=-1)

    return margins


def navigation_bounds(nav: ThreeBeaconNavigation) -> tuple[float, float, float, float]:
    """A box (x_min, x_max, y_min, y_max) holding the positions of Q: where b₁b₃ subtends more than ζ_d.

    That set lies in the two discs of radius R = d_b / (2 sin ζ_d) through b₁ and b₃ (inscribed angle ζ_d),
    hence within R + √(R² − d_b²/4) of the midpoint of b₁b₃.
    """
    b = nav.landmark.beacons
    mid = (b[0] + b[2]) / 2
    d_b = nav.landmark.baseline_m
    big_r = d_b / (2 * math.sin(nav.zeta_d))
    reach = big_r + math.sqrt(max(big_r * big_r - d_b * d_b / 4, 0.0))
    return (mid[0] - reach, mid[0] + reach, mid[1] - reach, mid[1] + reach)


def _ramp(counts: IntArray) -> tuple[IntArray, FloatArray]:
    """For groups of ``counts`` samples: the owner of each sample and its parameter t = 1/c, 2/c, …, 1."""
    counts = np.asarray(counts, dtype=np.int64)
    owner = np.repeat(np.arange(len(counts)), counts)
    start = np.repeat(np.cumsum(counts) - counts, counts)
    local = np.arange(int(counts.sum())) - start
    return owner, (local + 1) / np.repeat(counts, counts)


def _forward(theta: ArrayLike) -> FloatArray:
    th = np.asarray(theta, dtype=float)
    return np.stack([-np.sin(th), np.cos(th)], axis=-1)


@dataclass
class _Piece:
    """One motion of a path: samples (M, 3) from its first pose to its last, its lengths and its cost."""

    samples: FloatArray
    planar: float
    metric: float
    rotation: float
    cost: float
    kind: str  # "rotate" | "straight" | "arc" | "connector"


@dataclass(frozen=True)
class _Primitive:
    """An arc primitive from heading k: lattice offset (di, dj), end heading, cost, samples relative to the start."""

    di: int
    dj: int
    end: int
    planar: float
    metric: float
    rotation: float
    offsets: FloatArray  # (M, 3): x, y offsets (m) and absolute θ of the samples after the start pose


@dataclass(eq=False)
class ShortestPathField:
    """Costs to go to one goal over a lattice in (x, y, θ), built once; then ``length(start)``, ``path(start)``.

    ``inside``: the visibility set Q as a predicate on poses (N, 3); ``bounds``: (x_min, x_max, y_min, y_max)
    containing every position of Q that matters; ``margins``: optional smooth functions (N, 3) -> (N, m), all
    positive exactly inside Q, used by the metric objective's polish. See :meth:`for_navigation` for the
    three-beacon problem, :class:`PointLandmarkVisibility` for a single landmark.
    """

    goal: FloatArray
    inside: Visibility
    bounds: tuple[float, float, float, float]
    spec: LatticeSpec = field(default_factory=LatticeSpec)
    margins: Margins | None = None

    def __post_init__(self) -> None:
        self.goal = np.asarray(self.goal, dtype=float).reshape(3).copy()
        self.goal[2] = float(wrap_angle(self.goal[2]))
        if not np.isfinite(self.goal).all():
            raise ControlError(f"goal must be finite, got {self.goal.tolist()}")
        x_min, x_max, y_min, y_max = (float(v) for v in self.bounds)
        if not (x_min < x_max and y_min < y_max):
            raise ControlError(f"bounds must be (x_min, x_max, y_min, y_max) with min < max, got {self.bounds}")
        if not bool(self._inside(self.goal[None, :])[0]):
            raise ControlError(f"goal {self.goal.tolist()} lies outside the visibility set Q")
        self._build()
        # the solved paths, most recent last; a plain dict owned by the field (a per-instance functools.lru_cache
        # of a bound method is a reference cycle: an evicted plan's ~45 MiB of lattice would then wait for the
        # cyclic collector, and a supervisor grew by a plan a goal — docs/results/soak)
        self._solved: OrderedDict[tuple[float, float, float], _Route] = OrderedDict()
        self._solved_lock = threading.Lock()

    # ------------------------------------------------------------------------------------------------------
    # construction

    @classmethod
    def for_navigation(
        cls, nav: ThreeBeaconNavigation, spec: LatticeSpec | None = None, goal: ArrayLike | None = None
    ) -> ShortestPathField:
        """The field of the three-beacon problem: Q = ``nav.inside`` (§II-B), goal ``goal`` or ``nav.goal``."""
        g = nav.goal if goal is None else np.asarray(goal, dtype=float)
        return cls(g, nav.inside, navigation_bounds(nav), spec or LatticeSpec(), navigation_margins(nav))

    def _inside(self, poses: FloatArray) -> BoolArray:
        out = np.empty(len(poses), dtype=bool)
        for s in range(0, len(poses), _CHUNK):
            out[s : s + _CHUNK] = np.asarray(self.inside(poses[s : s + _CHUNK]), dtype=bool)
        return out

    def _rotation_cost(self, rot: ArrayLike) -> FloatArray:
        r = np.abs(np.asarray(rot, dtype=float))
        cost: FloatArray = r if self.spec.objective == "metric" else self.spec.rotation_weight * r
        return cost

    def _build(self) -> None:
        sp = self.spec
        h = sp.resolution_m
        self.dirs = lattice_directions(sp.heading_radius)
        self.theta = np.arctan2(-self.dirs[:, 0], self.dirs[:, 1]).astype(float)
        n = len(self.dirs)
        x_min, x_max, y_min, y_max = self.bounds
        gx, gy = self.goal[0], self.goal[1]
        i_lo = math.floor((min(x_min, gx) - gx) / h) - 1
        i_hi = math.ceil((max(x_max, gx) - gx) / h) + 1
        j_lo = math.floor((min(y_min, gy) - gy) / h) - 1
        j_hi = math.ceil((max(y_max, gy) - gy) / h) + 1
        self.x0, self.y0 = gx + i_lo * h, gy + j_lo * h
        self.nx, self.ny = i_hi - i_lo + 1, j_hi - j_lo + 1
        self.goal_ij = (-i_lo, -j_lo)
        feasible = self._feasible_mask(n)
        self.feasible = feasible
        ids = np.full(feasible.shape, -1, dtype=np.int32)
        ids[feasible] = np.arange(int(feasible.sum()))
        self.ids = ids
        self.node_k, self.node_i, self.node_j = (a.astype(np.int64) for a in np.nonzero(feasible))
        self.n_nodes = len(self.node_k)
        self.arc_table: list[dict[tuple[int, int, int], _Primitive]] = [{} for _ in range(n)]
        rows: list[IntArray] = []
        cols: list[IntArray] = []
        wts: list[FloatArray] = []
        for r, c, w in self._straight_edges():
            rows.append(r)
            cols.append(c)
            wts.append(w)
        for r, c, w in self._rotation_edges():
            rows.append(r)
            cols.append(c)
            wts.append(w)
        if sp.use_arcs:
            for r, c, w in self._arc_edges():
                rows.append(r)
                cols.append(c)
                wts.append(w)
        goal_nodes, goal_conn = self._goal_connectors()
        if len(goal_nodes) == 0:
            raise ControlError(
                f"the goal {self.goal.tolist()} joins no lattice node by a visible connector; "
                "refine the lattice (resolution_m, heading_radius)"
            )
        self.goal_conn = goal_conn
        virtual = self.n_nodes
        rows.append(np.full(len(goal_nodes), virtual, dtype=np.int64))
        cols.append(goal_nodes)
        wts.append(np.maximum(goal_conn["cost"], _TINY))
        r_all, c_all, w_all = np.concatenate(rows), np.concatenate(cols), np.concatenate(wts)
        graph = coo_matrix((np.maximum(w_all, _TINY), (r_all, c_all)), shape=(virtual + 1, virtual + 1)).tocsr()
        self.n_edges = graph.nnz
        dist, pred = dijkstra(graph, directed=False, indices=virtual, return_predecessors=True)
        self.dist = np.asarray(dist, dtype=float)
        self.pred = np.asarray(pred, dtype=np.int64)
        self.virtual = virtual
        self._build_relaxed()

    def _node_poses(self, k: IntArray, i: IntArray, j: IntArray) -> FloatArray:
        h = self.spec.resolution_m
        return np.stack([self.x0 + i * h, self.y0 + j * h, self.theta[k]], axis=-1)

    def _feasible_mask(self, n: int) -> BoolArray:
        """Which lattice poses are in Q: a coarse pass (every 4th cell) finds the region, then every cell near it."""
        h = self.spec.resolution_m
        stride = 4
        ci = np.arange(0, self.nx, stride)
        cj = np.arange(0, self.ny, stride)
        gi, gj = np.meshgrid(ci, cj, indexing="ij")
        coarse = np.zeros(gi.shape, dtype=bool)
        px, py = self.x0 + gi.ravel() * h, self.y0 + gj.ravel() * h
        for k in range(n):
            q = np.stack([px, py, np.full(px.shape, self.theta[k])], axis=-1)
            coarse |= self._inside(q).reshape(gi.shape)
        # dilate by two coarse cells, then mark every fine cell whose nearest coarse cell is marked
        grown = coarse.copy()
        for _ in range(2):
            g = grown.copy()
            g[1:, :] |= grown[:-1, :]
            g[:-1, :] |= grown[1:, :]
            g[:, 1:] |= grown[:, :-1]
            g[:, :-1] |= grown[:, 1:]
            grown = g
        fi = np.minimum(np.rint(np.arange(self.nx) / stride).astype(int), len(ci) - 1)
        fj = np.minimum(np.rint(np.arange(self.ny) / stride).astype(int), len(cj) - 1)
        candidate = grown[np.ix_(fi, fj)]
        ii, jj = np.nonzero(candidate)
        feasible = np.zeros((n, self.nx, self.ny), dtype=bool)
        px, py = self.x0 + ii * h, self.y0 + jj * h
        for k in range(n):
            q = np.stack([px, py, np.full(px.shape, self.theta[k])], axis=-1)
            feasible[k, ii, jj] = self._inside(q)
        return feasible

    def _samples_ok(self, owner: IntArray, poses: FloatArray, n_owners: int) -> BoolArray:
        bad = ~self._inside(poses)
        ok: BoolArray = np.bincount(owner[bad], minlength=n_owners) == 0
        return ok

    def _straight_edges(self) -> list[tuple[IntArray, IntArray, FloatArray]]:
        """Forward steps (i, j, k) → (i + aₖ, j + bₖ, k) whose samples are all in Q (cost: planar length)."""
        h = self.spec.resolution_m
        out = []
        for k in range(len(self.dirs)):
            a, b = (int(v) for v in self.dirs[k])
            ii, jj = np.nonzero(self.feasible[k])
            ti, tj = ii + a, jj + b
            keep = (ti >= 0) & (ti < self.nx) & (tj >= 0) & (tj < self.ny)
            ii, jj, ti, tj = ii[keep], jj[keep], ti[keep], tj[keep]
            keep = self.feasible[k, ti, tj]
            ii, jj, ti, tj = ii[keep], jj[keep], ti[keep], tj[keep]
            if len(ii) == 0:
                continue
            length = math.hypot(a, b) * h
            m = max(1, math.ceil(length / self.spec.step_m))
            if m > 1:
                t = np.arange(1, m) / m
                px = self.x0 + (ii[:, None] + a * t[None, :]) * h
                py = self.y0 + (jj[:, None] + b * t[None, :]) * h
                q = np.stack([px.ravel(), py.ravel(), np.full(px.size, self.theta[k])], axis=-1)
                ok = self._inside(q).reshape(px.shape).all(axis=1)
                ii, jj, ti, tj = ii[ok], jj[ok], ti[ok], tj[ok]
            out.append((self.ids[k, ii, jj], self.ids[k, ti, tj], np.full(len(ii), length)))
        return out

    def _rotation_edges(self) -> list[tuple[IntArray, IntArray, FloatArray]]:
        """In-place rotations k → k + 1 (CCW) whose samples are all in Q."""
        h = self.spec.resolution_m
        n = len(self.dirs)
        out = []
        for k in range(n):
            k2 = (k + 1) % n
            ii, jj = np.nonzero(self.feasible[k] & self.feasible[k2])
            if len(ii) == 0:
                continue
            dth = float(wrap_angle(self.theta[k2] - self.theta[k]))
            m = max(1, math.ceil(abs(dth) / self.spec.sample_step_rad))
            if m > 1:
                t = np.arange(1, m) / m
                th = self.theta[k] + dth * t
                px = np.repeat(self.x0 + ii * h, m - 1)
                py = np.repeat(self.y0 + jj * h, m - 1)
                q = np.stack([px, py, np.tile(th, len(ii))], axis=-1)
                ok = self._inside(q).reshape(len(ii), m - 1).all(axis=1)
                ii, jj = ii[ok], jj[ok]
            cost = float(self._rotation_cost(dth))
            out.append((self.ids[k, ii, jj], self.ids[k2, ii, jj], np.full(len(ii), cost)))
        return out

    def _arc_primitives(self, k: int) -> list[_Primitive]:
        """Arcs from heading k to k ± 1, completed by a straight piece (before or after) to a lattice point.

        A forward arc of radius R turning by Δθ has the chord 2R sin(|Δθ|/2) along the mean heading; with a
        straight piece L along the first or the last heading the offset v = R c + L f is linear in (R, L),
        solved for the integer offsets v with |v| ≤ 2K cells; the two shortest with R ≥ ½ cell, L ≥ 0 per
        (turn, order) are kept.
        """
        h = self.spec.resolution_m
        n = len(self.dirs)
        reach = 2 * self.spec.heading_radius
        span = range(-reach, reach + 1)
        grid = np.array([(a, b) for a in span for b in span if 0 < a * a + b * b <= reach**2], dtype=float)
        prims: list[_Primitive] = []
        th0 = float(self.theta[k])
        for k2 in ((k + 1) % n, (k - 1) % n):
            th1 = float(self.theta[k2])
            dth = float(wrap_angle(th1 - th0))
            chord = 2 * math.sin(abs(dth) / 2) * _forward(th0 + dth / 2)
            for order in ("arc-straight", "straight-arc"):
                f = _forward(th1 if order == "arc-straight" else th0)
                mat = np.column_stack([chord, f])
                sol = np.linalg.solve(mat, grid.T).T  # (R, L) in cells
                ok = (sol[:, 0] >= 0.5) & (sol[:, 1] >= -1e-9)
                if not ok.any():
                    continue
                cand = np.flatnonzero(ok)
                cand = cand[np.argsort(np.hypot(grid[cand, 0], grid[cand, 1]), kind="stable")][:2]
                for c in cand:
                    radius, straight = sol[c, 0] * h, max(sol[c, 1], 0.0) * h
                    prims.append(self._make_arc(k, k2, dth, radius, straight, order, grid[c]))
        return prims

    def _make_arc(
        self, k: int, k2: int, dth: float, radius: float, straight: float, order: str, cells: FloatArray
    ) -> _Primitive:
        sp = self.spec
        th0 = float(self.theta[k])
        m_arc = max(2, math.ceil(max(radius * abs(dth) / sp.step_m, abs(dth) / sp.sample_step_rad)))
        phi = th0 + dth * np.arange(1, m_arc + 1) / m_arc
        sgn = 1.0 if dth > 0 else -1.0
        arc_xy = sgn * radius * np.stack([np.cos(phi) - math.cos(th0), np.sin(phi) - math.sin(th0)], axis=-1)
        arc = np.column_stack([arc_xy, phi])
        m_str = max(1, math.ceil(straight / sp.step_m)) if straight > 0 else 0
        t = np.arange(1, m_str + 1) / max(m_str, 1)
        if order == "arc-straight":
            f = _forward(th0 + dth)
            line = np.column_stack([arc_xy[-1] + straight * t[:, None] * f, np.full(m_str, th0 + dth)])
            offsets = np.vstack([arc, line])
        else:
            f = _forward(th0)
            line = np.column_stack([straight * t[:, None] * f, np.full(m_str, th0)])
            base = line[-1, :2] if m_str else np.zeros(2)
            offsets = np.vstack([line, np.column_stack([arc_xy + base, phi])])
        planar = radius * abs(dth) + straight
        metric = abs(dth) * math.hypot(radius, 1.0) + straight
        return _Primitive(round(float(cells[0])), round(float(cells[1])), k2, planar, metric, abs(dth), offsets)

    def _arc_edges(self) -> list[tuple[IntArray, IntArray, FloatArray]]:
        h = self.spec.resolution_m
        out = []
        for k in range(len(self.dirs)):
            table: dict[tuple[int, int, int], _Primitive] = {}
            for p in self._arc_primitives(k):
                key = (p.di, p.dj, p.end)
                if key not in table or self._prim_cost(p) < self._prim_cost(table[key]):
                    table[key] = p
            self.arc_table[k] = table
            ii, jj = np.nonzero(self.feasible[k])
            for p in table.values():
                ti, tj = ii + p.di, jj + p.dj
                keep = (ti >= 0) & (ti < self.nx) & (tj >= 0) & (tj < self.ny)
                si, sj, ti, tj = ii[keep], jj[keep], ti[keep], tj[keep]
                keep = self.feasible[p.end, ti, tj]
                si, sj, ti, tj = si[keep], sj[keep], ti[keep], tj[keep]
                if len(si) == 0:
                    continue
                m = len(p.offsets)
                px = (self.x0 + si * h)[:, None] + p.offsets[None, :, 0]
                py = (self.y0 + sj * h)[:, None] + p.offsets[None, :, 1]
                q = np.stack([px.ravel(), py.ravel(), np.tile(p.offsets[:, 2], len(si))], axis=-1)
                ok = self._inside(q).reshape(len(si), m).all(axis=1)
                si, sj, ti, tj = si[ok], sj[ok], ti[ok], tj[ok]
                out.append((self.ids[k, si, sj], self.ids[p.end, ti, tj], np.full(len(si), self._prim_cost(p))))
        return out

    def _prim_cost(self, p: _Primitive) -> float:
        if self.spec.objective == "metric":
            return p.metric
        return p.planar + self.spec.rotation_weight * p.rotation

    # ------------------------------------------------------------------------------------------------------
    # connectors: rotate to face the target, drive straight (forward or backward), rotate to its heading

    def _connect(self, a: FloatArray, b: FloatArray) -> dict[str, FloatArray]:
        """Visible rotate–drive–rotate connectors a[p] → b[p] (poses (P, 3)); the cheaper of forward/backward.

        Returns arrays ``ok``, ``cost``, ``planar``, ``metric``, ``rotation``, ``facing``, ``r1``, ``r2``.
        """
        v = b[:, :2] - a[:, :2]
        length = np.hypot(v[:, 0], v[:, 1])
        moving = length > 1e-12
        best: dict[str, FloatArray] = {
            "ok": np.zeros(len(a), dtype=bool),
            "cost": np.full(len(a), np.inf),
            "planar": np.zeros(len(a)),
            "metric": np.zeros(len(a)),
            "rotation": np.zeros(len(a)),
            "facing": a[:, 2].copy(),
            "r1": np.zeros(len(a)),
            "r2": np.zeros(len(a)),
        }
        facing_fwd = np.arctan2(-v[:, 0], v[:, 1])
        for facing in (facing_fwd, wrap_angle(facing_fwd + np.pi)):
            facing = np.where(moving, facing, a[:, 2])
            r1 = np.where(moving, wrap_angle(facing - a[:, 2]), wrap_angle(b[:, 2] - a[:, 2]))
            fac = np.where(moving, facing, b[:, 2])
            r2 = np.where(moving, wrap_angle(b[:, 2] - fac), 0.0)
            rot = np.abs(r1) + np.abs(r2)
            cost = length + self._rotation_cost(rot)
            # cheap screen: the two poses at which the drive starts and ends
            ends = np.vstack([np.column_stack([a[:, :2], fac]), np.column_stack([b[:, :2], fac])])
            cand = np.flatnonzero((self._inside(ends).reshape(2, -1).all(axis=0)) & (cost < best["cost"]))
            if len(cand) == 0:
                continue
            ok = self._connector_samples_ok(a[cand], b[cand], fac[cand], r1[cand], r2[cand])
            win = cand[ok]
            best["ok"][win] = True
            best["cost"][win] = cost[win]
            best["planar"][win] = length[win]
            best["metric"][win] = length[win] + rot[win]
            best["rotation"][win] = rot[win]
            best["facing"][win] = fac[win]
            best["r1"][win] = r1[win]
            best["r2"][win] = r2[win]
        return best

    def _connector_parts(
        self, a: FloatArray, b: FloatArray, fac: FloatArray, r1: FloatArray, r2: FloatArray
    ) -> tuple[IntArray, FloatArray]:
        """Flattened samples (owner, poses) of connectors, without the start pose, ending on b."""
        sp = self.spec
        length = np.hypot(b[:, 0] - a[:, 0], b[:, 1] - a[:, 1])
        n1 = np.maximum(1, np.ceil(np.abs(r1) / sp.sample_step_rad)).astype(np.int64)
        n2 = np.maximum(1, np.ceil(np.abs(r2) / sp.sample_step_rad)).astype(np.int64)
        ns = np.maximum(1, np.ceil(length / sp.step_m)).astype(np.int64)
        o1, t1 = _ramp(n1)
        rot1 = np.column_stack([a[o1, 0], a[o1, 1], a[o1, 2] + r1[o1] * t1])
        o2, t2 = _ramp(ns)
        drive = np.column_stack([a[o2, :2] + (b[o2, :2] - a[o2, :2]) * t2[:, None], fac[o2]])
        o3, t3 = _ramp(n2)
        rot2 = np.column_stack([b[o3, 0], b[o3, 1], fac[o3] + r2[o3] * t3])
        owner = np.concatenate([o1, o2, o3])
        poses = np.vstack([rot1, drive, rot2])
        # group each connector's samples together, in order: rotation, drive, rotation
        phase = np.concatenate([np.zeros(len(o1)), np.ones(len(o2)), np.full(len(o3), 2.0)])
        order = np.lexsort((np.arange(len(owner)), phase, owner))
        return owner[order], poses[order]

    def _connector_samples_ok(
        self, a: FloatArray, b: FloatArray, fac: FloatArray, r1: FloatArray, r2: FloatArray
    ) -> BoolArray:
        owner, poses = self._connector_parts(a, b, fac, r1, r2)
        return self._samples_ok(owner, poses, len(a))

    def _connector_piece(self, a: FloatArray, b: FloatArray, c: dict[str, FloatArray], idx: int) -> _Piece:
        _, poses = self._connector_parts(
            a[None, :], b[None, :], c["facing"][idx : idx + 1], c["r1"][idx : idx + 1], c["r2"][idx : idx + 1]
        )
        samples = np.vstack([a[None, :], poses])
        return _Piece(samples, float(c["planar"][idx]), float(c["metric"][idx]), float(c["rotation"][idx]),
                      float(c["cost"][idx]), "connector")

    def _near_nodes(self, x: float, y: float) -> IntArray:
        """Node ids at the lattice positions within ``connect_radius_cells`` of (x, y), every heading."""
        h = self.spec.resolution_m
        r = self.spec.connect_radius_cells
        ci, cj = (x - self.x0) / h, (y - self.y0) / h
        di = np.arange(-r - 1, r + 2)
        gi, gj = np.meshgrid(np.rint(ci).astype(int) + di, np.rint(cj).astype(int) + di, indexing="ij")
        gi, gj = gi.ravel(), gj.ravel()
        keep = (gi >= 0) & (gi < self.nx) & (gj >= 0) & (gj < self.ny) & (np.hypot(gi - ci, gj - cj) <= r + 1e-9)
        gi, gj = gi[keep], gj[keep]
        ids = self.ids[:, gi, gj].ravel()
        return ids[ids >= 0].astype(np.int64)

    def _goal_connectors(self) -> tuple[IntArray, dict[str, FloatArray]]:
        nodes = self._near_nodes(self.goal[0], self.goal[1])
        if len(nodes) == 0:
            return nodes, {}
        b = self._node_poses(self.node_k[nodes], self.node_i[nodes], self.node_j[nodes])
        a = np.repeat(self.goal[None, :], len(nodes), axis=0)
        conn = self._connect(a, b)
        ok = conn["ok"]
        self.goal_conn_nodes = nodes[ok]
        return nodes[ok], {k: v[ok] for k, v in conn.items()}

    # ------------------------------------------------------------------------------------------------------
    # queries

    def cost_to_go(self, node: int) -> float:
        """Lattice cost from a node id to the goal (objective units)."""
        return float(self.dist[node])

    def solve(self, start: ArrayLike) -> ShortestPath:
        """The shortest visible path from ``start`` (x, y, θ) to the goal; raises :class:`NoPathError` saying why."""
        key = self._key(start)
        route = self._route(key)
        start_a = np.array(key)
        dxy = self.goal[:2] - start_a[:2]
        dth = float(wrap_angle(self.goal[2] - start_a[2]))
        length = PathLength(
            planar_m=route.planar,
            metric=route.metric,
            rotation_rad=route.rotation,
            straight_m=float(np.hypot(*dxy)),
            straight_metric=float(math.sqrt(dxy[0] ** 2 + dxy[1] ** 2 + dth**2)),
            lattice_planar_m=route.lattice_planar,
            lattice_metric=route.lattice_metric,
            planar_infimum_m=min(self._relaxed_value(start_a), route.planar),
        )
        return ShortestPath(route.poses, length, self.spec.objective)

    def _key(self, start: ArrayLike) -> tuple[float, float, float]:
        q, single = as_poses(start, "start")
        if not single:
            raise ControlError(f"start must be one pose (3,), got shape {np.shape(start)}")
        return float(q[0, 0]), float(q[0, 1]), float(wrap_angle(q[0, 2]))

    def _route(self, key: tuple[float, float, float]) -> _Route:
        """:meth:`_route_uncached` with the last SOLVE_CACHE_SIZE answers kept (a NoPathError is not kept)."""
        with self._solved_lock:
            hit = self._solved.get(key)
            if hit is not None:
                self._solved.move_to_end(key)
                return hit
        route = self._route_uncached(key)
        with self._solved_lock:
            self._solved[key] = route
            if len(self._solved) > SOLVE_CACHE_SIZE:
                self._solved.popitem(last=False)
        return route

    def length(self, start: ArrayLike) -> PathLength:
        """Lengths of the shortest visible path from ``start`` (see :class:`PathLength`)."""
        return self.solve(start).length

    def path(self, start: ArrayLike) -> FloatArray:
        """Poses (N, 3) of the shortest visible path from ``start`` to the goal (θ unwrapped, densely sampled).

        What the supervisor asks at each plan: the path without its lengths (the planar infimum of
        :meth:`solve` costs as much again)."""
        return self._route(self._key(start)).poses.copy()

    def _route_uncached(self, start_t: tuple[float, float, float]) -> _Route:
        start = np.array(start_t)
        if not bool(self._inside(start[None, :])[0]):
            raise NoPathError(f"start {np.round(start, 4).tolist()} lies outside the visibility set Q")
        nodes = self._near_nodes(start[0], start[1])
        nodes = nodes[np.isfinite(self.dist[nodes])]
        best_total, best_node, conn, idx = math.inf, -1, None, -1
        if len(nodes):
            b = self._node_poses(self.node_k[nodes], self.node_i[nodes], self.node_j[nodes])
            c = self._connect(np.repeat(start[None, :], len(nodes), axis=0), b)
            total = np.where(c["ok"], c["cost"] + self.dist[nodes], np.inf)
            if np.isfinite(total).any():
                idx = int(np.argmin(total))
                best_total, best_node, conn = float(total[idx]), int(nodes[idx]), c
        direct = self._connect(start[None, :], self.goal[None, :])
        pieces: list[_Piece]
        if direct["ok"][0] and direct["cost"][0] <= best_total:
            pieces = [self._connector_piece(start, self.goal, direct, 0)]
        elif conn is None:
            near = self._near_nodes(start[0], start[1])
            if len(near) == 0 or not np.isfinite(self.dist[near]).any():
                why = (
                    "no lattice node near it is connected to the goal inside Q"
                    if len(near)
                    else "no lattice node within the connection radius is inside Q"
                )
            else:
                why = "no visible rotate–drive–rotate connector reaches a lattice node from it"
            raise NoPathError(
                f"start {np.round(start, 4).tolist()}: {why} (resolution {self.spec.resolution_m} m, "
                f"heading radius {self.spec.heading_radius}); refine the lattice or move the start inside Q"
            )
        else:
            b_node = self._node_poses(self.node_k[best_node : best_node + 1], self.node_i[best_node : best_node + 1],
                                      self.node_j[best_node : best_node + 1])[0]
            pieces = [self._connector_piece(start, b_node, conn, idx)]
            pieces += self._lattice_pieces(best_node)
        lattice_planar = sum(p.planar for p in pieces)
        lattice_metric = sum(p.metric for p in pieces)
        if self.spec.refine and len(pieces) > 1:
            pieces = self._refine(pieces)
        poses = np.vstack([pieces[0].samples] + [p.samples[1:] for p in pieces[1:]])
        poses[:, 2] = np.unwrap(poses[:, 2])
        planar = float(sum(p.planar for p in pieces))
        metric = float(sum(p.metric for p in pieces))
        rotation = float(sum(p.rotation for p in pieces))
        if self.spec.objective == "metric" and self.spec.polish and self.margins is not None:
            polished = self._polish(poses)
            if polished is not None and polished[2] < metric:
                poses, planar, metric, rotation = polished
        if self.spec.objective == "planar" and self.spec.zigzag_leg_m > 0:
            zz = self.zigzag(start, self.spec.zigzag_leg_m)
            if zz is not None and zz[1] < planar:
                poses, planar = zz
                d = np.diff(poses, axis=0)
                rotation = float(np.abs(d[:, 2]).sum())
                metric = float(np.linalg.norm(d, axis=1).sum())
        return _Route(poses, planar, metric, rotation, float(lattice_planar), float(lattice_metric))

    def _lattice_pieces(self, node: int) -> list[_Piece]:
        """The primitives from a node along the predecessors to the goal, and the goal connector."""
        pieces: list[_Piece] = []
        u = node
        guard = 0
        while True:
            v = int(self.pred[u])
            if v == self.virtual:
                break
            if v < 0 or guard > self.n_nodes:
                raise NoPathError("internal: broken predecessor chain")  # pragma: no cover
            pieces.append(self._edge_piece(u, v))
            u = v
            guard += 1
        # goal connector was built goal → node; reverse it
        at = int(np.flatnonzero(self.goal_conn_nodes == u)[0])
        node_pose = self._node_poses(self.node_k[u : u + 1], self.node_i[u : u + 1], self.node_j[u : u + 1])[0]
        gp = self._connector_piece(self.goal, node_pose, self.goal_conn, at)
        gp.samples = gp.samples[::-1].copy()
        pieces.append(gp)
        return pieces

    def _edge_piece(self, u: int, v: int) -> _Piece:
        h = self.spec.resolution_m
        ku, kv = int(self.node_k[u]), int(self.node_k[v])
        di, dj = int(self.node_i[v] - self.node_i[u]), int(self.node_j[v] - self.node_j[u])
        pu = self._node_poses(self.node_k[u : u + 1], self.node_i[u : u + 1], self.node_j[u : u + 1])[0]
        pv = self._node_poses(self.node_k[v : v + 1], self.node_i[v : v + 1], self.node_j[v : v + 1])[0]
        if di == 0 and dj == 0:
            dth = float(wrap_angle(pv[2] - pu[2]))
            m = max(1, math.ceil(abs(dth) / self.spec.sample_step_rad))
            th = pu[2] + dth * np.arange(m + 1) / m
            samples = np.column_stack([np.full(m + 1, pu[0]), np.full(m + 1, pu[1]), th])
            return _Piece(samples, 0.0, abs(dth), abs(dth), float(self._rotation_cost(dth)), "rotate")
        if ku == kv:
            length = math.hypot(di, dj) * h
            m = max(1, math.ceil(length / self.spec.step_m))
            t = np.arange(m + 1) / m
            samples = np.column_stack([pu[0] + (pv[0] - pu[0]) * t, pu[1] + (pv[1] - pu[1]) * t, np.full(m + 1, pu[2])])
            return _Piece(samples, length, length, 0.0, length, "straight")
        fwd = self.arc_table[ku].get((di, dj, kv))
        rev = self.arc_table[kv].get((-di, -dj, ku))
        reverse = fwd is None or (rev is not None and self._prim_cost(rev) < self._prim_cost(fwd))
        p = rev if reverse else fwd
        assert p is not None
        base = pv if reverse else pu
        samples = np.vstack([base[None, :], np.column_stack([base[0] + p.offsets[:, 0], base[1] + p.offsets[:, 1],
                                                              p.offsets[:, 2]])])
        if reverse:
            samples = samples[::-1].copy()
        return _Piece(samples, p.planar, p.metric, p.rotation, self._prim_cost(p), "arc")

    def _refine(self, pieces: list[_Piece], rounds: int = 4) -> list[_Piece]:
        """Shortcutting: shortest path over the vertices of the path, original pieces or visible connectors."""
        for _ in range(rounds):
            pieces = self._densify(pieces)
            verts = np.vstack([pieces[0].samples[0]] + [p.samples[-1] for p in pieces])
            m = len(verts)
            ii, kk = np.triu_indices(m, k=2)
            if self.spec.refine_span > 0:
                near = kk - ii <= self.spec.refine_span
                ii, kk = ii[near], kk[near]
            c = self._connect(verts[ii], verts[kk])
            sc_cost = np.where(c["ok"], c["cost"], np.inf)
            best = np.full(m, np.inf)
            best[0] = 0.0
            back = np.full(m, -1, dtype=np.int64)
            via = np.full(m, -1, dtype=np.int64)  # index into the shortcut arrays, -1: original piece
            by_target: list[IntArray] = [np.empty(0, dtype=np.int64)] * m
            order = np.argsort(kk, kind="stable")
            bounds = np.searchsorted(kk[order], np.arange(m + 1))
            for t in range(m):
                by_target[t] = order[bounds[t] : bounds[t + 1]]
            for t in range(1, m):
                best[t] = best[t - 1] + pieces[t - 1].cost
                back[t] = t - 1
                cand = by_target[t]
                if len(cand):
                    tot = best[ii[cand]] + sc_cost[cand]
                    j = int(np.argmin(tot))
                    if tot[j] < best[t] - 1e-12:
                        best[t] = tot[j]
                        back[t] = ii[cand[j]]
                        via[t] = cand[j]
            new: list[_Piece] = []
            t = m - 1
            while t > 0:
                if via[t] < 0:
                    new.append(pieces[t - 1])
                else:
                    s = int(back[t])
                    new.append(self._connector_piece(verts[s], verts[t], {k: v[via[t] : via[t] + 1] for k, v in
                                                                         c.items()}, 0))
                t = int(back[t])
            new.reverse()
            improved = sum(p.cost for p in pieces) - sum(p.cost for p in new)
            pieces = new
            if improved < 1e-9:
                break
        return pieces

    def _piece_from_samples(self, samples: FloatArray) -> _Piece:
        """A piece made of pure steps (drive or rotation, as every sampled primitive is): lengths from samples."""
        d = np.diff(samples, axis=0)
        planar = float(np.hypot(d[:, 0], d[:, 1]).sum())
        rotation = float(np.abs(d[:, 2]).sum())
        metric = float(np.linalg.norm(d, axis=1).sum())
        kind = "straight" if rotation < 1e-15 else ("rotate" if planar < 1e-15 else "connector")
        return _Piece(samples, planar, metric, rotation, planar + float(self._rotation_cost(rotation)), kind)

    def _densify(self, pieces: list[_Piece]) -> list[_Piece]:
        """Split long connectors and straight pieces so that shortcuts may leave them part-way."""
        step = 2 * self.spec.resolution_m * max(1, self.spec.heading_radius // 2)
        out: list[_Piece] = []
        for p in pieces:
            if p.kind not in ("connector", "straight") or p.planar <= step:
                out.append(p)
                continue
            # split the drive of a connector (or a straight piece) at points every `step`
            moving = np.flatnonzero(np.hypot(*np.diff(p.samples[:, :2], axis=0).T) > 1e-12)
            lo, hi = int(moving[0]), int(moving[-1]) + 1
            seg = np.hypot(*np.diff(p.samples[:, :2], axis=0).T)
            cum = np.concatenate([[0.0], np.cumsum(seg)])
            cuts = [0, lo]
            cuts += [int(np.searchsorted(cum, target)) for target in np.arange(cum[lo] + step, cum[hi] - 1e-9, step)]
            cuts += [hi, len(p.samples) - 1]
            cuts = sorted(set(cuts))
            pieces_here = [self._piece_from_samples(p.samples[a0 : a1 + 1]) for a0, a1 in itertools.pairwise(cuts)]
            out.extend(pieces_here)
        return out

    # ------------------------------------------------------------------------------------------------------
    # polish (metric objective): local optimisation of piecewise-constant controls

    @staticmethod
    def _pair_controls(poses: FloatArray) -> FloatArray:
        """Signed drive s and rotation dθ (constant over each step) reproducing consecutive poses (θ unwrapped)."""
        d = np.diff(poses, axis=0)
        dth = d[:, 2]
        chord = np.hypot(d[:, 0], d[:, 1])
        mid = poses[:-1, 2] + dth / 2
        f = _forward(mid)
        sign = np.where(f[:, 0] * d[:, 0] + f[:, 1] * d[:, 1] < 0, -1.0, 1.0)
        return np.column_stack([sign * chord / np.sinc(dth / (2 * np.pi)), dth])

    @staticmethod
    def _integrate(
        start: FloatArray, ctrl: FloatArray, fractions: FloatArray, jacobian: bool = False
    ) -> tuple[FloatArray, FloatArray, FloatArray | None]:
        """Poses at the segment ends (N + 1, 3), at ``fractions`` of each segment (N, F, 3), and optionally
        d(inner poses)/d(controls) (N, F, 3, 2N), controls ordered (s₀ … s_N−1, Δθ₀ … Δθ_N−1).

        A segment with constant controls (s, Δθ) moves the chord s·σ(Δθ)·f(θ + Δθ/2), σ(a) = sin(a/2)/(a/2), and
        turns by Δθ (the exact unicycle motion: an arc, a straight line or a rotation in place).
        """
        s, dth = ctrl[:, 0], ctrl[:, 1]
        n = len(s)
        phi = start[2] + np.concatenate([[0.0], np.cumsum(dth)])
        sig = np.sinc(dth / (2 * np.pi))
        mid = phi[:-1] + dth / 2
        step = (s * sig)[:, None] * _forward(mid)
        xy = start[:2] + np.vstack([np.zeros((1, 2)), np.cumsum(step, axis=0)])
        ends = np.column_stack([xy, phi])
        t = fractions[None, :]
        a = dth[:, None] * t
        sig_t = np.sinc(a / (2 * np.pi))
        f_t = _forward(phi[:-1, None] + a / 2)
        sub = (s[:, None] * t * sig_t)[..., None] * f_t
        inner = np.concatenate([xy[:-1, None, :] + sub, (phi[:-1, None] + a)[..., None]], axis=-1)
        if not jacobian:
            return ends, inner, None

        def dsig(x: FloatArray) -> FloatArray:
            half = x / 2
            small = np.abs(x) < 1e-4
            safe = np.where(small, 1.0, half)
            return np.where(small, -x / 12, (np.cos(half) * half - np.sin(half)) / (2 * safe * safe))

        def rot90(v: FloatArray) -> FloatArray:
            return np.stack([-v[..., 1], v[..., 0]], axis=-1)

        nf = fractions.size
        jac = np.zeros((n, nf, 3, 2 * n))
        lower = np.tril(np.ones((n, n), dtype=bool), k=-1)  # [i, j]: segment j lies before segment i
        ds_full = sig[:, None] * _forward(mid)  # d step_j / d s_j
        dth_full = (s * dsig(dth))[:, None] * _forward(mid) + (s * sig / 2)[:, None] * rot90(_forward(mid))
        pxy = inner[..., :2]  # (n, nf, 2)
        # earlier segments j < i
        jac[:, :, :2, :n] = np.where(lower[:, None, None, :], ds_full.T[None, None, :, :], 0.0)
        lever = rot90(pxy[:, :, None, :] - xy[None, None, 1:, :])  # (n, nf, n, 2): R90 (P − E_{j+1})
        dth_xy = dth_full[None, None, :, :] + lever
        jac[:, :, :2, n:] = np.where(lower[:, None, :, None], dth_xy, 0.0).transpose(0, 1, 3, 2)
        jac[:, :, 2, n:] = lower[:, None, :].astype(float)
        # the segment itself
        idx = np.arange(n)
        jac[idx, :, :2, idx] = ((t * sig_t)[..., None] * f_t)[idx]
        own = (s[:, None] * t)[..., None] * (
            (t * dsig(a))[..., None] * f_t + (sig_t * t / 2)[..., None] * rot90(f_t)
        )
        jac[idx, :, :2, n + idx] = own[idx]
        jac[idx, :, 2, n + idx] = np.broadcast_to(t, (n, nf))[idx]
        return ends, inner, jac

    def _polish(self, poses: FloatArray) -> tuple[FloatArray, float, float, float] | None:
        """Minimise Σ√(sᵢ² + Δθᵢ²) (eq. 56 metric) over N constant-control segments, keeping the end on the goal
        and every margin positive at samples of each segment (SLSQP, from the lattice path); None if it fails."""
        from scipy.optimize import minimize

        margins = self.margins
        assert margins is not None
        pair = self._pair_controls(poses)
        cost = np.hypot(pair[:, 0], pair[:, 1])
        total = float(cost.sum())
        if total <= 1e-9:
            return None
        n_seg = max(4, self.spec.polish_segments)
        # merge the steps into n_seg groups of about equal cost (summing controls: a fair first guess)
        edges = np.searchsorted(np.cumsum(cost), np.linspace(0, total, n_seg + 1)[1:-1], side="right")
        groups = np.split(np.arange(len(pair)), edges)
        x0 = np.array([pair[g].sum(axis=0) if len(g) else np.zeros(2) for g in groups])
        start = poses[0]
        goal = np.array([self.goal[0], self.goal[1], poses[-1, 2]])
        frac = np.array([0.5, 1.0])
        eps = 1e-6
        floor = 1e-4
        fd = 1e-7

        def unpack(z: FloatArray) -> FloatArray:
            return z.reshape(2, -1).T

        def objective(z: FloatArray) -> tuple[float, FloatArray]:
            c = unpack(z)
            r = np.sqrt(c[:, 0] ** 2 + c[:, 1] ** 2 + eps * eps)
            return float(r.sum()), np.concatenate([c[:, 0] / r, c[:, 1] / r])

        def ends_eq(z: FloatArray) -> FloatArray:
            e, _, _ = self._integrate(start, unpack(z), frac[-1:])
            miss: FloatArray = e[-1] - goal
            return miss

        def ends_jac(z: FloatArray) -> FloatArray:
            _, _, jac = self._integrate(start, unpack(z), frac[-1:], jacobian=True)
            assert jac is not None
            end_jac: FloatArray = jac[-1, 0]
            return end_jac

        def margins_ineq(z: FloatArray) -> FloatArray:
            _, inner, _ = self._integrate(start, unpack(z), frac)
            return (margins(inner.reshape(-1, 3)) - floor).ravel()

        def margins_jac(z: FloatArray) -> FloatArray:
            _, inner, jac = self._integrate(start, unpack(z), frac, jacobian=True)
            assert jac is not None
            q = inner.reshape(-1, 3)
            m0 = margins(q)
            dm = np.stack([(margins(q + fd * np.eye(3)[c]) - m0) / fd for c in range(3)], axis=-1)  # (S, m, 3)
            dz: FloatArray = np.einsum("smc,scv->smv", dm, jac.reshape(-1, 3, jac.shape[-1])).reshape(-1, jac.shape[-1])
            return dz

        z0 = np.concatenate([x0[:, 0], x0[:, 1]])
        with np.errstate(all="ignore"):
            res = minimize(
                objective, z0, jac=True, method="SLSQP",
                constraints=[{"type": "eq", "fun": ends_eq, "jac": ends_jac},
                             {"type": "ineq", "fun": margins_ineq, "jac": margins_jac}],
                options={"maxiter": self.spec.polish_iterations, "ftol": 1e-10},
            )
        z = np.asarray(res.x, dtype=float)
        for _ in range(8):  # close the end exactly (least-norm Newton steps on the three end equations)
            err = ends_eq(z)
            if not np.isfinite(err).all() or np.abs(err).max() < 1e-10:
                break
            z = z - np.linalg.lstsq(ends_jac(z), err, rcond=None)[0]
        ctrl = unpack(z)
        if not np.isfinite(ctrl).all() or np.abs(ends_eq(z)).max() > 1e-8:
            return None
        # dense samples, checked with the predicate itself
        sp = self.spec
        n_sub = np.ceil(np.maximum(np.abs(ctrl[:, 0]) / sp.step_m, np.abs(ctrl[:, 1]) / sp.sample_step_rad))
        n_sub = np.maximum(1, n_sub).astype(np.int64)
        out = [start[None, :]]
        for i in range(len(ctrl)):
            _, inner, _ = self._integrate(out[-1][-1], ctrl[i : i + 1], np.arange(1, n_sub[i] + 1) / n_sub[i])
            out.append(inner[0])
        dense = np.vstack(out)
        dense[-1] = goal
        if not self._inside(dense).all():
            return None
        planar = float(np.abs(ctrl[:, 0]).sum())
        metric = float(np.hypot(ctrl[:, 0], ctrl[:, 1]).sum())
        rotation = float(np.abs(ctrl[:, 1]).sum())
        return dense, planar, metric, rotation

    # ------------------------------------------------------------------------------------------------------
    # the relaxed planar problem: rotation free, so only the set of headings in Q at each position matters

    def _edge_bisect(self, px: FloatArray, py: FloatArray, th_in: FloatArray, th_out: FloatArray) -> FloatArray:
        """The heading where Q ends between th_in (inside) and th_out (outside), at positions (px, py)."""
        a, b = th_in.copy(), th_out.copy()
        for _ in range(16):
            mid = (a + b) / 2
            ok = self._inside(np.stack([px, py, mid], axis=-1))
            a = np.where(ok, mid, a)
            b = np.where(ok, b, mid)
        return a

    def _edges_bisect(self, px: FloatArray, py: FloatArray, lo: tuple[FloatArray, FloatArray],
                      hi: tuple[FloatArray, FloatArray]) -> tuple[FloatArray, FloatArray]:  # fmt: skip
        """:meth:`_edge_bisect` of both edges of each window at once (``lo``, ``hi``: (th_in, th_out) each), in one
        predicate call per step instead of two; the same headings."""
        n = len(px)
        both = self._edge_bisect(np.concatenate([px, px]), np.concatenate([py, py]),
                                 np.concatenate([lo[0], hi[0]]), np.concatenate([lo[1], hi[1]]))  # fmt: skip
        return both[:n], both[n:]

    def _build_relaxed(self) -> None:
        """Windows of headings per position and a 2-D search with the gauge of their motion directions.

        With rotation free, a robot at p may move along ±f(θ) for every θ in the window W(p) = (θ_lo, θ_hi) of
        headings in Q (an interval for the predicates here). Chattering between the two edges of the window —
        forward along one, backward along the other, with cusps as close as one likes — realises any velocity
        in the convex hull of ±f(W(p)), at the cost of its gauge: for a unit direction u at angle δ from the
        axis f(c), c = (θ_lo + θ_hi)/2, and half-width w = (θ_hi − θ_lo)/2,
            F_p(u) = max(1, |sin δ| / sin w)        (w < π/2; F = 1 when w ≥ π/2).
        The planar length has no minimiser in general, only this infimum: the Finsler distance to the goal,
        computed here by Dijkstra over the lattice positions (edges: the lattice directions, cost |v|·F averaged
        over the two ends). Positions whose lattice headings in Q are not one interval are left out.
        """
        h = self.spec.resolution_m
        n = len(self.dirs)
        feas = self.feasible
        starts = feas & ~np.roll(feas, 1, axis=0)
        ends = feas & ~np.roll(feas, -1, axis=0)
        runs = starts.sum(axis=0)
        full = feas.all(axis=0)
        self.rx_multi = int((runs > 1).sum())
        half = np.full((self.nx, self.ny), np.nan)
        centre = np.full((self.nx, self.ny), np.nan)
        half[full] = np.pi / 2
        centre[full] = 0.0
        ii, jj = np.nonzero(runs == 1)
        if len(ii):
            ka = np.argmax(starts[:, ii, jj], axis=0)
            kb = np.argmax(ends[:, ii, jj], axis=0)
            px, py = self.x0 + ii * h, self.y0 + jj * h
            th_a, th_b = self.theta[ka], self.theta[kb]
            lo, hi = self._edges_bisect(px, py, (th_a, th_a + wrap_angle(self.theta[(ka - 1) % n] - th_a)),
                                        (th_b, th_b + wrap_angle(self.theta[(kb + 1) % n] - th_b)))  # fmt: skip
            width = np.mod(hi - lo, 2 * np.pi)
            half[ii, jj] = np.minimum(width / 2, np.pi / 2)
            centre[ii, jj] = lo + width / 2
        self.rx_half, self.rx_centre = half, centre
        usable = np.isfinite(half)
        ids = np.full((self.nx, self.ny), -1, dtype=np.int64)
        ids[usable] = np.arange(int(usable.sum()))
        self.rx_ids = ids
        ui, uj = np.nonzero(usable)
        rows, cols, wts = [], [], []
        for a, b in self.dirs:
            if a < 0 or (a == 0 and b < 0):
                continue  # undirected: one of ±v
            ti, tj = ui + a, uj + b
            keep = (ti >= 0) & (ti < self.nx) & (tj >= 0) & (tj < self.ny)
            si, sj, ti, tj = ui[keep], uj[keep], ti[keep], tj[keep]
            keep = usable[ti, tj]
            si, sj, ti, tj = si[keep], sj[keep], ti[keep], tj[keep]
            if len(si) == 0:
                continue
            u = np.array([a, b], dtype=float) / math.hypot(a, b)
            # the midpoint must have a heading in Q: try the mean of the two windows' centres
            cm = centre[si, sj] + wrap_angle(centre[ti, tj] - centre[si, sj]) / 2
            mid = np.stack([self.x0 + (si + a / 2) * h, self.y0 + (sj + b / 2) * h, cm], axis=-1)
            ok = self._inside(mid)
            si, sj, ti, tj = si[ok], sj[ok], ti[ok], tj[ok]
            g = (self._gauge(centre[si, sj], half[si, sj], u) + self._gauge(centre[ti, tj], half[ti, tj], u)) / 2
            rows.append(ids[si, sj])
            cols.append(ids[ti, tj])
            wts.append(math.hypot(a, b) * h * g)
        m = int(usable.sum())
        if rows:
            graph = coo_matrix(
                (np.maximum(np.concatenate(wts), _TINY), (np.concatenate(rows), np.concatenate(cols))), shape=(m, m)
            ).tocsr()
        else:
            graph = coo_matrix((m, m)).tocsr()
        self.rx_ij = (ui, uj)
        gid = int(ids[self.goal_ij])
        self.rx_goal = gid
        if gid < 0:
            self.rx_dist = np.full(m, np.inf)
            self.rx_pred = np.full(m, -9999, dtype=np.int64)
            return
        dist, pred = dijkstra(graph, directed=False, indices=gid, return_predecessors=True)
        self.rx_dist = np.asarray(dist, dtype=float)
        self.rx_pred = np.asarray(pred, dtype=np.int64)

    @staticmethod
    def _gauge(centre: FloatArray, half: FloatArray, u: FloatArray) -> FloatArray:
        """F_p(u) of :meth:`_build_relaxed` for unit direction(s) u, windows (centre, half-width)."""
        axis = _forward(centre)
        u = np.broadcast_to(np.asarray(u, dtype=float), axis.shape)
        sin_d = np.abs(axis[..., 0] * u[..., 1] - axis[..., 1] * u[..., 0])
        return np.maximum(1.0, sin_d / np.maximum(np.sin(half), 1e-12))

    def _window_at(self, pose: FloatArray) -> tuple[float, float]:
        """(centre, half-width) of the headings in Q at the position of ``pose`` (which is in Q)."""
        c, w = self._windows_from(np.asarray(pose[None, :2], dtype=float), np.array([float(pose[2])]), 315)
        return float(c[0]), float(w[0])

    def _windows_from(self, p: FloatArray, seed: FloatArray, n_steps: int) -> tuple[FloatArray, FloatArray]:
        """Windows (centre, half-width) of the headings in Q at positions p (P, 2), each searched outwards from
        a heading in Q there (``seed``) in steps of 0.02 rad, at most ``n_steps`` each way, and bisected at its
        edges; (0, π/2) where one way never leaves Q."""
        steps = np.arange(1, n_steps + 1) * 0.02
        edges = []
        for sgn in (-1.0, 1.0):
            # the first step out of Q, in chunks of 16 steps (most windows end in the first chunk)
            edge = np.full(len(p), -1, dtype=np.int64)
            for k0 in range(0, n_steps, 16):
                todo = np.flatnonzero(edge < 0)
                if len(todo) == 0:
                    break
                chunk = steps[k0 : k0 + 16]
                th = seed[todo, None] + sgn * chunk[None, :]
                poses = np.column_stack([np.repeat(p[todo], len(chunk), axis=0), th.ravel()])
                bad = ~self._inside(poses).reshape(len(todo), len(chunk))
                hit = bad.any(axis=1)
                edge[todo[hit]] = k0 + np.argmax(bad[hit], axis=1)
            edges.append(edge)
        full = (edges[0] < 0) | (edges[1] < 0)
        centre, half = np.zeros(len(p)), np.full(len(p), np.pi / 2)
        part = ~full
        if part.any():
            lo, hi = self._edges_bisect(p[part, 0], p[part, 1], *(
                (seed[part] + sgn * np.where(k > 0, steps[np.maximum(k - 1, 0)], 0.0), seed[part] + sgn * steps[k])
                for sgn, k in ((-1.0, edges[0][part]), (1.0, edges[1][part]))
            ))  # fmt: skip
            centre[part] = (lo + hi) / 2
            half[part] = np.minimum((hi - lo) / 2, np.pi / 2)
        return centre, half

    def _relaxed_value(self, start: FloatArray) -> float:
        """The relaxed (infimum) planar length from ``start``: its window's gauge to a nearby position + distance."""
        return self._relaxed_entry(start)[0]

    def _relaxed_entry(self, start: FloatArray) -> tuple[float, int]:
        """(:meth:`_relaxed_value`, the relaxed position id the start joins; -1 if none)."""
        h = self.spec.resolution_m
        r = self.spec.connect_radius_cells
        c0, w0 = self._window_at(start)
        ci, cj = (start[0] - self.x0) / h, (start[1] - self.y0) / h
        di = np.arange(-r - 1, r + 2)
        gi, gj = np.meshgrid(np.rint(ci).astype(int) + di, np.rint(cj).astype(int) + di, indexing="ij")
        gi, gj = gi.ravel(), gj.ravel()
        keep = (gi >= 0) & (gi < self.nx) & (gj >= 0) & (gj < self.ny)
        gi, gj = gi[keep], gj[keep]
        ids = self.rx_ids[gi, gj]
        keep = ids >= 0
        gi, gj, ids = gi[keep], gj[keep], ids[keep]
        if len(ids) == 0:
            return math.inf, -1
        v = np.column_stack([self.x0 + gi * h - start[0], self.y0 + gj * h - start[1]])
        dist = np.hypot(v[:, 0], v[:, 1])
        u = v / np.maximum(dist, 1e-15)[:, None]
        g = (self._gauge(np.full(len(ids), c0), np.full(len(ids), w0), u)
             + self._gauge(self.rx_centre[gi, gj], self.rx_half[gi, gj], u)) / 2
        total = dist * g + self.rx_dist[ids]
        best = int(np.argmin(total))
        return float(total[best]), int(ids[best]) if math.isfinite(float(total[best])) else -1

    def _relaxed_chain(self, start: FloatArray) -> FloatArray | None:
        """Positions (M, 2) of the relaxed geodesic: the start's, the lattice positions of the 2-D Dijkstra's
        chain from the start's entry to the goal, the goal's; None when the start joins no position."""
        _, node = self._relaxed_entry(start)
        if node < 0:
            return None
        h = self.spec.resolution_m
        ui, uj = self.rx_ij
        pts = [start[:2].copy()]
        guard = 0
        while node != self.rx_goal:
            pts.append(np.array([self.x0 + ui[node] * h, self.y0 + uj[node] * h]))
            node = int(self.rx_pred[node])
            guard += 1
            if node < 0 or guard > len(self.rx_pred):
                return None
        pts.append(self.goal[:2].copy())
        chain = np.asarray(pts, dtype=np.float64)
        keep = np.concatenate([[True], np.hypot(*np.diff(chain, axis=0).T) > 1e-12])
        out: FloatArray = chain[keep]
        return out

    def _windows_near(self, points: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Windows (centre, half-width) of the headings in Q at positions (P, 2), searched outwards from the
        nearest lattice position's window centre in steps of 0.02 rad and bisected; NaN where that heading is
        not in Q (:meth:`_windows_from`)."""
        h = self.spec.resolution_m
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        n = len(p)
        centre, half = np.full(n, np.nan), np.full(n, np.nan)
        i = np.clip(np.rint((p[:, 0] - self.x0) / h).astype(np.int64), 0, self.nx - 1)
        j = np.clip(np.rint((p[:, 1] - self.y0) / h).astype(np.int64), 0, self.ny - 1)
        seed = self.rx_centre[i, j]
        ok = np.isfinite(seed)
        ok[ok] = self._inside(np.column_stack([p[ok], seed[ok]]))
        idx = np.flatnonzero(ok)
        if len(idx):
            centre[idx], half[idx] = self._windows_from(p[idx], seed[idx], 157)  # up to π each way
        return centre, half

    def zigzag(self, start: ArrayLike, leg_m: float = 0.25) -> tuple[FloatArray, float] | None:
        """The relaxed geodesic realised by zigzags (:mod:`control.zigzag`): poses (N, 3) and planar length, or
        None when it is not visible everywhere (or the start joins no relaxed position)."""
        s: FloatArray = np.asarray(start, dtype=np.float64).reshape(3)
        chain = self._relaxed_chain(s)
        if chain is None:
            return None
        return zigzag_path(s, self.goal, chain, self._windows_near, self._inside, leg_m=leg_m,
                           step_m=self.spec.step_m, step_rad=self.spec.sample_step_rad)  # fmt: skip

    def planar_infimum(self, start: ArrayLike) -> float:
        """Infimum of the planar length (m) of visible paths from ``start`` (rotation free; see _build_relaxed)."""
        return self.length(start).planar_infimum_m

    # ------------------------------------------------------------------------------------------------------

    def summary(self) -> dict[str, float | int | str]:
        """Size of the lattice (for logs and the command line)."""
        return {
            "objective": self.spec.objective,
            "resolution_m": self.spec.resolution_m,
            "heading_radius": self.spec.heading_radius,
            "headings": len(self.dirs),
            "arcs": self.spec.use_arcs,
            "nodes": int(self.n_nodes),
            "edges": int(self.n_edges),
            "reachable_nodes": int(np.isfinite(self.dist[: self.n_nodes]).sum()),
            "relaxed_positions": len(self.rx_dist),
            "positions_not_interval": self.rx_multi,
        }
