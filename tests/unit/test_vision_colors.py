"""Colour table: luminance widening (shade ↔ sun), rejection of near colours, file format and its errors."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from sim_backend.render import DEFAULT_BEACONS, Disturbance, Renderer, _near_color, color_samples
from vision.color_lut import (
    LEVELS,
    ClassParams,
    ColorTable,
    build_color_table,
    load_color_table,
    save_color_table,
)
from vision.errors import ColorTableError


def classify_colour(table: ColorTable, bgr: tuple[int, int, int]) -> int:
    return int(table.classify(np.uint8([[bgr]]))[0, 0])


@pytest.mark.parametrize("gain", [0.6, 0.8, 1.0, 1.2, 1.45])
def test_beacon_colours_survive_shade_and_sun(colors: ColorTable, gain: float) -> None:
    for i, style in enumerate(DEFAULT_BEACONS):
        for shade in (0.6, 0.8, 1.0):  # the cylinder's own shading
            c = tuple(int(min(255, round(v * gain * shade))) for v in style.bgr)
            assert classify_colour(colors, c) == i + 1, (style.bgr, gain, shade, c)  # type: ignore[arg-type]


def test_near_colours_are_rejected(colors: ColorTable) -> None:
    rng = np.random.default_rng(11)
    for style in DEFAULT_BEACONS:
        for _ in range(60):
            c = _near_color(style.bgr, rng)
            for gain in (0.7, 1.0, 1.3):
                cc = tuple(int(min(255, v * gain)) for v in c)
                assert classify_colour(colors, cc) == 0, (style.bgr, c, gain)  # type: ignore[arg-type]
    for grey in (20, 80, 128, 200, 250):
        assert classify_colour(colors, (grey, grey, grey)) == 0


def test_rendered_beacons_are_classified(renderer: Renderer, colors: ColorTable) -> None:
    for gain in (0.6, 1.0, 1.4):
        f = renderer.render((0.4, -2.5, 0.15), Disturbance(light_gain=gain, light_field=0.2), seed=2)
        lab = colors.classify(f.image)
        for i in range(3):
            truth = cv2.erode((f.labels == i + 1).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
            assert (lab[truth] == i + 1).mean() > 0.9, (gain, i)
        # almost nothing outside the beacons
        outside = cv2.dilate((f.labels > 0).astype(np.uint8), np.ones((5, 5), np.uint8)) == 0
        assert (lab[outside] > 0).sum() < 100


def test_luminance_spread_is_what_widens(renderer: Renderer) -> None:
    narrow = build_color_table(color_samples(renderer), params=ClassParams(luma_spread=(1.0, 1.0)))
    red = DEFAULT_BEACONS[0].bgr
    shade = tuple(int(v * 0.3) for v in red)
    assert classify_colour(narrow, shade) == 0  # type: ignore[arg-type]
    wide = build_color_table(color_samples(renderer))
    assert classify_colour(wide, shade) == 1  # type: ignore[arg-type]


def test_quantised_table_and_full_table_agree(colors: ColorTable) -> None:
    full = colors.expanded()
    rng = np.random.default_rng(0)
    yuv = rng.integers(0, 256, (200, 300, 3), dtype=np.uint8)
    assert np.array_equal(full[yuv[..., 0], yuv[..., 1], yuv[..., 2]], colors.classify_yuv(yuv))
    assert full.shape == (256, 256, 256)


def test_build_errors(renderer: Renderer) -> None:
    img = np.zeros((10, 10, 3), np.uint8)
    with pytest.raises(ColorTableError, match="'b4' is not one of"):
        build_color_table([(img, np.ones((10, 10), np.uint8), "b4")])
    with pytest.raises(ColorTableError, match="mask size"):
        build_color_table([(img, np.ones((5, 10), np.uint8), "b1")])
    with pytest.raises(ColorTableError, match=r"no sample pixels for class\(es\) \['b2', 'b3'\]"):
        build_color_table([(img, np.ones((10, 10), np.uint8), "b1")])


def test_file_round_trip(tmp_path: Path, colors: ColorTable) -> None:
    p = tmp_path / "colors.npz"
    save_color_table(p, colors)
    back = load_color_table(p)
    assert back.class_names == ("b1", "b2", "b3")
    assert np.array_equal(back.table, colors.table)
    assert back.summaries == colors.summaries


def test_table_for_other_classes_names_file_and_field(tmp_path: Path, colors: ColorTable) -> None:
    p = tmp_path / "other.npz"
    save_color_table(p, ColorTable(("red", "green"), np.minimum(colors.table, 2)))
    with pytest.raises(ColorTableError, match=r"other\.npz: field 'class_names' is \['red', 'green'\]"):
        load_color_table(p)
    assert load_color_table(p, expected_classes=None).class_names == ("red", "green")


def test_malformed_table_files(tmp_path: Path, colors: ColorTable) -> None:
    missing = tmp_path / "missing.npz"
    with pytest.raises(ColorTableError, match=r"missing\.npz: colour table file does not exist"):
        load_color_table(missing)
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip file")
    with pytest.raises(ColorTableError, match=r"junk\.npz: not a readable"):
        load_color_table(junk)
    nofield = tmp_path / "nofield.npz"
    np.savez(nofield, class_names=np.array(["b1", "b2", "b3"]))
    with pytest.raises(ColorTableError, match=r"nofield\.npz: missing field 'format'"):
        load_color_table(nofield)
    shape = tmp_path / "shape.npz"
    np.savez(shape, format=np.array("rhex-servo colour table v1"), class_names=np.array(["b1", "b2", "b3"]),
             quant_shift=np.array(2), table=np.zeros((32, 32, 32), np.uint8))
    with pytest.raises(ColorTableError, match=r"shape.npz: field 'table' must be uint8 of shape \(64, 64, 64\)"):
        load_color_table(shape)
    bad_class = tmp_path / "badclass.npz"
    np.savez(bad_class, format=np.array("rhex-servo colour table v1"), class_names=np.array(["b1", "b2", "b3"]),
             quant_shift=np.array(2), table=np.full((LEVELS,) * 3, 7, np.uint8))
    with pytest.raises(ColorTableError, match=r"badclass\.npz: field 'table' holds class 7"):
        load_color_table(bad_class)
