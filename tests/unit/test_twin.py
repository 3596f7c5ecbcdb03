"""The lockstep twin (runtime/twin.py) and the stack campaign over it (runtime/stack_campaign.py)."""

from __future__ import annotations

import json
import math
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest

from runtime.config import load_config
from runtime.stack_campaign import StackSpec, plan_starts, run_stack, shortest_paths, summarise, write
from runtime.twin import BearingsCamera, Disturbances, Latencies, Twin, run_twin
from vision.pipeline import Status

CFG = load_config(None, [])


def test_from_inside_q_reaches_the_goal_with_default_disturbances() -> None:
    r = run_twin(CFG, (0.4, -2.4, 0.15), seed=1)
    o = r.outcome
    assert o.reached and o.done and o.stopped_by == "done"
    assert o.final_position_error_m is not None and o.final_position_error_m < 0.045
    assert not o.visibility_lost and o.emergencies == 0
    assert o.start == pytest.approx([0.4, -2.4, 0.15])
    assert r.frames > 100 and r.commands > 100 and r.can_frames > 100
    assert r.rejected == {}  # nothing arrived stale or out of order on the simulated clock


def test_a_run_is_a_deterministic_function_of_its_seed() -> None:
    a = run_twin(CFG, (-0.083, -1.93, 0.308), seed=7, record_path=True)
    b = run_twin(CFG, (-0.083, -1.93, 0.308), seed=7, record_path=True)
    c = run_twin(CFG, (-0.083, -1.93, 0.308), seed=8, record_path=True)
    assert asdict(a.outcome) == asdict(b.outcome) and a.path == b.path
    assert a.path != c.path  # the disturbances do depend on the seed


def test_from_outside_q_searches_then_reaches_the_goal() -> None:
    o = run_twin(CFG, (-1.0, -3.0, 0.3), seed=2).outcome
    assert o.reached and o.tried[0] == "BEACONS_RIGHT" and o.search_s > 0 and not o.visibility_lost
    far = run_twin(CFG, (0.0, -4.3, 0.1), seed=2).outcome
    assert far.reached and far.tried[0] == "TOO_FAR"


def test_nothing_in_view_ends_with_the_precise_failure() -> None:
    """Facing away from the landmark with a search bound below a full turn: FAILED, naming what was not seen."""
    cfg = load_config(None, ["supervisor.search_max_turn_rad=1.0"])
    o = run_twin(cfg, (0.0, -2.0, math.pi), seed=0, duration_s=30).outcome
    assert o.stopped_by == "failed" and not o.reached
    assert o.never_seen == [1, 2, 3] and o.tried == ["NOTHING_SEEN"] and "no beacon seen" in (o.failure or "")


def test_without_disturbances_and_latency_jitter_the_twin_still_closes_the_loop() -> None:
    o = run_twin(CFG, (0.2, -2.8, 0.1), seed=0, disturbances=Disturbances.none(),
                 latencies=Latencies(jitter_s=0.0)).outcome  # fmt: skip
    assert o.reached


def test_pixel_level_runs_the_renderer_and_the_vision_pipeline() -> None:
    twin = Twin(CFG, (-0.083, -1.93, 0.308), level="pixels", seed=1)
    assert twin.pipeline is not None and twin.renderer is not None
    o = twin.run(30.0).outcome
    assert o.reached and o.tried and o.tried[0] == "BEACONS_RIGHT"


def test_bearings_camera_statuses() -> None:
    cam = BearingsCamera(CFG)
    rng = np.random.default_rng(0)
    ok = cam.observe((0.0, -1.6, 0.0), 0.0, 0.0, 0.0, rng)
    assert ok.status is Status.OK and ok.zeta is not None
    partial = cam.observe((-1.0, -3.0, 0.3), 0.0, 0.0, 0.0, rng)
    assert partial.status is Status.MISSING_BEACON and not math.isnan(partial.seen_zeta[0])
    assert math.isnan(partial.seen_zeta[1]) and math.isnan(partial.seen_zeta[2])
    merged = cam.observe((3.9, -0.35, 1.481), 0.0, 0.0, 0.0, rng)  # facing the landmark nearly along its line
    assert merged.status is Status.MERGED
    noisy = cam.observe((0.0, -1.6, 0.0), 0.0, 0.0, math.radians(0.05), np.random.default_rng(1))
    assert noisy.zeta is not None and 0 < np.abs(noisy.zeta - ok.zeta).max() < math.radians(0.3)


def facing_b2_from_b3(d: float) -> tuple[float, float, float]:
    """A pose ``d`` m from beacon 3 (0.5, 0), on the goal's side, facing the middle beacon."""
    p = np.array([0.5, 0.0]) + d * np.array([0.6, -0.8])
    f = -p / np.linalg.norm(p)
    return (float(p[0]), float(p[1]), math.atan2(-f[0], f[1]))


@pytest.mark.parametrize(("d", "pitch"), [(0.6, 0.0), (0.65, 0.03), (0.7, 0.03), (0.9, 0.0)])
def test_bearings_camera_refuses_a_beacon_past_the_top_or_bottom_row_as_vision_does(d: float, pitch: float) -> None:
    """Within ~0.65 m of an outer beacon its near rim reaches past the image's top or bottom row: the pipeline
    says AT_IMAGE_EDGE on the rendered frame, and the bearings level must say the same (it said OK)."""
    from sim_backend.render import Disturbance

    twin = Twin(CFG, (0.0, -1.6, 0.0), level="pixels", seed=1)
    assert twin.renderer is not None and twin.pipeline is not None
    q = facing_b2_from_b3(d)
    rendered = twin.pipeline(twin.renderer.render(q, Disturbance(pitch_rad=pitch), seed=3).image).status
    model = BearingsCamera(CFG).observe(q, pitch, 0.0, 0.0, np.random.default_rng(0)).status
    assert model is rendered
    assert (rendered is Status.AT_IMAGE_EDGE) == (d < 0.69)


def test_bad_arguments_are_refused_naming_them() -> None:
    with pytest.raises(ValueError, match="level"):
        Twin(CFG, (0.0, -2.0, 0.0), level="photons")
    with pytest.raises(ValueError, match="frame_drop_prob"):
        Disturbances(frame_drop_prob=1.5)
    with pytest.raises(ValueError, match="starts"):
        StackSpec(runs=1, seed=0, starts="no-such-region")
    with pytest.raises(ValueError, match="runs"):
        StackSpec(runs=0, seed=0)


def test_a_start_file_with_an_implausible_start_is_a_one_line_error(tmp_path: Path) -> None:
    good = tmp_path / "starts.txt"
    good.write_text("# x y theta\n0.5 -2.0 0.1\n-1.0, -3.0, 0.2\n")
    assert plan_starts(StackSpec(runs=2, seed=0, starts=str(good)), CFG) == [(0.5, -2.0, 0.1), (-1.0, -3.0, 0.2)]
    far = tmp_path / "far.txt"
    far.write_text("0.5 -2.0 0.1\n120 -300 0\n")  # cm instead of m
    with pytest.raises(ValueError, match=r"start 2 .* m from the landmark, beyond every region"):
        plan_starts(StackSpec(runs=2, seed=0, starts=str(far)), CFG)
    bad = tmp_path / "bad.txt"
    bad.write_text("0.5 -2.0\n")
    with pytest.raises(ValueError, match=r"bad.txt:1: expected three finite numbers"):
        plan_starts(StackSpec(runs=1, seed=0, starts=str(bad)), CFG)


def test_uniform_q_starts_are_inside_q_and_reproducible() -> None:
    spec = StackSpec(runs=20, seed=4)
    a, b = plan_starts(spec, CFG), plan_starts(spec, CFG)
    assert a == b and len(a) == 20
    from runtime.processes.supervisor import plan_for

    nav = plan_for(CFG, pose=tuple(CFG.supervisor.goal)).nav
    assert nav.inside(np.asarray(a)).all()


def test_stack_campaign_is_identical_whatever_the_jobs(tmp_path: Path) -> None:
    starts = tmp_path / "starts.txt"
    starts.write_text("# x y theta\n-0.083 -1.93 0.308\n0.3, -2.0, 0.1\n")
    spec = StackSpec(runs=2, seed=5, starts=str(starts), duration_s=60.0)
    one = run_stack(spec, jobs=1, shortest=False)
    two = run_stack(spec, jobs=2, shortest=False)
    strip = [{k: v for k, v in r.items() if k != "wall_s"} for r in one]
    assert strip == [{k: v for k, v in r.items() if k != "wall_s"} for r in two]
    files = write(one, spec, tmp_path / "out", "test")
    summary = json.loads(files[1].read_text())
    written = {"command": "test", "machine": summary["machine"], "software": summary["software"]}
    assert summary == json.loads(json.dumps({**summarise(one, spec), **written}))
    # the versions the figures depend on, and the checkout's revision when run from one
    assert summary["software"]["numpy"] == np.__version__ and summary["software"]["rhex-servo"]
    assert "git_revision" in summary["software"]
    assert summary["runs"] == 2 and sum(summary["counts"].values()) == 2
    lines = files[0].read_text().splitlines()
    assert [json.loads(x)["start"] for x in lines] == [[-0.083, -1.93, 0.308], [0.3, -2.0, 0.1]]


def test_the_shortest_visible_path_column() -> None:
    """Inside Q: the planar infimum, never below the straight distance; outside Q: None (no visible path)."""
    inside, outside = (0.3, -1.6, 0.0), (0.0, -1.6, 1.2)
    best = shortest_paths(CFG, [inside, outside])
    assert best[1] is None
    assert best[0] is not None and 0.3 <= best[0] < 2.0  # sideways by 0.3 m costs far more than 0.3 m


def test_a_twin_recording_replays_identically_through_the_same_cores(tmp_path: Path) -> None:
    """The twin writes the graph's recording format; replaying it through the supervisor's and pose's cores
    gives back every recorded output bit for bit (one implementation of each decision)."""
    from runtime.recording import read_recording
    from runtime.replay import replay
    from runtime.twin import record_twin

    path = tmp_path / "twin.mcap"
    run = record_twin(CFG, (-0.083, -1.93, 0.308), str(path), seed=3, duration_s=40.0)
    assert run.outcome.reached
    rec = read_recording(path)
    counts = rec.validate()
    assert rec.provenance["clock"] == "simulated" and rec.provenance["twin"]["seed"] == 3
    assert sum(n for k, n in counts.items() if k.endswith("drive/command")) == run.commands
    results = {r.process: r for r in replay(rec)}
    assert results["supervisor"].identical and results["supervisor"].compared == 2 * run.commands
    assert results["pose"].identical and results["pose"].compared > 100
