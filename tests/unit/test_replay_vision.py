"""``rhex-servo replay --process vision`` pairs each recorded camera frame with *its* Bearings: a STALE_FRAME
Bearings (the vision loop's timeout, naming the last frame it saw) must not stand in for that frame's result.
Seen on a loaded machine, where a live STALE_FRAME after a kept frame was reported as a divergence."""

from __future__ import annotations

import msgspec
import numpy as np

from runtime import keys
from runtime.config import load_config
from runtime.messages import Bearings, CameraFrame
from runtime.processes import wiring
from runtime.replay import _Collected, replay_vision
from vision.report import STALE_FRAME, bearings_fields

CFG = load_config(None)
ROBOT = CFG.robot.id
T0 = 10**12


def _frame_and_bearings() -> tuple[CameraFrame, Bearings]:
    image = wiring.renderer_factory(CFG)().render((0.1, -2.2, 0.05)).image
    h, w = image.shape[:2]
    frame = CameraFrame(source="capture", seq=30, stamp_ns=T0 + 1, epoch_ns=T0, width=w, height=h,
                        capture_stamp_ns=T0, data=np.ascontiguousarray(image).tobytes())  # fmt: skip
    pipeline, _, _ = wiring.beacon_pipeline(CFG)
    fields = bearings_fields(pipeline(image), frame.seq, frame.capture_stamp_ns)
    return frame, Bearings(source="vision", seq=7, stamp_ns=T0 + 2_000_000, epoch_ns=T0, **fields)


def test_a_stale_frame_bearings_is_not_taken_for_the_frames_own_result() -> None:
    frame, own = _frame_and_bearings()
    assert own.status == "OK"
    stale = Bearings(source="vision", seq=8, stamp_ns=T0 + 200_000_000, epoch_ns=T0, status=STALE_FRAME,
                     frame_seq=frame.seq, frame_stamp_ns=frame.capture_stamp_ns)  # fmt: skip
    messages = [(keys.CAMERA_FRAME.key(ROBOT), frame), (keys.BEARINGS.key(ROBOT), own),
                (keys.BEARINGS.key(ROBOT), stale)]  # fmt: skip
    result = replay_vision(_Collected(messages), CFG, T0, ROBOT, (0.0, 1e9))
    assert result.compared == 1 and result.identical, result.to_json()


def test_an_altered_result_is_still_found() -> None:
    frame, own = _frame_and_bearings()
    z = own.zeta
    assert z is not None
    altered = msgspec.structs.replace(own, zeta=(z[0] + 1e-4, z[1], z[2]))
    messages = [(keys.CAMERA_FRAME.key(ROBOT), frame), (keys.BEARINGS.key(ROBOT), altered)]
    result = replay_vision(_Collected(messages), CFG, T0, ROBOT, (0.0, 1e9))
    assert result.divergent == 1 and result.first is not None and result.first.field == "zeta"
