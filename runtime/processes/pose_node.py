"""The pose process: ``vision/bearings`` → control.camera_map.inverse_camera_map → PoseEstimate.

One PoseEstimate per Bearings, with the landmark of ``[landmark]``, by :func:`control.pose_estimate.estimate`
(the decision; this module only wires it to Zenoh). A pose is valid only when it comes from fresh, OK bearings
that a pose produces; otherwise it is published *invalid, without numbers*, and its ``status`` says why —
never the last good pose again, never an extrapolation:

==================  ===================================================================================
``OK``              valid: (x, y, θ) in the world frame
``STALE_BEARINGS``  no bearings published within ``[pose] max_bearings_age_s`` (vision silent or slow);
                    repeated every ``max_bearings_age_s`` while it lasts
``NOT_INVERTIBLE``  OK bearings that no pose produces (obstacle set Θ = 0, r ≤ 0, rays away from the beacons)
*vision's status*   the bearings were not OK: their status is passed on (``MISSING_BEACON``, ``STALE_FRAME``…)
==================  ===================================================================================

Staleness is judged on this host's monotonic clock when the bearings are taken from the buffer (the node's
Receiver; rejected samples are counted per reason in Health) and again just before publishing.
"""

from __future__ import annotations

import time

from control.pose_estimate import STALE_BEARINGS, estimate, invalid
from runtime import keys
from runtime.messages import Bearings
from runtime.node import EXIT_OK, Node
from runtime.processes import wiring

NAME = "pose"


def main(node: Node) -> int:
    """Turn bearings into poses until stopped."""
    landmark = wiring.landmark(node.config)
    max_age_s = node.config.pose.max_bearings_age_s
    subscription = node.subscribe(keys.BEARINGS, max_age_s=max_age_s)
    out = node.publisher(keys.POSE)
    last: Bearings | None = None
    node.ready(f"pose: landmark rho1 {landmark.rho1:g} m, rho2 {landmark.rho2:g} m, alpha {landmark.alpha:.4g} rad")
    for bearings in node.inputs(subscription, max_age_s):
        if bearings is None:
            fields = invalid(STALE_BEARINGS, last)
        else:
            last = bearings
            fields = estimate(bearings, landmark, time.monotonic_ns(), max_age_s)
        out.publish(**fields)
        node.counters[f"status.{fields['status']}"] += 1
        node.heartbeat(healthy=True, status=fields["status"])
    return EXIT_OK
