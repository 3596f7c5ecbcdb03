"""runtime.scheduling: who gets SCHED_FIFO, what happens when it is refused, and that threads inherit it."""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from runtime import scheduling
from runtime.config import ConfigError, load_config


def test_only_listed_processes_get_a_priority() -> None:
    procs = ("vision", "driver")
    assert scheduling.wanted_priority("driver", 20, procs) == 20
    assert scheduling.wanted_priority("telemetry", 20, procs) == 0
    assert scheduling.wanted_priority("driver", 0, procs) == 0
    with pytest.raises(ValueError, match=r"0\.\.99"):
        scheduling.wanted_priority("driver", 100, procs)


def test_normal_priority_sets_only_the_switch_interval(monkeypatch: pytest.MonkeyPatch) -> None:
    old = sys.getswitchinterval()
    calls: list[object] = []
    monkeypatch.setattr(os, "sched_setscheduler", lambda *a: calls.append(a), raising=False)
    try:
        result = scheduling.apply("telemetry", switch_interval_s=0.002, priority=20, processes=("driver",))
        assert sys.getswitchinterval() == pytest.approx(0.002)
    finally:
        sys.setswitchinterval(old)
    assert calls == []
    assert (result.policy, result.priority, result.problem) == ("normal", 0, None)


def test_a_refused_policy_is_reported_not_raised(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*_a: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    old = sys.getswitchinterval()
    monkeypatch.setattr(os, "sched_setscheduler", refuse, raising=False)
    try:
        result = scheduling.apply("driver", switch_interval_s=0.001, priority=20, processes=("driver",))
    finally:
        sys.setswitchinterval(old)
    assert result.policy == "normal" and result.priority == 0
    assert result.problem is not None and "LimitRTPRIO" in result.problem and "20" in result.problem
    assert "wanted real-time" in result.describe()


CHILD = textwrap.dedent(
    """
    import json, os, threading
    from runtime import scheduling
    r = scheduling.apply("driver", switch_interval_s=0.001, priority=7, processes=("driver",))
    seen = {}
    def probe():
        seen["thread"] = os.sched_getscheduler(0)
        seen["thread_priority"] = os.sched_getparam(0).sched_priority
    t = threading.Thread(target=probe); t.start(); t.join()
    print(json.dumps({"policy": r.policy, "priority": r.priority, "problem": r.problem,
                      "main": os.sched_getscheduler(0), "fifo": os.SCHED_FIFO, **seen}))
    """
)


@pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="no sched_setscheduler on this platform")
def test_threads_started_afterwards_inherit_the_policy() -> None:
    """In a child process (the test runner itself must stay at normal priority): zenoh's threads, started
    after ``apply``, run SCHED_FIFO too — or, where it is not permitted, the problem is reported."""
    out = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, timeout=30, check=True)
    r = json.loads(out.stdout)
    if r["problem"] is not None:
        assert r["policy"] == "normal" and r["main"] != r["fifo"]
        pytest.skip(f"SCHED_FIFO not permitted here: {r['problem']}")
    assert (r["policy"], r["priority"]) == ("fifo", 7)
    assert r["main"] == r["fifo"] and r["thread"] == r["fifo"] and r["thread_priority"] == 7


def test_configuration_bounds_name_the_field() -> None:
    with pytest.raises(ConfigError, match=r"runtime\.realtime_priority"):
        load_config(overrides=["runtime.realtime_priority=120"])
    with pytest.raises(ConfigError, match=r"runtime\.switch_interval_s"):
        load_config(overrides=["runtime.switch_interval_s=0"])
    with pytest.raises(ConfigError, match=r"runtime\.realtime_processes"):
        load_config(overrides=['runtime.realtime_processes=["vision/x"]'])


def test_the_cpu_latency_request_is_written_and_held_by_the_router_only(tmp_path: Path) -> None:
    device = tmp_path / "cpu_dma_latency"  # a regular file stands in for the character device
    device.write_bytes(b"")
    assert scheduling.hold_cpu_latency("vision", 0, str(device)).fd is None
    assert scheduling.hold_cpu_latency("router", -1, str(device)).describe() == "cpu_dma_latency off"
    held = scheduling.hold_cpu_latency("router", 25, str(device))
    try:
        assert held.fd is not None and held.problem is None
        assert struct.unpack("=i", device.read_bytes()) == (25,)
        assert held.describe() == "cpu_dma_latency 25 us"
    finally:
        held.close()
    assert held.fd is None


def test_a_cpu_latency_request_that_cannot_be_made_is_reported(tmp_path: Path) -> None:
    missing = scheduling.hold_cpu_latency("router", 0, str(tmp_path / "absent"))
    assert missing.fd is None and missing.problem is not None and "absent" in missing.problem
    assert "not held" in missing.describe()
