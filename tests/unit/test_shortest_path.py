"""The shortest visible path (control/shortest_path.py): lattice search, relaxed infimum, polish, command line.

Fast tests use coarse lattices (Δ = 5 cm, K = 5); the refinement study is marked slow.
"""

from __future__ import annotations

import gc
import json
import math
import weakref

import numpy as np
import pytest

from control.camera_map import LINEAR_LANDMARK, bearing_parts, wrap_angle
from control.errors import ControlError
from control.navigation import ThreeBeaconNavigation
from control.shortest_path import (
    LatticeSpec,
    NoPathError,
    PointLandmarkVisibility,
    ShortestPathField,
    lattice_directions,
)
from runtime.cli import main

GOAL = np.array([0.0, -1.6, 0.0])  # [supervisor] goal
FOV = math.atan(320.5 / 520.0) - 0.05  # [camera] half field of view minus [supervisor] fov_margin_rad
COARSE = LatticeSpec(resolution_m=0.05, heading_radius=5)


def _nav() -> ThreeBeaconNavigation:
    return ThreeBeaconNavigation.from_goal_pose(LINEAR_LANDMARK, GOAL, fov_half_rad=FOV, d_max_m=4.0, kappa=1000.0)


@pytest.fixture(scope="module")
def nav() -> ThreeBeaconNavigation:
    return _nav()


@pytest.fixture(scope="module")
def field(nav: ThreeBeaconNavigation) -> ShortestPathField:
    return ShortestPathField.for_navigation(nav, COARSE)


def _random_starts(nav: ThreeBeaconNavigation, n: int, seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q = np.column_stack([rng.uniform(-1.8, 1.8, 4000), rng.uniform(-3.8, -0.9, 4000), rng.uniform(-1.0, 1.0, 4000)])
    return q[nav.inside(q)][:n]


def _planar(poses: np.ndarray) -> float:
    return float(np.hypot(*np.diff(poses[:, :2], axis=0).T).sum())


def _metric(poses: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(poses, axis=0), axis=1).sum())


def _polar_pose(r: float, eta: float) -> np.ndarray:
    """Pose at polar (r, η) about the origin, facing the origin (the landmark at bearing π/2)."""
    return np.array([r * math.cos(eta), r * math.sin(eta), math.atan2(math.cos(eta), -math.sin(eta))])


def test_lattice_directions_are_primitive_and_sorted() -> None:
    d = lattice_directions(5)
    assert len(d) == 48 and len({tuple(v) for v in d}) == 48
    assert all(math.gcd(abs(int(a)), abs(int(b))) == 1 and a * a + b * b <= 25 for a, b in d)
    th = np.arctan2(-d[:, 0], d[:, 1])
    assert np.all(np.diff(th) > 0)
    assert [0, 1] in d.tolist()  # θ = 0, the goal's heading, is a lattice heading


@pytest.mark.parametrize("y0", [-2.5, -3.2, -1.2])
def test_straight_in_front_or_behind_has_ratio_one(field: ShortestPathField, y0: float) -> None:
    """From a start on the goal's axis with the goal's heading the straight drive is visible, so it is shortest."""
    L = field.length([0.0, y0, 0.0])
    assert L.straight_m == pytest.approx(abs(y0 - GOAL[1]))
    assert 1.0 - 1e-9 <= L.ratio <= 1.02
    assert 1.0 - 1e-9 <= L.metric_ratio <= 1.02
    assert L.planar_infimum_m == pytest.approx(L.straight_m, rel=0.02)


def test_never_below_the_straight_distance_and_inside_q(field: ShortestPathField, nav: ThreeBeaconNavigation) -> None:
    starts = _random_starts(nav, 12)
    assert len(starts) == 12
    for s in starts:
        try:
            sol = field.solve(s)
        except NoPathError as e:  # a start too close to ∂Q for this coarse lattice may not join it
            assert "lattice" in e.reason
            continue
        L, P = sol.length, sol.poses
        assert L.planar_m >= L.straight_m - 1e-9
        assert L.metric >= L.straight_metric - 1e-9
        assert L.straight_m - 1e-9 <= L.planar_infimum_m <= L.planar_m + 1e-12
        assert L.planar_m <= L.lattice_planar_m + 1e-9  # refinement never lengthens (planar objective)
        assert nav.inside(P).all(), f"path from {s} leaves Q"
        np.testing.assert_allclose(P[0], s, atol=1e-12)
        np.testing.assert_allclose(P[-1, :2], GOAL[:2], atol=1e-9)
        assert abs(wrap_angle(P[-1, 2] - GOAL[2])) < 1e-9
        # the reported lengths are those of the returned poses (dense samples of exact primitives)
        assert _planar(P) == pytest.approx(L.planar_m, rel=1e-3, abs=1e-6)
        assert _metric(P) <= L.metric + 1e-6


def test_lateral_start_needs_cusps(field: ShortestPathField, nav: ThreeBeaconNavigation) -> None:
    """A start beside the goal: the beacons bound the heading, so the path reverses (cusps) and is much longer."""
    s = np.array([0.4, -2.4, 0.15])
    sol = field.solve(s)
    P = sol.poses
    d = np.diff(P[:, :2], axis=0)
    f = np.column_stack([-np.sin(P[:-1, 2]), np.cos(P[:-1, 2])])
    along = np.sum(d * f, axis=1)
    signs = np.sign(along[np.abs(along) > 1e-9])
    assert np.count_nonzero(np.diff(signs)) >= 1  # at least one change forward ↔ backward
    assert sol.length.ratio > 1.3
    assert nav.inside(P).all()


def test_start_outside_q_is_refused_with_the_reason(field: ShortestPathField) -> None:
    with pytest.raises(NoPathError, match="outside the visibility set Q"):
        field.length([0.5, -1.6, 0.0])  # beacon 1 is out of view
    with pytest.raises(NoPathError, match="outside"):
        field.path([0.0, -1.6, math.pi])  # facing away
    with pytest.raises(ControlError):
        ShortestPathField.for_navigation(_nav(), COARSE, goal=[0.0, -1.6, 1.0])  # goal outside Q


def test_point_landmark_straight_line_when_visible() -> None:
    """Closed form 1: a drive straight at the landmark keeps it at bearing π/2, so the path is the segment."""
    vis = PointLandmarkVisibility(0.5, d_min_m=0.3, d_max_m=4.0)
    goal = _polar_pose(0.8, -math.pi / 2)
    f = ShortestPathField(goal, vis, (-0.6, 0.6, -2.6, -0.5), COARSE)
    L = f.length(_polar_pose(2.3, -math.pi / 2))
    assert L.planar_m == pytest.approx(1.5, rel=1e-9)
    assert L.metric == pytest.approx(1.5, rel=1e-9)


def test_point_landmark_lateral_move_at_the_distance_limit() -> None:
    """Closed form 2: start and goal at the same distance r₀ just outside d_min, seen at angle Δη apart.

    Any visible path moves at an angle δ with |sin δ| ≤ sin h from the line of sight, so its length element
    obeys ds ≥ r|dη| / sin h, and r ≥ d_min: every visible path is at least d_min·Δη / sin h long. Chattering
    (forward with the landmark at one edge of the field of view, backward with it at the other, cusps as close
    as one likes) along r = r₀ comes within r₀·Δη / sin h — so the infimum lies between the two, and no path
    with finitely many cusps reaches it: the planar problem has no minimiser, only an infimum.
    """
    h, d_min, r0, deta = 0.5, 1.0, 1.02, 0.6
    vis = PointLandmarkVisibility(h, d_min_m=d_min, d_max_m=2.0)
    goal = _polar_pose(r0, -math.pi / 2)
    start = _polar_pose(r0, -math.pi / 2 - deta)
    f = ShortestPathField(goal, vis, (-1.4, 0.3, -1.6, -0.3), LatticeSpec(resolution_m=0.02, heading_radius=5))
    sol = f.solve(start)
    L = sol.length
    lower, upper = d_min * deta / math.sin(h), r0 * deta / math.sin(h)
    assert lower * 0.995 <= L.planar_infimum_m <= upper * 1.02
    assert L.planar_m >= lower  # no visible path beats the bound …
    assert L.planar_m > L.straight_m * 1.5  # … which is far above the chord (not visible)
    assert vis(sol.poses).all()


def test_point_landmark_spiral_is_beaten_and_contains_a_spiral_segment() -> None:
    """The log-spiral through start and goal (landmark held at the FOV edge: dr = −cos h ds, r dη = sin h ds,
    so its length is (r₁ − r₂)/cos h and η₂ − η₁ = tan h·ln(r₁/r₂)) is visible but not shortest once the robot
    may reverse: the infimum lies clearly below it (and a finer lattice, in the slow test, finds a visible path
    below it). The path found contains a stretch along the edge of the field of view — a spiral segment, the
    structure of Bhattacharya, Murrieta-Cid & Hutchinson (2007) and Salaris et al. (2010).
    """
    h, r1, r2 = 0.7, 2.4, 0.4
    vis = PointLandmarkVisibility(h, d_min_m=0.1, d_max_m=4.0)
    goal = _polar_pose(r2, -math.pi / 2)
    start = _polar_pose(r1, -math.pi / 2 - math.tan(h) * math.log(r1 / r2))
    spiral = (r1 - r2) / math.cos(h)
    f = ShortestPathField(goal, vis, (-2.6, 1.0, -2.6, 0.6), LatticeSpec(resolution_m=0.04, heading_radius=5))
    sol = f.solve(start)
    L = sol.length
    assert L.straight_m < L.planar_infimum_m < 0.985 * spiral
    assert L.planar_m <= 1.01 * spiral
    P = sol.poses
    assert vis(P).all()
    z = bearing_parts(P[:, 0], P[:, 1], P[:, 2], 0.0, 0.0)
    at_edge = np.abs(wrap_angle(z - np.pi / 2)) > h - 0.15  # lattice chords of the spiral dip ≤ 0.1 rad inside
    seg = np.hypot(*np.diff(P[:, :2], axis=0).T)
    assert seg[at_edge[1:] & at_edge[:-1]].sum() > 0.15 * L.planar_m


def test_polish_integrator_jacobian_matches_differences() -> None:
    rng = np.random.default_rng(0)
    ctrl = rng.normal(size=(5, 2)) * 0.5
    start = np.array([0.1, 0.2, 0.3])
    frac = np.array([0.3, 1.0])
    _, inner, jac = ShortestPathField._integrate(start, ctrl, frac, jacobian=True)
    assert jac is not None
    z = np.concatenate([ctrl[:, 0], ctrl[:, 1]])
    for v in range(10):
        dz = z.copy()
        dz[v] += 1e-7
        _, moved, _ = ShortestPathField._integrate(start, dz.reshape(2, -1).T, frac)
        np.testing.assert_allclose((moved - inner) / 1e-7, jac[..., v], atol=1e-5)


def test_metric_objective_polish_shortens_and_stays_in_q(nav: ThreeBeaconNavigation) -> None:
    spec = LatticeSpec(resolution_m=0.05, heading_radius=5, objective="metric", polish_segments=20,
                       polish_iterations=120)
    f = ShortestPathField.for_navigation(nav, spec)
    sol = f.solve([0.8, -3.0, 0.2])
    L = sol.length
    assert L.metric < L.lattice_metric * 0.95  # the local optimisation pays off
    assert L.metric >= L.straight_metric
    assert nav.inside(sol.poses).all()
    assert _metric(sol.poses) == pytest.approx(L.metric, rel=2e-3)
    np.testing.assert_allclose(sol.poses[-1, :2], GOAL[:2], atol=1e-8)


def test_command_line_prints_json(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "path.json"
    rc = main(["optimal-path", "0.0", "-2.5", "0.0", "--resolution", "0.05", "--heading-radius", "5",
               "--path-out", str(out)])
    assert rc == 0
    row = json.loads(capsys.readouterr().out)
    assert row["goal"] == [0.0, -1.6, 0.0]
    assert row["straight_distance_m"] == pytest.approx(0.9)
    assert row["ratio"] == pytest.approx(1.0, abs=0.02)
    poses = np.array(json.loads(out.read_text())["poses"])
    assert len(poses) == row["poses"] and _nav().inside(poses).all()
    rc = main(["optimal-path", "0.5", "-1.6", "0.0", "--resolution", "0.05", "--heading-radius", "5"])
    assert rc == 1
    assert "outside" in json.loads(capsys.readouterr().out)["error"]


STUDY_STARTS = ([0.4, -2.4, 0.15], [-1.0, -2.0, -0.3], [1.2, -1.5, 0.6], [0.8, -3.0, 0.2])


@pytest.mark.slow
def test_refinement_changes_the_planar_infimum_by_less_than_two_percent(nav: ThreeBeaconNavigation) -> None:
    """Δ and the heading gap both halved (Δ 4 → 2 cm, K 6 → 12): the reference moves by < 2 %."""
    coarse = ShortestPathField.for_navigation(nav, LatticeSpec(resolution_m=0.04, heading_radius=6))
    fine = ShortestPathField.for_navigation(nav, LatticeSpec(resolution_m=0.02, heading_radius=12))
    for s in STUDY_STARTS:
        a, b = coarse.length(s), fine.length(s)
        assert abs(a.planar_infimum_m - b.planar_infimum_m) < 0.02 * b.planar_infimum_m, s
        assert b.planar_m <= a.planar_m * 1.02, s  # the explicit path gets shorter (or no longer) with refinement


@pytest.mark.slow
def test_point_landmark_spiral_beaten_by_a_visible_path() -> None:
    h, r1, r2 = 0.7, 2.4, 0.4
    vis = PointLandmarkVisibility(h, d_min_m=0.1, d_max_m=4.0)
    goal = _polar_pose(r2, -math.pi / 2)
    start = _polar_pose(r1, -math.pi / 2 - math.tan(h) * math.log(r1 / r2))
    f = ShortestPathField(goal, vis, (-2.6, 1.0, -2.6, 0.6), LatticeSpec(resolution_m=0.02, heading_radius=8))
    sol = f.solve(start)
    assert vis(sol.poses).all()
    assert sol.length.planar_m < 0.99 * (r1 - r2) / math.cos(h)


def test_a_dropped_field_is_freed_at_once_not_by_the_cyclic_collector(nav: ThreeBeaconNavigation) -> None:
    """A field holds tens of MiB; the supervisor keeps a few (control.goal) and drops the rest. Freed only by
    reference counting, never waiting for the cyclic collector (a per-instance lru_cache was a cycle: the
    deployed supervisor grew by a plan a goal, docs/results/soak)."""
    f = ShortestPathField.for_navigation(nav, LatticeSpec(resolution_m=0.1, heading_radius=3))
    start = np.array([0.0, -2.4, 0.0])  # straight in front of the goal
    assert np.array_equal(f.path(start), f.solve(start).poses)  # a solved path is kept ...
    ref = weakref.ref(f)
    gc.disable()
    try:
        del f
        assert ref() is None  # ... and go with the field
    finally:
        gc.enable()
