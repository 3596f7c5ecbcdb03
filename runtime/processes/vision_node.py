"""The vision process: ``camera/frame`` → vision.pipeline.BeaconPipeline → Bearings on ``vision/bearings``.

Calibration: ``[vision] camera_calibration_path`` (OpenCV YAML), else the ``[camera]`` section. Colour
table: ``[vision] color_table_path``, else one learnt at start from the simulated camera's rendered beacons
(logged as such: right for ``capture.source = "sim"``, a guess for a real camera — run ``rhex-servo
calibrate colors`` there).

Tracking (``[vision] track_rois``, default on): each frame is searched in the beacons' regions of interest
from the last one (``vision.tracking.BeaconTracker``), the whole frame at least every ``full_search_every``
frames and whenever the regions cannot prove the result; the bearings are those of the untracked pipeline,
bit for bit, so replay (untracked, on the 1 frame in 30 that is recorded) agrees. Counters ``search.rois`` and
``search.whole_frame`` say how frames were searched.

One Bearings per frame, with the pipeline's status and the source frame's seq and capture stamp. A frame is
processed only while fresh: published at most ``[vision] max_frame_age_s`` ago (checked when taken from the
buffer) and captured at most that long ago (``frames_too_old`` counts the others). When no fresh frame
arrives for ``max_frame_age_s`` the process says so explicitly: Bearings with status ``STALE_FRAME`` (and the
last frame's seq/stamp), every ``max_frame_age_s``, never old bearings again. A frame of the wrong format
gives status ``BAD_FRAME``.
"""

from __future__ import annotations

import logging
import time

import cv2
import numpy as np

from runtime import keys
from runtime.messages import CameraFrame
from runtime.node import EXIT_OK, Node
from runtime.processes import wiring
from vision.errors import FrameError
from vision.report import BAD_FRAME, STALE_FRAME, bearings_fields
from vision.tracking import BeaconTracker

NAME = "vision"


def main(node: Node) -> int:
    """Process frames until stopped."""
    cv2.setNumThreads(1)  # docs/vision.md's timings; the other core is for the rest of the graph
    cfg = node.config
    pipeline, cal_origin, table_origin = wiring.beacon_pipeline(cfg)
    node.log.info("calibration", source=cal_origin, fx_px=pipeline.calibration.fx, size=list(pipeline.calibration.size))
    if cfg.vision.color_table_path:
        node.log.info("colour table", source=table_origin)
    else:
        node.log.warning(
            "colour table built from the simulated camera",
            source=table_origin,
            hint="no [vision] color_table_path: fine for the sim; for a real camera run `rhex-servo calibrate colors`",
        )
    pipeline.colors.bgr()  # compile the colour table for BGR pixels now (~0.3 s), not on the first frame
    tracker = BeaconTracker(pipeline, cfg.vision.full_search_every) if cfg.vision.track_rois else None
    node.log.info("search", track_rois=cfg.vision.track_rois, full_search_every=cfg.vision.full_search_every)
    max_age_s = cfg.vision.max_frame_age_s
    max_age_ns = int(max_age_s * 1e9)
    frames = node.subscribe(keys.CAMERA_FRAME, max_age_s=max_age_s)
    out = node.publisher(keys.BEARINGS)
    last: CameraFrame | None = None
    node.ready(f"vision: calibration from {cal_origin}")
    for frame in node.inputs(frames, max_age_s):
        if frame is None:
            node.counters["stale_frame"] += 1
            out.publish(
                status=STALE_FRAME,
                frame_seq=last.seq if last else 0,
                frame_stamp_ns=last.capture_stamp_ns if last else 0,
                replayed=last.replayed if last else False,
            )
            node.heartbeat(healthy=True, status=f"no fresh camera frame for {max_age_s:g} s")
            continue
        if time.monotonic_ns() - frame.capture_stamp_ns > max_age_ns:
            node.counters["frames_too_old"] += 1
            node.heartbeat(healthy=True, status="frames captured too long ago")
            continue
        last = frame
        image = np.frombuffer(frame.data, dtype=np.uint8).reshape(frame.height, frame.width, 3)
        try:
            if tracker is None:
                result = pipeline(image, name=f"{frame.source} frame {frame.seq}")
            else:
                result = tracker(image, name=f"{frame.source} frame {frame.seq}")
                roi = tracker.last is not None and tracker.last.from_rois
                node.counters["search.rois" if roi else "search.whole_frame"] += 1
        except FrameError as e:
            node.counters["bad_frames"] += 1
            node.log.every(1.0, "bad-frame", logging.WARNING, "frame rejected", error=str(e))
            out.publish(
                status=BAD_FRAME, frame_seq=frame.seq, frame_stamp_ns=frame.capture_stamp_ns, replayed=frame.replayed
            )
            node.heartbeat(healthy=True, status=str(e)[:200])
            continue
        out.publish(**bearings_fields(result, frame.seq, frame.capture_stamp_ns, replayed=frame.replayed))
        node.counters[f"status.{result.status.value}"] += 1
        node.heartbeat(healthy=True, status=result.status.value)
    return EXIT_OK
