"""The rendered camera: geometry against the camera model and camera map, occlusion, determinism, photometry."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from control.camera_map import LINEAR_LANDMARK, camera_map
from sim_backend.camera_model import CameraModel
from sim_backend.render import (
    BEACON_GREEN,
    BEACON_RED,
    Cylinder,
    Disturbance,
    Renderer,
    Scene,
    _chroma,
    _near_color,
    board_views,
    render_checkerboard,
)
from vision.camera_calibration import find_board_corners

QUIET = Disturbance(noise_sigma=0.0, blur_sigma_px=0.0)


def facing_origin(x: float, y: float) -> tuple[float, float, float]:
    """Pose at (x, y) whose heading (−sin θ, cos θ) points at the middle beacon."""
    return (x, y, math.atan2(x, -y))


def test_frame_format_and_truth(renderer: Renderer) -> None:
    q = (0.3, -2.0, 0.1)
    f = renderer.render(q)
    assert f.image.shape == (480, 640, 3) and f.image.dtype == np.uint8
    assert f.labels.shape == (480, 640)
    np.testing.assert_allclose(f.zeta_true, camera_map(q, LINEAR_LANDMARK))
    assert (f.areas_px > 500).all()
    # beacons appear 1, 2, 3 from left to right (docs/paper-corrections.md)
    assert f.centroids_px[0, 0] < f.centroids_px[1, 0] < f.centroids_px[2, 0]


def test_deterministic_for_a_seed(renderer: Renderer) -> None:
    d = Disturbance(roll_rad=0.05, pitch_rad=-0.03, light_gain=0.8, light_field=0.2)
    a = renderer.render((0.2, -1.5, 0.05), d, seed=3).image
    b = renderer.render((0.2, -1.5, 0.05), d, seed=3).image
    c = renderer.render((0.2, -1.5, 0.05), d, seed=4).image
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    other = Renderer(scene=Scene(seed=1)).render((0.2, -1.5, 0.05), d, seed=3).image
    assert not np.array_equal(a, other)  # textures follow the scene seed


def test_centroids_on_the_projected_axis_for_a_level_camera(renderer: Renderer) -> None:
    cam = renderer.camera
    for q in [(0.0, -2.0, 0.0), facing_origin(1.0, -3.0), facing_origin(-0.8, -1.5)]:
        f = renderer.render(q, QUIET)
        b = LINEAR_LANDMARK.beacons
        mids = np.column_stack([b, np.full(3, 0.25)])
        px, _ = cam.project_world(mids, q)
        np.testing.assert_allclose(f.axis_px, px)
        # the silhouette's centroid sits on the axis's image to within a pixel (perspective of the width)
        np.testing.assert_allclose(f.centroids_px, px, atol=1.0)
        # and its bearing through the lens model matches the camera map
        xn = cam.undistort_pixels(f.centroids_px)
        np.testing.assert_allclose(np.pi / 2 - np.arctan(xn[:, 0]), f.zeta_true, atol=math.radians(0.12))


def test_projection_matches_opencv(renderer: Renderer) -> None:
    cam = renderer.camera
    q = (0.4, -1.7, 0.2)
    pts = np.array([[0.0, 0.0, 0.1], [0.5, 0.3, 0.4], [-0.6, 0.5, 0.0]])
    px, depth = cam.project_world(pts, q, roll_rad=0.05, pitch_rad=-0.04)
    r_wc = cam.rotation_world_from_camera(q[2], 0.05, -0.04)
    rvec, _ = cv2.Rodrigues(r_wc.T)
    tvec = -r_wc.T @ cam.camera_position_world(q)
    ref, _ = cv2.projectPoints(pts, rvec, tvec, cam.camera_matrix, cam.dist_array)
    np.testing.assert_allclose(px, ref.reshape(-1, 2), atol=1e-6)
    assert (depth > 0).all()
    # the iterative inverse of the lens model
    np.testing.assert_allclose(cam.distort_normalised(cam.undistort_pixels(px)) * 520 + [319.5, 239.5],
                               px, atol=1e-6)


def test_camera_frame_conventions() -> None:
    cam = CameraModel(dist_coeffs=(0.0, 0.0, 0.0, 0.0, 0.0))
    q = (0.0, 0.0, 0.0)
    # straight ahead (body +y) → principal point; right (body +x) → larger u; up → smaller v
    px, _ = cam.project_world([[0, 2, 0.25], [0.5, 2, 0.25], [0, 2, 0.75]], q)
    assert np.allclose(px[0], [319.5, 239.5])
    assert px[1, 0] > 319.5 and math.isclose(px[1, 1], 239.5)
    assert px[2, 1] < 239.5
    # positive pitch tilts the optical axis up: the horizon point moves down in the image
    ((_, v),), _ = cam.project_world([[0, 10, 0.25]], q, pitch_rad=0.1)
    assert v > 239.5
    # positive roll: the camera's x axis dips, so a point to the right on the horizon appears higher
    ((_, v),), _ = cam.project_world([[1, 3, 0.25]], q, roll_rad=0.1)
    assert v < 239.5


def test_mutual_occlusion_painter_order(renderer: Renderer) -> None:
    # looking along the beacon line from its left end: b1 hides b2 and b3 entirely
    f = renderer.render((-3.0, 0.0, -math.pi / 2), QUIET)
    assert f.areas_px[0] > 500
    assert f.areas_px[1] == 0 and f.areas_px[2] == 0
    # and from the right end, b3 hides the others
    f = renderer.render((3.0, 0.0, math.pi / 2), QUIET)
    assert f.areas_px[2] > 500 and f.areas_px[0] == 0 and f.areas_px[1] == 0


def test_objects_occlude_beacons() -> None:
    r = Renderer(scene=Scene(objects=(Cylinder(0.0, -1.0, 0.1, 0.8, (120, 120, 120)),)))
    f = r.render((0.0, -2.0, 0.0), QUIET)
    assert f.areas_px[1] == 0 and f.areas_px[0] > 0 and f.areas_px[2] > 0
    # behind the landmark the same object does not hide anything
    r2 = Renderer(scene=Scene(objects=(Cylinder(0.0, 1.0, 0.1, 0.8, (120, 120, 120)),)))
    assert (r2.render((0.0, -2.0, 0.0), QUIET).areas_px > 0).all()


def test_beacon_outside_the_view(renderer: Renderer) -> None:
    f = renderer.render((0.0, -1.5, -0.5), QUIET)  # turned right: b1 leaves on the left
    assert f.areas_px[0] == 0 and f.areas_px[1] > 0
    assert math.isnan(f.centroids_px[0, 0])


def test_lighting_scales_brightness(renderer: Renderer) -> None:
    q = (0.0, -2.0, 0.0)
    shade = renderer.render(q, Disturbance(light_gain=0.5, noise_sigma=0.0)).image.mean()
    base = renderer.render(q, Disturbance(light_gain=1.0, noise_sigma=0.0)).image.mean()
    sun = renderer.render(q, Disturbance(light_gain=1.3, noise_sigma=0.0)).image.mean()
    assert 0.45 < shade / base < 0.55
    assert 1.15 < sun / base < 1.31  # the sky saturates
    field = renderer.render(q, Disturbance(light_field=0.3, noise_sigma=0.0)).image.astype(float)
    flat = renderer.render(q, Disturbance(noise_sigma=0.0)).image.astype(float)
    ratio = (field + 1) / (flat + 1)
    assert ratio.std() > 0.05  # a spatial brightness variation
    noisy = renderer.render(q, Disturbance(noise_sigma=3.0)).image.astype(float)
    assert 2.0 < (noisy - flat).std() < 4.0


def test_roll_and_pitch_move_the_beacon_line(renderer: Renderer) -> None:
    q = (0.0, -2.5, 0.0)
    level = renderer.render(q, QUIET)
    rolled = renderer.render(q, Disturbance(roll_rad=0.1, noise_sigma=0.0, blur_sigma_px=0.0))
    slope = np.polyfit(rolled.centroids_px[:, 0], rolled.centroids_px[:, 1], 1)[0]
    assert abs(np.polyfit(level.centroids_px[:, 0], level.centroids_px[:, 1], 1)[0]) < 0.005
    assert slope == pytest.approx(-math.tan(0.1), abs=0.01)  # scene turns counter-clockwise in the image
    pitched = renderer.render(q, Disturbance(pitch_rad=0.05, noise_sigma=0.0, blur_sigma_px=0.0))
    assert pitched.centroids_px[:, 1].mean() > level.centroids_px[:, 1].mean() + 20


def test_behind_camera_and_near_objects_do_not_crash() -> None:
    r = Renderer(scene=Scene(objects=(Cylinder(0.05, -1.95, 0.02, 0.3, (200, 0, 200)),
                                      Cylinder(0.0, -2.5, 0.1, 0.5, (0, 200, 200)))))
    f = r.render((0.0, -2.0, 0.0), QUIET)  # one object straddles the near plane, one is behind
    assert f.image.shape == (480, 640, 3)


def test_custom_camera_size() -> None:
    cam = CameraModel(width_px=320, height_px=240, fx_px=260, fy_px=260, dist_coeffs=(0, 0, 0, 0, 0))
    f = Renderer(cam).render((0.0, -2.0, 0.0))
    assert f.image.shape == (240, 320, 3)
    assert (f.areas_px > 100).all()


def test_near_colours_are_near_but_not_equal() -> None:
    rng = np.random.default_rng(0)
    for base in (BEACON_RED, BEACON_GREEN):
        for _ in range(20):
            c = _near_color(base, rng)
            d = float(np.hypot(*(_chroma(c) - _chroma(base))))
            assert 0.1 < d < 1.5, (base, c, d)


def test_checkerboard_corners_are_true() -> None:
    board, square = (9, 6), 0.03
    for k, view in enumerate(board_views(3, board, square, seed=2)):
        img, corners = render_checkerboard(view, board, square, seed=k)
        found = find_board_corners(img, board)
        assert found is not None
        d = np.linalg.norm(found.reshape(-1, 1, 2) - corners[None], axis=2).min(axis=1)
        assert d.max() < 0.5  # OpenCV may number the corners from either end; each one is within 0.5 px
