"""The latency benchmark's pure parts: matching commands to CAN frames, percentiles, clocks, scheduling logs."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from bench.runtime_latency import match_can, percentile, realtime_minus_monotonic_ns, scheduling_of

MS = 1_000_000


def test_each_changed_command_is_matched_with_the_first_frame_carrying_its_values() -> None:
    # (stamp_ns, frame_stamp_ns, speed_mmps, turn_mradps, stop)
    commands = [
        (10 * MS, 1, 100, 0, False),
        (20 * MS, 2, 100, 0, False),  # unchanged: a refresh, not a sample
        (30 * MS, 3, 200, 50, False),
        (40 * MS, 4, 0, 0, True),  # a stop is not a latency sample
        (50 * MS, None, 300, 0, False),  # no frame behind it
        (60 * MS, 6, 100, 0, False),
    ]
    # (received_ns, mode, speed, turn): a stale refresh of the old value precedes each new one
    frames = [
        (9 * MS, 1, 100, 0),  # before the command: cannot be its frame
        (12 * MS, 1, 100, 0),
        (31 * MS, 1, 100, 0),
        (33 * MS, 1, 200, 50),
        (62 * MS, 1, 100, 0),
    ]
    assert match_can(commands, frames) == {1: 12 * MS, 3: 33 * MS, 6: 62 * MS}


def test_a_command_never_seen_on_the_bus_within_200_ms_is_not_matched() -> None:
    commands = [(0, 1, 100, 0, False)]
    assert match_can(commands, [(201 * MS, 1, 100, 0)]) == {}
    assert match_can(commands, [(199 * MS, 1, 100, 0)]) == {1: 199 * MS}


def test_percentile_interpolates_between_order_statistics() -> None:
    values = [float(v) for v in range(1, 101)]  # 1..100
    assert percentile(values, 0.5) == pytest.approx(50.5)
    assert percentile(values, 0.99) == pytest.approx(99.01)
    assert percentile([3.0], 0.99) == 3.0
    assert percentile([], 0.5) != percentile([], 0.5)  # NaN for no samples


def test_the_clock_offset_maps_wall_stamps_to_monotonic_ones() -> None:
    offset = realtime_minus_monotonic_ns()
    now_mono = time.monotonic_ns()
    mapped = time.time_ns() - offset
    assert abs(mapped - now_mono) < 50 * MS  # the two clocks, read moments apart, agree through the offset


def test_scheduling_is_read_from_the_processes_session_lines(tmp_path: Path) -> None:
    def line(process: str, **fields: str) -> str:
        return json.dumps({"process": process, "event": "session open", **fields})

    (tmp_path / "router.log").write_text(
        line("router", scheduling="fifo 20", cpu_latency="cpu_dma_latency 0 us") + "\nnot json\n"
    )
    (tmp_path / "vision.log").write_text(line("vision", scheduling="fifo 20", cpu_latency="cpu_dma_latency off"))
    (tmp_path / "telemetry.log").write_text(json.dumps({"process": "telemetry", "event": "ready"}))
    assert scheduling_of(tmp_path) == {"router": "fifo 20 + cpu_dma_latency 0 us", "vision": "fifo 20"}
