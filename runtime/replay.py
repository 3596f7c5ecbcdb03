"""``rhex-servo replay RUN.mcap``: re-run the recorded processes' cores on the recorded inputs, compare outputs.

A flight recording (``up --record RUN.mcap``, ``docs/recording.md``) holds every message the graph published,
with the configuration the run used (its provenance). Replay feeds the *same* cores the processes run with
those inputs, in recorded order, and compares what they produce with what was recorded, field by field:

* **supervisor** — :class:`~control.supervisor_core.SupervisorCore`. Each recorded ControllerState names
  what its step had: the clock reading (``step_ns``), the pose it used (``pose_seq``) and the newest bearings
  it had taken in (``bearings_seq``); the goal is adopted at the step whose ControllerState first shows it.
  Outputs: the ControllerState and the GaitCommand of every step. Bit-exact on the same machine and version.
* **pose** — :func:`~control.pose_estimate.estimate` on the Bearings each PoseEstimate names, with the
  estimate's own stamp as the clock (the process read its clock a few µs earlier: a verdict of STALE_BEARINGS
  right at the age limit can differ, and is then reported as a divergence).

* **vision** — the vision pipeline (``vision.pipeline.BeaconPipeline`` as ``wiring.beacon_pipeline`` builds it,
  then ``vision.report.bearings_fields``) on every recorded camera frame whose Bearings is in the recording
  (the recorder keeps one frame in 30, ``MCAP_FRAMES_POLICY``, so vision is replayed on those; a STALE_FRAME
  Bearings, the loop's timeout, names the last frame seen and is not that frame's result). Statuses and
  integers must be equal, floats within :data:`VISION_TOLERANCE` (the largest difference is reported); on the
  same machine and OpenCV version they are identical.

Nothing is published: a replay computes and compares only, so its commands cannot reach any bus.

The result per process: steps compared, whether all are identical, and the first divergence (time since the
recording started, key, field, recorded and replayed value).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import msgspec

from control.goal import GoalRefusedError
from control.pose_estimate import estimate
from runtime import keys
from runtime.config import RobotConfig
from runtime.messages import Bearings, CameraFrame, ControllerState, GaitCommand, Message, PoseEstimate
from runtime.processes import wiring
from runtime.processes.supervisor import core_for
from runtime.recording import Recording, RecordingError

PROCESSES = ("supervisor", "pose", "vision")
VISION_TOLERANCE = 1e-6
"""Bearings (rad), roll (rad) and centroids (px) of a replayed frame may differ from the recorded ones by this
much (another OpenCV build may round differently); everything else must be equal."""
HEADER = frozenset({"source", "seq", "stamp_ns", "epoch_ns", "version"})


class ReplayError(RecordingError):
    """The recording cannot be replayed (one line naming why)."""


@dataclass(frozen=True)
class Divergence:
    t_s: float
    key: str
    field: str
    recorded: Any
    replayed: Any


@dataclass
class StreamResult:
    process: str
    compared: int = 0
    divergent: int = 0
    first: Divergence | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def identical(self) -> bool:
        return self.divergent == 0 and self.compared > 0

    def to_json(self) -> dict[str, Any]:
        return {
            "process": self.process,
            "compared": self.compared,
            "identical": self.identical,
            "divergent": self.divergent,
            "first_divergence": None if self.first is None else self.first.__dict__,
            "notes": self.notes,
        }


def config_of(recording: Recording) -> RobotConfig:
    """The configuration the run used, from the provenance (``configs.graph``)."""
    graph = (recording.provenance.get("configs") or {}).get("graph")
    if not isinstance(graph, dict):
        raise ReplayError(f"{recording.path}: no configuration in the provenance (configs.graph): not from `up`")
    try:
        return msgspec.convert(graph, RobotConfig)
    except (msgspec.ValidationError, ValueError) as e:
        raise ReplayError(f"{recording.path}: the recorded configuration does not load here: {e}") from None


def _same(a: Any, b: Any) -> bool:
    """Exact equality (floats bit for bit: recordings keep the shortest repr that round-trips)."""
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return bool(a == b)


def compare(recorded: Message, replayed: dict[str, Any]) -> tuple[str, Any, Any] | None:
    """The first payload field (declaration order) where ``recorded`` and ``replayed`` differ, else None."""
    for name in recorded.__struct_fields__:
        if name in HEADER:
            continue
        a, b = getattr(recorded, name), replayed.get(name)
        if not _same(a, b):
            return name, a, b
    return None


class _Collected:
    def __init__(self, messages: Iterable[tuple[str, Message]]) -> None:
        self.states: list[ControllerState] = []
        self.commands: list[GaitCommand] = []
        self.poses: list[PoseEstimate] = []
        self.bearings: dict[int, Bearings] = {}
        self.frames: list[CameraFrame] = []
        for _key, m in messages:
            if isinstance(m, ControllerState) and m.source == "supervisor":
                self.states.append(m)
            elif isinstance(m, GaitCommand) and m.source == "supervisor":
                self.commands.append(m)
            elif isinstance(m, PoseEstimate) and m.source == "pose":
                self.poses.append(m)
            elif isinstance(m, Bearings) and m.source == "vision":
                self.bearings[m.seq] = m
            elif isinstance(m, CameraFrame) and m.source == "capture":
                self.frames.append(m)
        for seq_list in (self.states, self.commands, self.poses):
            seq_list.sort(key=lambda x: (x.epoch_ns, x.seq))
        self.pose_by_seq = {p.seq: p for p in self.poses}


def _gaps(seqs: list[int]) -> list[int]:
    have = set(seqs)
    return [s for s in range(min(seqs), max(seqs) + 1) if s not in have] if seqs else []


def replay_supervisor(c: _Collected, cfg: RobotConfig, t0_ns: int, robot_id: str,
                      window: tuple[float, float]) -> StreamResult:  # fmt: skip
    out = StreamResult("supervisor")
    if not c.states:
        out.notes.append("no ControllerState from the supervisor in the recording")
        return out
    if len({s.epoch_ns for s in c.states}) > 1:
        out.notes.append("the supervisor restarted during the recording: replaying its first run only")
    epoch = c.states[0].epoch_ns
    states = [s for s in c.states if s.epoch_ns == epoch]
    commands = [m for m in c.commands if m.epoch_ns == epoch]
    missing = _gaps([s.seq for s in states]) + _gaps([m.seq for m in commands])
    if missing or (states and states[0].seq != 0):
        out.notes.append(f"the recording lost supervisor messages (seq {missing[:5]}…): compared what is there")
    by_seq = {m.seq: m for m in commands}
    core = core_for(cfg, paths="manual")  # the short controller's paths: attached where the recording says
    goal: tuple[float, float, float] | None = None
    fed = -1
    state_key, cmd_key = keys.CONTROL_STATE.key(robot_id), keys.GAIT_COMMAND.key(robot_id)
    for st in states:
        if st.step_ns is None:
            out.notes.append("ControllerState without step_ns: recorded by an older version, cannot replay")
            return out
        if st.goal is not None and st.goal != goal:
            goal = st.goal
            try:
                core.set_plan(core.plan_goal(pose=goal))
            except GoalRefusedError as e:
                out.notes.append(f"the recorded goal {goal} does not plan here: {e}")
                return out
        if st.bearings_seq is not None:
            for seq in range(fed + 1, st.bearings_seq + 1):
                b = c.bearings.get(seq)
                if b is not None:
                    core.add_bearings(b)
            fed = max(fed, st.bearings_seq)
        if (st.paths_built or st.planner) and not core.paths_built:
            core.attach_paths()  # (a recording of an older version says only `planner`)
        while st.path_answers > core.path_answers and core.answer_query():
            pass  # the path queries the recording had answered by this step
        pose = c.pose_by_seq.get(st.pose_seq) if st.pose_seq is not None else None
        step = core.step(pose, st.step_ns)
        t = (st.step_ns - t0_ns) / 1e9
        if not window[0] <= t <= window[1]:
            continue
        for key, recorded, replayed in ((state_key, st, step.state), (cmd_key, by_seq.get(st.seq), step.command)):
            if recorded is None:
                continue
            out.compared += 1
            diff = compare(recorded, replayed)
            if diff is not None:
                out.divergent += 1
                if out.first is None:
                    out.first = Divergence(round(t, 6), key, diff[0], diff[1], diff[2])
    return out


def replay_pose(c: _Collected, cfg: RobotConfig, t0_ns: int, robot_id: str,
                window: tuple[float, float]) -> StreamResult:  # fmt: skip
    out = StreamResult("pose")
    landmark = wiring.landmark(cfg)
    key = keys.POSE.key(robot_id)
    for p in c.poses:
        t = (p.stamp_ns - t0_ns) / 1e9
        if not window[0] <= t <= window[1]:
            continue
        b = c.bearings.get(p.bearings_seq)
        if b is None or b.stamp_ns != p.bearings_stamp_ns:
            continue  # its input is not in the recording (or belongs to another run of vision)
        out.compared += 1
        diff = compare(p, estimate(b, landmark, p.stamp_ns, cfg.pose.max_bearings_age_s))
        if diff is not None:
            out.divergent += 1
            if out.first is None:
                out.first = Divergence(round(t, 6), key, diff[0], diff[1], diff[2])
    if out.compared == 0:
        out.notes.append("no PoseEstimate whose Bearings are in the recording")
    return out


def _close(a: Any, b: Any, tol: float) -> tuple[bool, float]:
    """(equal within ``tol`` for floats, exactly otherwise; the largest float difference seen)."""
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        if len(a) != len(b):
            return False, math.inf
        worst = 0.0
        for x, y in zip(a, b, strict=True):
            ok, d = _close(x, y, tol)
            worst = max(worst, d)
            if not ok:
                return False, worst
        return True, worst
    if isinstance(a, float) and isinstance(b, float):
        d = abs(a - b) if math.isfinite(a) and math.isfinite(b) else (0.0 if a == b else math.inf)
        return d <= tol, d
    return bool(a == b), 0.0


def replay_vision(c: _Collected, cfg: RobotConfig, t0_ns: int, robot_id: str,
                  window: tuple[float, float]) -> StreamResult:  # fmt: skip
    import numpy as np

    from vision.report import STALE_FRAME, bearings_fields

    out = StreamResult("vision")
    # a STALE_FRAME Bearings is the loop's timeout (no fresh frame), not a frame's result: it names the last
    # frame seen, and must not stand in for that frame's own Bearings
    by_frame = {(b.frame_seq, b.frame_stamp_ns): b for b in c.bearings.values() if b.status != STALE_FRAME}
    found = [(f, by_frame.get((f.seq, f.capture_stamp_ns))) for f in c.frames]
    pairs = [(f, b) for f, b in found if b is not None]
    if not pairs:
        out.notes.append("no camera frame whose Bearings is in the recording (frames policy 'none'?)")
        return out
    pipeline, _, _ = wiring.beacon_pipeline(cfg)
    key = keys.BEARINGS.key(robot_id)
    worst = 0.0
    for frame, recorded in pairs:
        t = (recorded.stamp_ns - t0_ns) / 1e9
        if not window[0] <= t <= window[1]:
            continue
        image = np.frombuffer(frame.data, dtype=np.uint8).reshape(frame.height, frame.width, 3)
        fields = bearings_fields(pipeline(image), frame.seq, frame.capture_stamp_ns, replayed=frame.replayed)
        out.compared += 1
        for name in recorded.__struct_fields__:
            if name in HEADER:
                continue
            ok, d = _close(getattr(recorded, name), fields.get(name), VISION_TOLERANCE)
            worst = max(worst, d) if math.isfinite(d) else worst
            if not ok:
                out.divergent += 1
                if out.first is None:
                    out.first = Divergence(round(t, 6), key, name, getattr(recorded, name), fields.get(name))
                break
    out.notes.append(f"largest difference in a float field: {worst:.3g} (tolerance {VISION_TOLERANCE:g})")
    return out


REPLAYERS = {"supervisor": replay_supervisor, "pose": replay_pose, "vision": replay_vision}


def replay(recording: Recording, processes: Iterable[str] = PROCESSES,
           window: tuple[float, float] = (-math.inf, math.inf)) -> list[StreamResult]:  # fmt: skip
    """Replay ``processes`` of a recording; ``window``: report only steps between these times (s since start)."""
    unknown = sorted(set(processes) - set(PROCESSES))
    if unknown:
        raise ReplayError(f"cannot replay {unknown}: replayable processes are {list(PROCESSES)}")
    cfg = config_of(recording)
    prov = recording.provenance
    t0 = int(prov.get("sim_t0_ns") or prov.get("started_monotonic_ns") or 0)  # a twin's clock is simulated
    collected = _Collected((m.key, m.message) for m in recording.messages())
    results = []
    for proc in processes:
        results.append(REPLAYERS[proc](collected, cfg, t0, cfg.robot.id, window))
    return results
