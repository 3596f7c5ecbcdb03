"""Child processes with their own notify socket, on a hermetic loopback network.

Readiness is an event, not a sleep: every child gets its own ``NOTIFY_SOCKET`` and :meth:`Child.wait_ready`
waits for its ``READY=1``. Every wait is bounded and raises :class:`HarnessError` (an AssertionError, so a
test reports a failure) naming the child and the tail of its stderr.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from runtime.launch.children import stop_process

READY_TIMEOUT_S = 15.0
STOP_TIMEOUT_S = 10.0


class HarnessError(AssertionError):
    """A bounded wait ran out or a process misbehaved (an AssertionError, so pytest reports a failure)."""


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def hermetic_config_text(port: int, robot_id: str = "test", extra: str = "", *, router_listen: Sequence[str] = (),
                         router_connect: Sequence[str] = ()) -> str:
    """A robot.toml for a hermetic network on tcp/127.0.0.1:<port> (no multicast, short leases and health); the
    router also listens on ``router_listen`` and connects to ``router_connect`` (endpoints)."""
    listen = json.dumps([f"tcp/127.0.0.1:{port}", *router_listen])
    connect = f"connect = {json.dumps(list(router_connect))}" if router_connect else ""
    return f"""
[robot]
id = "{robot_id}"

[zenoh]
mode = "client"
connect = ["tcp/127.0.0.1:{port}"]
multicast_scouting = false
lease_s = 1.0
connect_timeout_s = 10.0
retry_initial_s = 0.05
retry_max_s = 0.25

[router]
listen = {listen}
{connect}

[runtime]
health_period_s = 0.2
stall_timeout_s = 0.5
{extra}
"""


class NotifySocket:
    """A datagram socket standing in for systemd's NOTIFY_SOCKET; collects what a child sends."""

    def __init__(self) -> None:
        self._dir = tempfile.mkdtemp(prefix="rhx-notify-")  # short path: AF_UNIX paths are ≤ 107 bytes
        self.path = os.path.join(self._dir, "notify.sock")
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._sock.bind(self.path)
        self.messages: list[str] = []

    def wait_for(self, assignment: str, timeout_s: float) -> float:
        """Block until a datagram containing the line ``assignment`` arrives; return the monotonic time."""
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise TimeoutError(f"no {assignment!r} within {timeout_s} s (got {self.messages!r})")
            self._sock.settimeout(remaining)
            try:
                data = self._sock.recv(4096).decode()
            except TimeoutError:
                continue
            self.messages.append(data)
            if assignment in data.splitlines():
                return time.monotonic()

    def drain(self) -> list[str]:
        """Everything received so far without waiting."""
        self._sock.settimeout(0.0)
        with contextlib.suppress(BlockingIOError, TimeoutError):
            while True:
                self.messages.append(self._sock.recv(4096).decode())
        return self.messages

    def close(self) -> None:
        self._sock.close()
        shutil.rmtree(self._dir, ignore_errors=True)


@dataclass
class Child:
    """A child process, with its stdout and stderr captured to files and its own notify socket."""

    name: str
    argv: list[str]
    proc: subprocess.Popen[bytes]
    stderr_path: Path
    notify: NotifySocket
    stdout_path: Path

    @property
    def pid(self) -> int:
        return self.proc.pid

    def wait_ready(self, timeout_s: float = READY_TIMEOUT_S) -> float:
        """Wait for READY=1; HarnessError with the child's stderr if it exits or times out first."""
        try:
            return self.notify.wait_for("READY=1", timeout_s)
        except TimeoutError:
            rc = self.proc.poll()
            raise HarnessError(
                f"{self.name} not ready within {timeout_s} s (exit code {rc}):\n{self.stderr()}"
            ) from None

    def stderr(self) -> str:
        return self.stderr_path.read_text(errors="replace") if self.stderr_path.exists() else ""

    def stdout(self) -> str:
        return self.stdout_path.read_text(errors="replace") if self.stdout_path.exists() else ""

    def log_events(self) -> list[dict[str, Any]]:
        """The child's JSON log lines (non-JSON lines are skipped)."""
        out = []
        for line in self.stderr().splitlines():
            with contextlib.suppress(json.JSONDecodeError):
                out.append(json.loads(line))
        return out

    def signal(self, signum: int) -> None:
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signum)

    def wait(self, timeout_s: float = STOP_TIMEOUT_S) -> int:
        """Exit code, waiting at most ``timeout_s`` (HarnessError on timeout; the child is then killed)."""
        try:
            return self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.kill()
            raise HarnessError(f"{self.name} did not exit within {timeout_s} s:\n{self.stderr()}") from None

    def kill(self) -> None:
        """SIGKILL by PID and reap."""
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.proc.wait(timeout=5.0)

    def stop(self, timeout_s: float = STOP_TIMEOUT_S) -> int | None:
        """SIGTERM, then SIGKILL after ``timeout_s``; the exit code (negative: the signal that ended it)."""
        return stop_process(self.proc, timeout_s)


def start_process(
    name: str,
    args: Sequence[str],
    workdir: Path,
    *,
    module: str = "runtime.cli",
    prefix: Sequence[str] = (),
    env: dict[str, str] | None = None,
    cwd: Path | None = None,
) -> Child:
    """``[*prefix] python -m <module> <args...>`` with its own NOTIFY_SOCKET; stdout and stderr go to numbered
    files in ``workdir``. ``prefix`` is an argv prefix that execs (``nsenter --net=...``), so the PID is the
    Python process's."""
    notify = NotifySocket()
    child_env = {k: v for k, v in os.environ.items() if k not in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID")}
    child_env.update({"NOTIFY_SOCKET": notify.path, "PYTHONUNBUFFERED": "1", "RUST_LOG": "off"})
    child_env.update(env or {})
    index = len(list(workdir.glob(f"{name}.*.stderr")))
    stderr_path = workdir / f"{name}.{index}.stderr"
    stdout_path = stderr_path.with_suffix(".stdout")
    argv = [*prefix, sys.executable, "-m", module, *args]
    with open(stderr_path, "wb") as err, open(stdout_path, "wb") as out:
        proc = subprocess.Popen(argv, cwd=cwd, env=child_env, stdout=out, stderr=err, stdin=subprocess.DEVNULL)
    return Child(name, argv, proc, stderr_path, notify, stdout_path)
