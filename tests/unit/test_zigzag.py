"""The zigzag realisation of the relaxed geodesic (control.zigzag) and its use by the shortest-path field."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control.camera_map import wrap_angle
from control.errors import ControlError
from control.shortest_path import LatticeSpec, ShortestPathField
from control.zigzag import Drive, decompose, forward, pieces_of, sample
from runtime.config import load_config
from runtime.processes.supervisor import plan_for


def _displacement(drives: list[Drive]) -> np.ndarray:
    return np.sum([np.array(forward(d.heading)) * d.length_m for d in drives], axis=0)


@pytest.mark.parametrize("angle", [0.0, 0.2, -0.25, 0.6, 1.2, math.pi / 2, 2.0, math.pi - 0.1, -1.4])
def test_decompose_reaches_the_displacement_at_the_gauge_length_with_headings_in_the_window(angle: float) -> None:
    centre, half = 0.3, 0.25
    u = np.array(forward(centre + angle))  # a unit direction `angle` from the window's axis
    drives = decompose((float(u[0]), float(u[1])), centre, half)
    assert np.allclose(_displacement(drives), u, atol=1e-12)
    for d in drives:
        assert abs(float(wrap_angle(d.heading - centre))) <= half + 1e-12
    gauge = max(1.0, abs(math.sin(angle)) / math.sin(half))  # F_p(u) of docs/shortest_path.md
    assert sum(abs(d.length_m) for d in drives) == pytest.approx(gauge, rel=1e-9)
    assert len(drives) == (1 if abs(math.sin(angle)) <= math.sin(half) + 1e-12 else 2)


def test_pieces_cut_a_chain_into_legs_no_longer_than_asked() -> None:
    chain = np.array([[0.0, 0.0], [0.35, 0.0], [0.35, 0.05]])
    pieces = pieces_of(chain, 0.1)
    assert len(pieces) == 4 + 1
    assert all(np.hypot(*(b - a)) <= 0.1 + 1e-12 for a, b in pieces)
    assert np.allclose(pieces[0][0], chain[0]) and np.allclose(pieces[-1][1], chain[-1])


def test_sample_rotates_the_short_way_and_ends_on_the_goal_heading() -> None:
    poses = sample((0.0, 0.0, 0.0), 0.2, [Drive(0.1, 0.05), Drive(-0.1, -0.05)], 0.01, 0.02)
    assert np.allclose(poses[0], [0.0, 0.0, 0.0])
    assert poses[-1, 2] == pytest.approx(0.2)
    assert np.abs(np.diff(poses[:, 2])).max() <= 0.02 + 1e-12
    assert np.hypot(*np.diff(poses[:, :2], axis=0).T).max() <= 0.01 + 1e-12
    assert np.abs(poses[:, 2]).max() <= 0.2 + 1e-12  # never turned the long way round


@pytest.fixture(scope="module")
def field() -> ShortestPathField:
    """The supervisor's planner field (Q shrunk by ``plan_margin_rad``, 4 cm lattice), zigzag off."""
    cfg = load_config(None, ("supervisor.plan_zigzag_leg_m=0",))  # (the default plans the zigzag, legs 0.3 m)
    paths = plan_for(cfg, pose=tuple(float(v) for v in cfg.supervisor.goal)).paths
    assert paths is not None
    return paths


@pytest.mark.parametrize("start", [(-1.022, -1.189, -0.618), (0.634, -1.115, 0.409), (-0.474, -1.707, -0.138)])
def test_the_zigzag_is_visible_ends_on_the_goal_and_lies_between_the_infimum_and_the_lattice_path(
    field: ShortestPathField, start: tuple[float, float, float]
) -> None:
    zz = field.zigzag(start, 0.15)
    assert zz is not None
    poses, planar = zz
    assert field.inside(poses).all()
    assert np.allclose(poses[0], start) and np.allclose(poses[-1, :2], field.goal[:2], atol=1e-9)
    assert float(wrap_angle(poses[-1, 2] - field.goal[2])) == pytest.approx(0.0, abs=1e-9)
    d = np.diff(poses, axis=0)
    moving = np.hypot(d[:, 0], d[:, 1]) > 1e-12
    assert np.abs(d[moving, 2]).max() < 1e-12  # drives are straight; headings change only in place
    assert planar == pytest.approx(float(np.hypot(d[:, 0], d[:, 1]).sum()), rel=1e-9)
    length = field.length(start)
    # lateral starts: the lattice path is 20-30 % above the infimum, the zigzag well under half of that
    assert length.planar_infimum_m - 1e-9 <= planar < length.planar_infimum_m + 0.5 * (
        length.lattice_planar_m - length.planar_infimum_m
    )


def test_the_supervisors_planner_uses_the_zigzag_when_configured_and_shorter(field: ShortestPathField) -> None:
    start = (-1.022, -1.189, -0.618)
    cfg = load_config(None, ("supervisor.plan_zigzag_leg_m=0.15",))
    paths = plan_for(cfg, pose=tuple(float(v) for v in cfg.supervisor.goal)).paths
    assert paths is not None and paths.spec.zigzag_leg_m == 0.15
    plain, with_zz = field.length(start), paths.length(start)
    assert with_zz.planar_m < plain.planar_m
    assert with_zz.planar_infimum_m == pytest.approx(plain.planar_infimum_m)
    assert paths.inside(paths.path(start)).all()
    with pytest.raises(ControlError, match="zigzag_leg_m"):
        LatticeSpec(zigzag_leg_m=-1.0)


def test_a_start_that_joins_no_relaxed_position_gets_no_zigzag(field: ShortestPathField) -> None:
    assert field.zigzag((40.0, -40.0, 0.0)) is None


def test_a_limited_shortcut_span_gives_the_same_path_here_and_a_bad_span_is_refused(field: ShortestPathField) -> None:
    assert field.spec.refine_span == 12  # the supervisor's planner
    full = ShortestPathField(field.goal, field.inside, field.bounds, LatticeSpec(resolution_m=0.04))
    for start in ((-1.022, -1.189, -0.618), (0.634, -1.115, 0.409)):
        assert field.length(start).planar_m == pytest.approx(full.length(start).planar_m, rel=1e-9)
    with pytest.raises(ControlError, match="refine_span"):
        LatticeSpec(refine_span=-2)
