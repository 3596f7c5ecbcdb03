"""A flight recording of ``up --sim --record RUN.mcap``, read back and replayed bit for bit.

One short run from a start outside Q (the search, then the approach and the fine approach), recorded by the
telemetry process as MCAP. Then: every message validates against its channel's schema and the provenance names
the run's configuration; ``rhex-servo replay`` re-runs the supervisor's and the pose process's cores on the
recorded inputs and finds them identical; a copy with one gait command altered is reported at exactly that
command; a truncated or foreign file is refused with a one-line error (exit 2).
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import msgspec
import pytest

from runtime import netns
from runtime.messages import Bearings, CameraFrame, GaitCommand
from runtime.recording import _RECORDER_FIELDS, Recorder, read_recording

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[2]
START = ("-0.083", "-1.93", "0.308")


def cli(*args: str, timeout: float = 180.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "runtime.cli", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout, stdin=subprocess.DEVNULL)  # fmt: skip


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    try:
        netns.can_test_bus_config()
    except netns.CanTestBusUnavailableError as e:
        pytest.skip(f"no cross-process CAN bus: {e}")
    path = tmp_path_factory.mktemp("replay") / "run.mcap"
    r = cli("up", "--sim", "--headless", "--duration", "40", "--start", *START, "--record", str(path))
    assert r.returncode == 0, r.stderr[-3000:]
    outcome = json.loads(r.stdout.strip().splitlines()[-1])
    assert outcome["reached"] and outcome["recording"] == str(path)
    yield path


def test_every_message_validates_and_the_provenance_names_the_run(recording: Path) -> None:
    rec = read_recording(recording)
    counts = rec.validate()
    by_suffix = {k.split("/", 2)[2]: n for k, n in counts.items()}
    for suffix in ("vision/bearings", "pose/estimate", "control/state", "drive/command", "sim/truth"):
        assert by_suffix.get(suffix, 0) > 50, (suffix, counts)
    assert by_suffix.get("camera/frame", 0) >= 1  # one frame in 30 is kept
    p = rec.provenance
    assert p["configs"]["graph"]["supervisor"]["goal"] == [0.0, -1.6, 0.0]
    assert p["schema_version"] == 1 and not p["replayed"] and p["package_version"]


def test_replay_is_identical(recording: Path) -> None:
    r = cli("replay", str(recording))
    assert r.returncode == 0, r.stdout + r.stderr
    results = {x["process"]: x for x in json.loads(r.stdout)["results"]}
    assert results["supervisor"]["identical"] and results["supervisor"]["compared"] > 200
    assert results["pose"]["identical"] and results["pose"]["compared"] > 100
    assert results["vision"]["identical"] and results["vision"]["compared"] >= 5  # the frames kept (every 30th)


def altered_copy(recording: Path, path: Path, alter: Callable[[Any], Any | None]) -> Any:
    """A copy of ``recording`` at ``path`` with the first message ``alter`` returns a replacement for replaced;
    returns that replacement (None if none was)."""
    rec = read_recording(recording)
    prov = {k: v for k, v in rec.provenance.items() if k not in _RECORDER_FIELDS}
    prov.pop("started_unix_ns", None)
    prov.pop("started_monotonic_ns", None)
    target = None
    with Recorder(path, provenance=prov, frames_policy="all") as out:
        for m in rec.messages():
            msg = m.message
            if target is None and (new := alter(msg)) is not None:
                msg = target = new
            out.record(m.key, msg, log_time_ns=m.log_time_ns)
    return target


def test_an_altered_bearing_is_found_by_replaying_vision(recording: Path, tmp_path: Path) -> None:
    rec = read_recording(recording)
    frames = {(m.message.seq, m.message.capture_stamp_ns) for m in rec.messages() if isinstance(m.message, CameraFrame)}

    def alter(msg: Any) -> Any | None:
        if isinstance(msg, Bearings) and msg.zeta is not None and (msg.frame_seq, msg.frame_stamp_ns) in frames:
            z = (msg.zeta[0] + 1e-4, msg.zeta[1], msg.zeta[2])
            return msgspec.structs.replace(msg, zeta=z, seen_zeta=z)
        return None

    altered_path = tmp_path / "altered-vision.mcap"
    target = altered_copy(recording, altered_path, alter)
    assert target is not None, "no OK bearings of a kept frame in the recording"
    r = cli("replay", str(altered_path), "--process", "vision")
    assert r.returncode == 1, r.stdout + r.stderr
    vis = json.loads(r.stdout)["results"][0]
    assert vis["divergent"] == 1 and vis["first_divergence"]["field"] == "zeta"


def test_an_altered_command_is_reported_as_the_first_divergence(recording: Path, tmp_path: Path) -> None:
    def alter(msg: Any) -> Any | None:
        # a walking command from the 120th on (one that stops cannot turn: on a loaded machine the robot may
        # be holding there)
        if isinstance(msg, GaitCommand) and msg.source == "supervisor" and msg.seq >= 120 and not msg.stop:
            return msgspec.structs.replace(msg, turn_radps=msg.turn_radps + 0.001)
        return None

    altered_path = tmp_path / "altered.mcap"
    target = altered_copy(recording, altered_path, alter)
    assert target is not None
    r = cli("replay", str(altered_path), "--process", "supervisor")
    assert r.returncode == 1, r.stdout + r.stderr
    sup = json.loads(r.stdout)["results"][0]
    first = sup["first_divergence"]
    assert sup["divergent"] == 1 and first["key"].endswith("drive/command") and first["field"] == "turn_radps"
    assert first["recorded"] == pytest.approx(target.turn_radps) and first["replayed"] == pytest.approx(
        target.turn_radps - 0.001
    )


def test_a_truncated_or_foreign_file_is_refused(recording: Path, tmp_path: Path) -> None:
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(recording.read_bytes()[: recording.stat().st_size // 2])
    foreign = tmp_path / "foreign.mcap"
    foreign.write_text("not an mcap file\n")
    for bad in (cut, foreign):
        r = cli("replay", str(bad))
        assert r.returncode == 2, r.stdout + r.stderr
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and str(bad) in lines[0], r.stderr
