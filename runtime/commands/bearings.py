"""``rhex-servo bearings IMAGE [IMAGE ...] --camera camera.yaml --colors colors.npz``.

Prints one JSON object per image and line: ``file``, ``zeta`` (radians, beacons 1, 2, 3, docs/paper-corrections.md;
null unless OK), ``centroids_px`` (null for beacons without a blob), ``status`` ("OK" or the reason) and
``detail``. An image that cannot be read, or has the wrong size, is reported on stderr naming the file, and
the command then exits 1 after the other images.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from vision.calibration_io import load_camera_calibration
from vision.camera_calibration import read_image
from vision.color_lut import load_color_table
from vision.errors import FrameError, VisionError
from vision.pipeline import BeaconPipeline, PipelineConfig


def add_pipeline_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--camera", type=Path, required=True, help="camera calibration (OpenCV FileStorage YAML)")
    p.add_argument("--colors", type=Path, required=True, help="colour table from `calibrate colors` (.npz)")
    p.add_argument("--full-resolution", action="store_true", help="classify at full resolution (slower)")
    p.add_argument("--roll-formula", choices=("exact", "paper"), default="exact",
                   help="eq. 57 as the exact rotation or as printed in the paper")


def build_pipeline(args: argparse.Namespace) -> BeaconPipeline:
    calib = load_camera_calibration(args.camera)
    colors = load_color_table(args.colors)
    cfg = PipelineConfig(downsample=1 if args.full_resolution else 2, roll_formula=args.roll_formula)
    return BeaconPipeline(calib, colors, cfg)


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("images", nargs="+", type=Path, metavar="IMAGE")
    add_pipeline_args(p)


def run(args: argparse.Namespace) -> int:
    try:
        pipe = build_pipeline(args)
    except VisionError as e:
        print(f"rhex-servo bearings: error: {e}", file=sys.stderr)
        return 1
    failed = 0
    for path in args.images:
        try:
            res = pipe(read_image(path), name=str(path))
        except FrameError as e:
            print(f"rhex-servo bearings: error: {e}", file=sys.stderr)
            failed += 1
            continue
        out = {"file": str(path), **res.to_json()}
        out.pop("areas_px")
        print(json.dumps(out), flush=True)
    return 1 if failed else 0
