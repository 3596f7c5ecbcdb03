"""The zenoh key layout and, in one place, which process publishes and subscribes to what.

Every key lives under ``rhex/<robot_id>/`` so several robots and a ground station can share one zenoh network.
A :class:`Stream` describes one key: its message type, nominal rate, delivery policy on the subscriber side
(``ring`` = only the newest N are kept, ``fifo`` = lossless up to N queued), zenoh QoS, and the default
maximum age a consumer accepts. :data:`PROCESSES` declares each process's inputs and outputs (like dora's
``dataflow.yml``) so tests can check that every subscribed key has a publisher, and the key table in
``docs/runtime.md`` is generated from it (``python -m runtime.keys``).
"""

from __future__ import annotations

import re
import sys
from dataclasses import dataclass, field
from typing import Any, Generic, Literal

from runtime.messages import (
    Bearings,
    CameraFrame,
    ControllerState,
    DriverStatus,
    GaitCommand,
    Goal,
    GoalReply,
    Health,
    M,
    Message,
    PoseEstimate,
    SimTruth,
    tag_of,
)

ROOT = "rhex"
_NAME = re.compile(r"^[A-Za-z0-9_-]{1,32}$")


class KeyLayoutError(ValueError):
    """A robot id or process name that cannot be part of a key (empty, too long, or with / * $ # ?)."""


def check_name(kind: str, name: str) -> str:
    """Return ``name`` if it is a valid single key chunk ([A-Za-z0-9_-], 1..32 chars), else raise."""
    if not isinstance(name, str) or not _NAME.match(name):
        raise KeyLayoutError(f"{kind} must match [A-Za-z0-9_-]{{1,32}} (one key chunk, no wildcards), got {name!r}")
    return name


def robot_root(robot_id: str) -> str:
    """``rhex/<robot_id>`` — the prefix of every key of one robot."""
    return f"{ROOT}/{check_name('robot id', robot_id)}"


def key(robot_id: str, suffix: str) -> str:
    """Full key for a suffix under the robot root, e.g. ``key("rhex1", "pose/estimate")``."""
    return f"{robot_root(robot_id)}/{suffix}"


def health_key(robot_id: str, process: str) -> str:
    """``rhex/<id>/health/<process>`` — where a process publishes its :class:`~runtime.messages.Health`."""
    return key(robot_id, f"health/{check_name('process name', process)}")


def alive_key(robot_id: str, process: str) -> str:
    """``rhex/<id>/alive/<process>`` — the process's liveliness token."""
    return key(robot_id, f"alive/{check_name('process name', process)}")


def all_health(robot_id: str) -> str:
    """Key expression matching every process's health."""
    return key(robot_id, "health/*")


def all_alive(robot_id: str) -> str:
    """Key expression matching every liveliness token of one robot."""
    return key(robot_id, "alive/*")


def everything(robot_id: str) -> str:
    """Key expression matching every key of one robot."""
    return key(robot_id, "**")


def process_of_alive_key(robot_id: str, full_key: str) -> str | None:
    """The process name in an ``alive/<process>`` key of this robot, or None if it is not one."""
    prefix = key(robot_id, "alive/")
    if not full_key.startswith(prefix):
        return None
    name = full_key[len(prefix) :]
    return name if _NAME.match(name) else None


Delivery = Literal["ring", "fifo"]
Congestion = Literal["drop", "block"]
Priority = Literal["real_time", "interactive_high", "data_high", "data", "data_low", "background"]


@dataclass(frozen=True)
class Stream(Generic[M]):
    """One key of the layout. ``suffix`` may contain ``{process}`` (one key per process, e.g. health).

    ``delivery``/``capacity``: what a subscriber keeps when it falls behind — ``ring`` keeps the newest
    ``capacity`` (latest wins; for state that is only useful fresh), ``fifo`` keeps up to ``capacity`` in
    order and counts overflow (for streams where every message matters to the consumer).
    ``max_age_s``: default freshness bound for consumers (None: age is not checked).
    ``express``: send at once instead of batching (latency-critical small messages).
    ``shm``: large payloads that go through zenoh shared memory when both ends share a host.
    ``congestion``: what a publisher's put does when zenoh's transmit queue for its priority is full, on its
    own session and at every router on the way: ``drop`` the message (after at most ~1 ms), or ``block``
    until there is room. Every key of the product is ``drop`` — each is a latest-wins stream, or a snapshot
    the next message repeats (docs/runtime.md, "Congestion control per key"); ``block`` exists for test
    publishers that send a burst and count every message
    (``node.publisher(dataclasses.replace(stream, congestion="block"))``).
    """

    suffix: str
    message: type[M]
    description: str
    rate_hz: float | None
    delivery: Delivery = "ring"
    capacity: int = 1
    max_age_s: float | None = None
    priority: Priority = "data"
    express: bool = False
    shm: bool = False
    congestion: Congestion = "drop"
    queryable: bool = False
    reply: type[Message] | None = None

    def key(self, robot_id: str, process: str | None = None) -> str:
        """The full key for this stream (``process`` fills ``{process}``)."""
        if "{process}" in self.suffix:
            if process is None:
                raise KeyLayoutError(f"stream {self.suffix!r} needs a process name")
            return key(robot_id, self.suffix.format(process=check_name("process name", process)))
        return key(robot_id, self.suffix)


AnyStream = Stream[Any]
"""A stream of whatever message type (tables of streams)."""

CAMERA_FRAME = Stream(
    "camera/frame",
    CameraFrame,
    "640×480 BGR camera image with capture stamp",
    30.0,
    delivery="ring",
    capacity=1,
    max_age_s=0.1,
    priority="data_high",
    shm=True,
)
BEARINGS = Stream(
    "vision/bearings",
    Bearings,
    "beacon bearings ζ₁, ζ₂, ζ₃ (rad) with status, one per frame",
    30.0,
    delivery="ring",
    capacity=1,
    max_age_s=0.1,
    priority="interactive_high",
    express=True,
)
POSE = Stream(
    "pose/estimate",
    PoseEstimate,
    "pose (x, y, θ) from the inverse camera map, or invalid with status",
    30.0,
    delivery="ring",
    capacity=1,
    max_age_s=0.15,
    priority="interactive_high",
    express=True,
)
CONTROL_STATE = Stream(
    "control/state",
    ControllerState,
    "supervisor mode, φ, ξ, σ, chosen u, goal, switches",
    30.0,
    delivery="ring",
    capacity=1,
    max_age_s=0.5,
    priority="data",
    express=False,
)
GOAL = Stream(
    "control/goal",
    Goal,
    "queryable: set the goal as a pose or a bearings snapshot; replies GoalReply",
    None,
    delivery="fifo",
    capacity=4,
    priority="interactive_high",
    queryable=True,
    reply=GoalReply,
)
GAIT_COMMAND = Stream(
    "drive/command",
    GaitCommand,
    "discrete gait speed level, turn rate, stop flag",
    30.0,
    delivery="ring",
    capacity=1,
    max_age_s=0.1,
    priority="real_time",
    express=True,
)
DRIVER_STATUS = Stream(
    "drive/status",
    DriverStatus,
    "driver state, faults, what was last sent on CAN, heartbeat age",
    10.0,
    delivery="ring",
    capacity=1,
    max_age_s=0.5,
    priority="interactive_high",
    express=True,
)
SIM_TRUTH = Stream(
    "sim/truth",
    SimTruth,
    "simulated true pose, pitch, beacon visibility (tests and telemetry only)",
    30.0,
    delivery="fifo",
    capacity=64,
    priority="data_low",
)
HEALTH = Stream(
    "health/{process}",
    Health,
    "process state, counters, last error, loop age",
    1.0,
    delivery="fifo",
    capacity=64,
    priority="data_low",
)

STREAMS: tuple[AnyStream, ...] = (
    CAMERA_FRAME,
    BEARINGS,
    POSE,
    CONTROL_STATE,
    GOAL,
    GAIT_COMMAND,
    DRIVER_STATUS,
    SIM_TRUTH,
    HEALTH,
)


@dataclass(frozen=True)
class ProcessIO:
    """A process's declared outputs and inputs. Each also publishes HEALTH and holds ``alive/<name>``.

    ``queries``: queryables it calls; ``serves``: queryables it declares; ``subscribes_all``: a wildcard
    subscriber to every key (telemetry, echo).
    """

    description: str
    publishes: tuple[AnyStream, ...] = ()
    subscribes: tuple[AnyStream, ...] = ()
    serves: tuple[AnyStream, ...] = ()
    queries: tuple[AnyStream, ...] = ()
    subscribes_all: bool = False
    watches_alive: bool = False
    outputs: tuple[AnyStream, ...] = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "outputs", (*self.publishes, HEALTH))


PROCESSES: dict[str, ProcessIO] = {
    "router": ProcessIO("zenoh router; every other process is its client"),
    "capture": ProcessIO(
        "camera (V4L2, replay, IIDC, or the simulated camera rendering sim/truth) → frames",
        publishes=(CAMERA_FRAME,),
        subscribes=(SIM_TRUTH,),  # only with source = "sim"
    ),
    "vision": ProcessIO("frames → beacon bearings", publishes=(BEARINGS,), subscribes=(CAMERA_FRAME,)),
    "pose": ProcessIO("bearings → pose (inverse camera map)", publishes=(POSE,), subscribes=(BEARINGS,)),
    "supervisor": ProcessIO(
        "hybrid controller and supervisory state machine → gait commands",
        publishes=(CONTROL_STATE, GAIT_COMMAND),
        subscribes=(POSE, BEARINGS, DRIVER_STATUS),
        serves=(GOAL,),
        watches_alive=True,
    ),
    "driver": ProcessIO(
        "gait commands → CAN frames; deadman; motor-stack status",
        publishes=(DRIVER_STATUS,),
        subscribes=(GAIT_COMMAND,),
        watches_alive=True,
    ),
    "sim_robot": ProcessIO(
        "simulated RHex on the CAN bus (the motor-stack twin); publishes the true pose",
        publishes=(SIM_TRUTH,),
    ),
    "telemetry": ProcessIO("everything → Rerun", subscribes_all=True, watches_alive=True),
    "goal": ProcessIO("operator tool: set the supervisor's goal", queries=(GOAL,)),
}
"""Process name → declared I/O. In simulation ``capture`` (source "sim") renders frames from ``sim/truth``."""


def publishers_of(stream: AnyStream) -> list[str]:
    """Names of the processes that publish ``stream`` (or serve it, for queryables)."""
    return [n for n, p in PROCESSES.items() if stream in p.outputs or stream in p.serves]


def subscribers_of(stream: AnyStream) -> list[str]:
    """Names of the processes that consume ``stream`` explicitly (wildcard subscribers are listed apart)."""
    return [n for n, p in PROCESSES.items() if stream in p.subscribes or stream in p.queries]


def key_table(robot_id: str = "<robot_id>") -> str:
    """The Markdown table of docs/runtime.md: key, message, publisher, subscribers, rate, delivery."""
    wildcard = [n for n, p in PROCESSES.items() if p.subscribes_all]
    rows = [
        "| key | message | publisher | subscribers | rate | delivery (subscriber) | QoS |",
        "|---|---|---|---|---|---|---|",
    ]
    for s in STREAMS:
        k = f"{ROOT}/{robot_id}/{s.suffix.replace('{process}', '<process>')}"
        msg = tag_of(s.message) + (f" → {tag_of(s.reply)}" if s.reply else "")
        pubs = ", ".join(publishers_of(s)) if s is not HEALTH else "every process"
        subs = ", ".join(subscribers_of(s) + ([] if s.queryable else [f"{w} (all)" for w in wildcard]))
        rate = "on request" if s.rate_hz is None else f"{s.rate_hz:g} Hz"
        delivery = "queryable" if s.queryable else f"{s.delivery}({s.capacity})"
        if s.max_age_s is not None:
            delivery += f", max age {s.max_age_s * 1000:g} ms"
        qos = s.priority + (", express" if s.express else "") + (", shared memory" if s.shm else "")
        rows.append(f"| `{k}` | {msg} | {pubs} | {subs} | {rate} | {delivery} | {qos} |")
    rows.append(
        f"| `{ROOT}/{robot_id}/alive/<process>` | liveliness token | every process | "
        + ", ".join(n for n, p in PROCESSES.items() if p.watches_alive)
        + " | on change | liveliness | — |"
    )
    return "\n".join(rows)


def main() -> int:
    """Print the key table (``python -m runtime.keys``)."""
    sys.stdout.write(key_table() + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
