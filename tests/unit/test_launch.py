"""The launcher's process table and the selector its supervision loop sleeps on (runtime.launch)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace

import pytest

from runtime.cli import COMMANDS
from runtime.launch import table
from runtime.launch.events import Wakeups
from runtime.launch.plan import EXIT_NOT_UP, LaunchError
from runtime.logs import StructLogger
from runtime.sdnotify import SdNotifier


@pytest.fixture
def wakeups() -> Iterator[Wakeups]:
    w = Wakeups()
    try:
        yield w
    finally:
        w.close()


def sleeper(seconds: float) -> subprocess.Popen[bytes]:
    return subprocess.Popen([sys.executable, "-c", f"import time; time.sleep({seconds})"])


# ------------------------------------------------------------------------------------------------ the table


def test_the_table_gives_each_kind_of_run_its_processes_in_start_order() -> None:
    sim = [e.name for e in table.entries(sim=True, telemetry=False)]
    robot = [e.name for e in table.entries(sim=False, telemetry=True)]
    assert sim == ["router", "sim_robot", "capture", "driver", "vision", "pose", "supervisor"]
    assert robot == ["router", "capture", "driver", "vision", "pose", "supervisor", "telemetry"]
    assert {e.name for e in table.PROCESS_TABLE if e.on_bus} == {"sim_robot", "driver"}
    assert table.ENTRIES["capture"].sim_args == ("--source", "sim")


def test_every_process_of_the_table_is_a_rhex_servo_command() -> None:
    for e in table.PROCESS_TABLE:
        assert e.command in COMMANDS, f"{e.name}: no `rhex-servo {e.command}`"


def test_stop_order_supervisor_first_driver_before_its_motor_stack_router_last() -> None:
    names = [e.name for e in table.PROCESS_TABLE] + [table.BUS_GROUP, "something-else"]
    order = table.stop_order(names)
    assert order[0] == "supervisor"
    assert order.index("driver") < order.index("sim_robot")
    assert order.index(table.BUS_GROUP) < order.index("capture")
    assert order[-2:] == ["router", "something-else"]


# ----------------------------------------------------------------------------------------------- the events


def test_a_wait_with_nothing_happening_times_out(wakeups: Wakeups) -> None:
    t0 = time.monotonic()
    woken = wakeups.wait(0.2)
    assert time.monotonic() - t0 >= 0.19  # it did wait: a functional bound, not a speed figure
    assert woken.exited == [] and woken.notifications == []


def test_a_child_exit_wakes_the_wait(wakeups: Wakeups) -> None:
    proc = sleeper(0.3)
    wakeups.watch_exit("sleeper", proc)
    woken = wakeups.wait(30.0)
    assert woken.exited == ["sleeper"]
    assert proc.wait(5.0) == 0


def test_without_pidfds_a_thread_reports_the_exit(wakeups: Wakeups, monkeypatch: pytest.MonkeyPatch) -> None:
    def no_pidfd(pid: int) -> int:
        raise OSError("pidfd_open not supported")

    monkeypatch.setattr(os, "pidfd_open", no_pidfd)
    proc = sleeper(0.2)
    wakeups.watch_exit("sleeper", proc)
    deadline = time.monotonic() + 30.0
    exited: list[str] = []
    while not exited and time.monotonic() < deadline:
        exited = wakeups.wait(deadline - time.monotonic()).exited
    assert exited == ["sleeper"]


def test_wake_from_another_thread_ends_the_wait(wakeups: Wakeups) -> None:
    threading.Timer(0.2, wakeups.wake).start()
    t0 = time.monotonic()
    woken = wakeups.wait(30.0)
    assert time.monotonic() - t0 < 29.0 and woken.exited == []


def test_ready_on_the_notify_socket_is_reported(wakeups: Wakeups) -> None:
    notifier = SdNotifier({"NOTIFY_SOCKET": wakeups.notify_socket})
    assert notifier.ready("up")
    notifications: list[str] = []
    deadline = time.monotonic() + 30.0
    while "READY=1" not in notifications and time.monotonic() < deadline:
        notifications += wakeups.wait(deadline - time.monotonic()).notifications
    assert "READY=1" in notifications


def test_a_signal_wakes_the_wait(wakeups: Wakeups) -> None:
    got: list[int] = []
    old = signal.signal(signal.SIGUSR1, lambda signum, _frame: got.append(signum))
    try:
        wakeups.wake_on_signals()
        threading.Timer(0.2, os.kill, (os.getpid(), signal.SIGUSR1)).start()
        deadline = time.monotonic() + 30.0
        while not got and time.monotonic() < deadline:
            wakeups.wait(deadline - time.monotonic())
        assert got == [signal.SIGUSR1]
    finally:
        signal.signal(signal.SIGUSR1, old)


def test_waiting_for_a_router_that_never_says_ready_fails(wakeups: Wakeups, tmp_path: Path) -> None:
    from runtime.launcher import Launcher

    launcher = Launcher(SimpleNamespace(children=()), tmp_path, StructLogger("test"), wakeups)  # type: ignore[arg-type]
    with pytest.raises(LaunchError, match=r"router was not ready within 0\.2 s") as err:
        launcher.wait_ready("router", 0.2)
    assert err.value.exit_code == EXIT_NOT_UP


def test_a_child_that_exits_while_the_launcher_waits_is_named(wakeups: Wakeups, tmp_path: Path) -> None:
    from runtime.launch.children import Child, child_env
    from runtime.launcher import Launcher

    launcher = Launcher(SimpleNamespace(children=()), tmp_path, StructLogger("test"), wakeups)  # type: ignore[arg-type]
    child = Child("vision", [sys.executable, "-c", "import sys; print('bye'); sys.exit(3)"], tmp_path / "v.log",
                  child_env())  # fmt: skip
    launcher._started(child)
    with pytest.raises(LaunchError, match="vision exited with code 3"):
        launcher.wait_ready("router", 30.0)
    assert launcher.failed == ("vision", 3)
