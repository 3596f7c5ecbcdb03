"""The bearings level's centroid-error model (sim_backend.centroid_error) and its use by BearingsCamera."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control.camera_map import camera_map
from runtime.config import load_config
from runtime.processes import wiring
from runtime.twin import BearingsCamera, Disturbances
from sim_backend.centroid_error import CELLS_U, CentroidErrorModel
from sim_backend.render import Disturbance
from vision.pipeline import Status

CFG = load_config(None, ())


def _fields(n: int, seed: int = 0, model: CentroidErrorModel | None = None) -> list:
    rng = np.random.default_rng(seed)
    m = model or CentroidErrorModel()
    return [m.draw(rng) for _ in range(n)]


def test_the_unit_field_has_unit_variance_everywhere_and_is_periodic_in_u_and_r() -> None:
    fields = _fields(4000)
    for u, r in ((10.0, 7.0), (10.125, 7.0), (10.3, 7.45), (200.5, 12.9)):  # on lattice nodes and between them
        v = np.array([f.unit_field([u, u, u], [r, r, r]) for f in fields]).ravel()
        assert abs(v.mean()) < 0.05 and abs(v.std() - 1.0) < 0.05, (u, r, v.mean(), v.std())
    f = fields[0]
    a = f.unit_field([3.3, 100.7, 400.1], [5.2, 8.9, 20.05])
    assert np.allclose(a, f.unit_field([4.3, 101.7, 399.1], [6.2, 7.9, 21.05]))  # one pixel later: the same
    assert not np.allclose(a, f.unit_field([3.3 + 0.5 / CELLS_U, 100.7, 400.1], [5.2, 8.9, 20.05]))


def test_the_fine_lattice_makes_the_error_decorrelate_within_a_twentieth_of_a_pixel() -> None:
    def corr_after(model: CentroidErrorModel, d: float) -> float:
        rng = np.random.default_rng(2)
        a, b = [], []
        for f in _fields(3000, seed=5, model=model):
            u, r = rng.uniform(0, 50, 3), rng.uniform(5, 20, 3)
            a.append(f.unit_field(u, r))
            b.append(f.unit_field(u + d, r))
        return float(np.corrcoef(np.ravel(a), np.ravel(b))[0, 1])

    one = CentroidErrorModel(fine_share=0.0)
    mixed = CentroidErrorModel()
    assert corr_after(one, 0.05) > 0.9 > 0.88 > corr_after(mixed, 0.05) > 0.75  # measured on frames: 0.79
    assert abs(corr_after(one, 1.0) - 1.0) < 1e-9 and abs(corr_after(mixed, 1.0) - 1.0) < 1e-9  # still 1-px periodic
    with pytest.raises(ValueError, match="fine_share"):
        CentroidErrorModel(fine_share=1.5)


def test_a_leaning_beacon_has_a_smaller_error_than_an_upright_one_and_each_beacon_has_its_own() -> None:
    m = CentroidErrorModel()
    b0, s0 = m.bias_and_sigma([0.0, 0.0, 0.0])
    b1, s1 = m.bias_and_sigma([5.0, 5.0, 5.0])
    assert np.allclose(b0, m.bias_px) and np.allclose(s0, m.sigma_px)
    assert np.allclose(b1, m.tilted_bias_px, atol=1e-3) and np.allclose(s1, m.tilted_sigma_px, atol=1e-3)
    _, mixed_s = m.bias_and_sigma([0.0, 5.0, 0.0])  # each beacon at its own tilt
    assert mixed_s[0] == pytest.approx(m.sigma_px[0]) and mixed_s[1] == pytest.approx(m.tilted_sigma_px[1], abs=1e-3)
    rng = np.random.default_rng(1)
    up = np.array([f.column_error([100.0, 200.0, 300.0], [8.0, 8.0, 8.0], [0.0] * 3, rng) for f in _fields(2000)])
    lean = np.array([f.column_error([100.0, 200.0, 300.0], [8.0, 8.0, 8.0], [3.0] * 3, rng) for f in _fields(2000)])
    for k in range(3):
        assert up[:, k].std() == pytest.approx(math.hypot(m.sigma_px[k], m.noise_px), rel=0.08)
        assert up[:, k].mean() == pytest.approx(m.bias_px[k], abs=0.02)
        assert lean[:, k].std() < 0.75 * up[:, k].std()


def test_the_blob_centre_is_the_silhouettes_outwards_of_the_axis_as_on_rendered_frames() -> None:
    """Near the landmark the outer beacons' rendered blobs sit outwards of the projections of their axes (the
    rays tangent to a cylinder are not symmetric about its axis on the image plane); the model's silhouette
    centre removes most of that offset, the centre's projection does not."""
    renderer = wiring.renderer_factory(CFG)()
    zero = CentroidErrorModel(bias_px=(0.0,) * 3, sigma_px=(0.0,) * 3, tilted_bias_px=(0.0,) * 3,
                              tilted_sigma_px=(0.0,) * 3, noise_px=0.0)  # fmt: skip
    with_geometry = BearingsCamera(CFG, zero.draw(np.random.default_rng(0)))
    centre_only = BearingsCamera(CFG)
    rng = np.random.default_rng(4)
    by_model, by_centre = [], []
    for i in range(40):
        pose = (float(rng.uniform(-0.03, 0.03)), float(rng.uniform(-1.15, -1.05)), float(rng.uniform(-0.02, 0.02)))
        frame = renderer.render(pose, Disturbance(noise_sigma=CFG.sim_robot.pixel_noise_std), seed=i)
        a = with_geometry.observe(pose, 0.0, 0.0, 0.0, np.random.default_rng(0))
        c = centre_only.observe(pose, 0.0, 0.0, 0.0, np.random.default_rng(0))
        assert a.status is Status.OK and c.status is Status.OK
        by_model.append(frame.centroids_px[:, 0] - a.centroids_px[:, 0])
        by_centre.append(frame.centroids_px[:, 0] - c.centroids_px[:, 0])
    off_model, off_centre = np.mean(by_model, axis=0), np.mean(by_centre, axis=0)
    assert off_centre[0] < -0.2 and off_centre[2] > 0.2  # outwards: left beacon further left, right further right
    assert abs(off_model[0]) < 0.5 * abs(off_centre[0]) and abs(off_model[2]) < 0.5 * abs(off_centre[2])
    assert abs(off_model[1] - off_centre[1]) < 0.02  # the middle beacon, seen head-on, has no such offset


def test_scale_zero_is_off_and_bad_figures_are_refused() -> None:
    off = CentroidErrorModel(scale=0.0)
    assert off.off
    f = off.draw(np.random.default_rng(0))
    assert np.array_equal(f.column_error([1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [0.0] * 3, np.random.default_rng(0)),
                          np.zeros(3))  # fmt: skip
    assert Disturbances.none().centroid_model.off and not Disturbances().centroid_model.off
    with pytest.raises(ValueError, match="sigma"):
        CentroidErrorModel(sigma_px=(0.2, -0.1, 0.2))
    with pytest.raises(ValueError, match="one figure per beacon"):
        CentroidErrorModel(sigma_px=(0.2, 0.2))
    with pytest.raises(ValueError, match="tilt_scale_px"):
        CentroidErrorModel(tilt_scale_px=0.0)
    with pytest.raises(ValueError, match="bias_px"):
        CentroidErrorModel(bias_px=(0.1, math.nan, 0.1))
    with pytest.raises(ValueError, match="scale"):
        Disturbances(centroid_error_scale=-1.0)


def test_bearings_camera_turns_erroneous_centroids_into_bearings_with_the_pipelines_functions() -> None:
    landmark = wiring.landmark(CFG)
    pose = (0.1, -1.7, 0.05)
    truth = camera_map(np.asarray(pose), landmark)
    exact = BearingsCamera(CFG).observe(pose, 0.0, 0.0, 0.0, np.random.default_rng(0))
    assert exact.status is Status.OK and exact.zeta is not None
    assert np.allclose(exact.zeta, truth, atol=1e-9)  # no error model: the true bearings (eq. 2)
    # the gait's pitch and roll are undone by the roll correction, up to a small residual
    rolled = BearingsCamera(CFG).observe(pose, 0.03, 0.02, 0.0, np.random.default_rng(0))
    assert rolled.zeta is not None and 0 < np.abs(rolled.zeta - truth).max() < math.radians(0.02)
    errs = []
    for f in _fields(300, seed=3):
        r = BearingsCamera(CFG, f).observe(pose, 0.0, 0.0, 0.0, np.random.default_rng(0))
        assert r.status is Status.OK and r.zeta is not None
        errs.append(r.zeta - truth)
    e = np.degrees(np.array(errs))
    # about 0.25 px over a focal length of 520 px: ~0.03° rms; a positive column error turns a bearing right
    assert 0.015 < np.sqrt((e**2).mean()) < 0.05
    assert e.mean() < 0


def test_the_twin_draws_a_field_only_at_the_bearings_level() -> None:
    from runtime.twin import Twin

    assert Twin(CFG, (0.3, -2.2, 0.1), level="bearings", seed=1).bearings_camera.field is not None
    off = Twin(CFG, (0.3, -2.2, 0.1), level="bearings", seed=1, disturbances=Disturbances(centroid_error_scale=0))
    assert off.bearings_camera.field is None
