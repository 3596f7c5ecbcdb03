"""The vision commands run through runtime.cli.main on files written to tmp_path, and the landmark file."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from control.camera_map import LINEAR_LANDMARK, Landmark
from runtime.cli import main
from sim_backend.render import Disturbance, Renderer, board_views, color_samples, render_checkerboard
from vision.calibration_io import load_camera_calibration, save_camera_calibration
from vision.color_lut import ColorTable, build_color_table, save_color_table
from vision.errors import LandmarkFileError
from vision.landmark_io import load_landmark


@pytest.fixture(scope="module")
def files(renderer: Renderer, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("vision_cli")
    out: dict[str, Path] = {"dir": d}
    save_camera_calibration(d / "camera.yaml", renderer.camera.calibration())
    save_color_table(d / "colors.npz", build_color_table(color_samples(renderer)))
    for name, q in [("ok", (-0.4, -2.5, -0.1)), ("missing", (0.0, -1.5, -0.5))]:
        cv2.imwrite(str(d / f"{name}.png"), renderer.render(q, Disturbance(), seed=1).image)
        out[name] = d / f"{name}.png"
    out["camera"], out["colors"] = d / "camera.yaml", d / "colors.npz"
    return out


def test_calibrate_colors(renderer: Renderer, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = ["calibrate", "colors"]
    for k, (image, mask, cls) in enumerate(color_samples(renderer)):
        cv2.imwrite(str(tmp_path / f"img{k}.png"), image)
        cv2.imwrite(str(tmp_path / f"mask{k}.png"), mask)
        args += ["--sample", str(tmp_path / f"img{k}.png"), str(tmp_path / f"mask{k}.png"), cls]
    assert main([*args, "--out", str(tmp_path / "colors.npz")]) == 0
    out = capsys.readouterr().out
    assert "b1:" in out and "b3:" in out and (tmp_path / "colors.npz").is_file()
    # a bad class and a mask of the wrong size are reported with the file
    assert main(["calibrate", "colors", "--sample", str(tmp_path / "img0.png"), str(tmp_path / "mask0.png"),
                 "b7", "--out", str(tmp_path / "x.npz")]) == 1
    assert "CLASS must be one of" in capsys.readouterr().err
    cv2.imwrite(str(tmp_path / "small.png"), np.full((10, 10), 255, np.uint8))
    assert main(["calibrate", "colors", "--sample", str(tmp_path / "img0.png"), str(tmp_path / "small.png"),
                 "b1", "--out", str(tmp_path / "x.npz")]) == 1
    assert "small.png: mask size 10×10 differs" in capsys.readouterr().err


def test_calibrate_camera(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    boards = tmp_path / "boards"
    boards.mkdir()
    for i, v in enumerate(board_views(6, (9, 6), 0.03, seed=4)):
        cv2.imwrite(str(boards / f"b{i}.png"), render_checkerboard(v, (9, 6), 0.03, seed=i)[0])
    (boards / "notes.txt").write_text("ignored")
    out_yaml = tmp_path / "camera.yaml"
    assert main(["calibrate", "camera", "--images", str(boards), "--board", "9x6", "--square", "0.03",
                 "--out", str(out_yaml)]) == 0
    out = capsys.readouterr().out
    assert "RMS reprojection error:" in out and "board found in 6 of 6 images" in out
    cal = load_camera_calibration(out_yaml)
    assert abs(cal.fx / 520 - 1) < 0.01
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["calibrate", "camera", "--images", str(empty), "--board", "9x6", "--square", "0.03",
                 "--out", str(tmp_path / "c.yaml")]) == 1
    assert "no image files" in capsys.readouterr().err
    assert main(["calibrate", "camera", "--images", str(boards), "--board", "nine", "--square", "0.03",
                 "--out", str(tmp_path / "c.yaml")]) == 1
    assert "--board must be COLSxROWS" in capsys.readouterr().err


def test_bearings_json_lines(files: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["bearings", str(files["ok"]), str(files["missing"]), "--camera", str(files["camera"]),
               "--colors", str(files["colors"])])
    assert rc == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert [x["status"] for x in lines] == ["OK", "MISSING_BEACON"]
    ok = lines[0]
    assert ok["file"] == str(files["ok"])
    from control.camera_map import camera_map
    np.testing.assert_allclose(ok["zeta"], camera_map((-0.4, -2.5, -0.1), LINEAR_LANDMARK), atol=math.radians(0.15))
    assert len(ok["centroids_px"]) == 3 and lines[1]["zeta"] is None
    assert lines[1]["centroids_px"][0] == [None, None]


def test_bearings_bad_images(files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "broken.png").write_bytes(b"\x89PNG not really")
    cv2.imwrite(str(tmp_path / "small.png"), np.zeros((240, 320, 3), np.uint8))
    rc = main(["bearings", str(tmp_path / "broken.png"), str(tmp_path / "small.png"), str(files["ok"]),
               "--camera", str(files["camera"]), "--colors", str(files["colors"])])
    assert rc == 1
    cap = capsys.readouterr()
    assert "broken.png: cannot read the image" in cap.err
    assert "small.png: image size 320×240 does not match" in cap.err
    assert [json.loads(x)["status"] for x in cap.out.splitlines()] == ["OK"]


def test_bearings_bad_calibration_and_colours(files: dict[str, Path], tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "camera.yaml"
    bad.write_text(files["camera"].read_text().replace("image_height", "image_h"))
    assert main(["bearings", str(files["ok"]), "--camera", str(bad), "--colors", str(files["colors"])]) == 1
    assert f"{bad}: missing field 'image_height'" in capsys.readouterr().err
    other = tmp_path / "other.npz"
    save_color_table(other, ColorTable(("r", "g", "b"), np.zeros((64, 64, 64), np.uint8)))
    assert main(["bearings", str(files["ok"]), "--camera", str(files["camera"]), "--colors", str(other)]) == 1
    assert f"{other}: field 'class_names' is ['r', 'g', 'b']" in capsys.readouterr().err


def test_pose(files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    toml = tmp_path / "landmark.toml"
    toml.write_text("rho1_m = 0.5\nrho2_m = 0.5\nalpha_rad = 1.5707963267948966\n")
    for spec in (str(toml), "0.5,0.5,1.5707963267948966"):
        assert main(["pose", str(files["ok"]), "--camera", str(files["camera"]), "--colors", str(files["colors"]),
                     "--landmark", spec]) == 0
        out = json.loads(capsys.readouterr().out)
        assert out["status"] == "OK"
        assert math.hypot(out["x_m"] + 0.4, out["y_m"] + 2.5) < 0.03
        assert abs(out["theta_rad"] + 0.1) < math.radians(1.0)  # 2.5 m away: see docs/vision.md
    assert main(["pose", str(files["missing"]), "--camera", str(files["camera"]), "--colors", str(files["colors"]),
                 "--landmark", str(toml)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["status"] == "MISSING_BEACON" and out["x_m"] is None
    # the landmark given is the one used: another geometry gives another pose
    assert main(["pose", str(files["ok"]), "--camera", str(files["camera"]), "--colors", str(files["colors"]),
                 "--landmark", "0.5,0.5,0.3"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["status"] == "OK" and math.hypot(out["x_m"] + 0.4, out["y_m"] + 2.5) > 1.0
    assert main(["pose", str(files["ok"]), "--camera", str(files["camera"]), "--colors", str(files["colors"]),
                 "--landmark", "0.5,nan,1.57"]) == 1
    assert "field 'rho2_m' must be finite" in capsys.readouterr().err


def test_pose_not_invertible(files: dict[str, Path], monkeypatch: pytest.MonkeyPatch,
                             capsys: pytest.CaptureFixture[str]) -> None:
    import runtime.commands.pose as pose_cmd
    from control.errors import NotInvertibleError

    def refuse(zeta: object, landmark: object) -> None:
        raise NotInvertibleError("bearings in rows [0] cannot be inverted", [0])

    monkeypatch.setattr(pose_cmd, "inverse_camera_map", refuse)
    assert main(["pose", str(files["ok"]), "--camera", str(files["camera"]), "--colors", str(files["colors"]),
                 "--landmark", "0.5,0.5,1.5707963267948966"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["status"] == "NOT_INVERTIBLE" and out["x_m"] is None and "cannot be inverted" in out["detail"]


def test_landmark_files(tmp_path: Path) -> None:
    p = tmp_path / "lm.toml"
    p.write_text("[landmark]\nrho1_m = 0.4\nrho2_m = 0.6\nalpha_rad = 1.2\n")
    assert load_landmark(p) == Landmark(0.4, 0.6, 1.2)
    assert load_landmark("0.5,0.5,1.5707963267948966") == LINEAR_LANDMARK


@pytest.mark.parametrize(
    ("text", "error"),
    [
        ("rho1_m = 0.4\nalpha_rad = 1.2\n", "missing field 'rho2_m'"),
        ("rho1_m = 0.4\nrho2_m = 'far'\nalpha_rad = 1.2\n", "field 'rho2_m' must be a number"),
        ("rho1_m = inf\nrho2_m = 0.5\nalpha_rad = 1.2\n", "field 'rho1_m' must be finite"),
        ("rho1_m = -0.4\nrho2_m = 0.5\nalpha_rad = 1.2\n", "field 'rho1_m' must be > 0"),
        ("rho1_m = [", "not a readable TOML"),
    ],
)
def test_a_bad_landmark_file_is_named_with_the_problem(tmp_path: Path, text: str, error: str) -> None:
    p = tmp_path / "lm.toml"
    p.write_text(text)
    with pytest.raises(LandmarkFileError, match=rf"lm\.toml: {re.escape(error)}"):
        load_landmark(p)


def test_a_missing_or_malformed_landmark_argument_is_named(tmp_path: Path) -> None:
    with pytest.raises(LandmarkFileError, match="neither an existing TOML file"):
        load_landmark(tmp_path / "nope.toml")
    with pytest.raises(LandmarkFileError, match="three numbers"):
        load_landmark("a,b,c")
