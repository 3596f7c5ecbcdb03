"""The sim-robot process: the motor-stack twin on the CAN bus, publishing the true state on ``sim/truth``.

Composes :class:`~sim_backend.motor_stack.MotorStackTwin` (GAIT_CMD/STOP in, MOTOR_STATUS out, its own
watchdog; docs/can.md) and :class:`~sim_backend.robot_model.RobotModel` (unicycle with gait response, slip,
heading drift, gait pitch and roll) on the bus of ``[driver] can_*`` — it listens exactly where the real
motor stack would, and knows only the wire format. ``[sim_robot]`` sets the start pose (or ``--start X Y
THETA``), physics and truth rates, watchdog, slip std, pitch amplitude and seed.

SimTruth at ``[sim_robot] truth_rate_hz``: pose, pitch, gait speeds, whether each beacon's centre is inside
the camera's image at this pose and pitch/roll (``visible``), and the simulated time. Only tests, telemetry
and the simulated camera read it, never the control path.
"""

from __future__ import annotations

import threading
import time

from drivers.can_bus import CanLinkError
from runtime import keys
from runtime.node import EXIT_ERROR, EXIT_OK, Node
from runtime.processes import wiring
from sim_backend.motor_stack import MotorStackTwin, TruthSample
from sim_backend.robot_model import RobotModel
from sim_backend.truth import truth_fields

NAME = "sim_robot"


def main(node: Node, start: tuple[float, float, float] | None = None) -> int:
    """Run the twin until stopped."""
    cfg = node.config
    pose0 = tuple(float(v) for v in (start if start is not None else cfg.sim_robot.start))
    try:
        link = wiring.open_can_link(node.config, node.log)
    except CanLinkError as e:
        node.fail(str(e), EXIT_ERROR)
        return EXIT_ERROR
    camera = wiring.camera_model(cfg)
    beacons_w = wiring.beacon_points(cfg)
    truth = node.publisher(keys.SIM_TRUTH)

    def publish(sample: TruthSample) -> None:
        truth.publish(**truth_fields(sample, camera, beacons_w))

    model = RobotModel(wiring.robot_model_config(cfg), pose0, seed=cfg.sim_robot.seed)  # type: ignore[arg-type]
    twin = MotorStackTwin(link, wiring.motor_stack_config(cfg), model, publish)
    stop = threading.Event()
    failure: list[BaseException] = []

    def run_twin() -> None:
        try:
            twin.run(stop)
        except BaseException as e:  # reported by the main thread
            failure.append(e)

    worker = threading.Thread(target=run_twin, name="motor-stack-twin", daemon=True)
    worker.start()
    node.log.info("twin running", bus=link.description, start=list(pose0))
    node.ready(f"sim-robot at {pose0} on {link.description}")
    period_s = 1.0 / cfg.sim_robot.truth_rate_hz
    try:
        while node.wait(min(0.1, period_s)):
            if failure:
                node.fail(f"twin failed: {type(failure[0]).__name__}: {failure[0]}", EXIT_ERROR)
                break
            latest = twin.latest_truth()
            fresh = latest is not None and time.monotonic() - latest.stamp_s < 5 * period_s + 0.1
            node.counters["watchdog_trips"] = twin.core.watchdog_trips
            node.counters["frames_accepted"] = twin.core.frames_accepted
            node.counters["send_failures"] = twin.send_failures
            for reason, n in twin.core.frames_rejected.items():
                node.counters[f"frames_rejected.{reason}"] = n
            node.heartbeat(healthy=worker.is_alive() and fresh, status=latest.motor_state if latest else "starting")
    finally:
        stop.set()
        worker.join(timeout=2.0)
        link.close()
    return EXIT_OK
