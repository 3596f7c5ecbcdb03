"""The children of a run: one started process each (own session, log file, SIGTERM if the launcher dies),
and the group process that runs the bus processes inside a private network namespace.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from runtime import netns
from runtime.launch import table
from runtime.launch.events import Wakeups
from runtime.launch.plan import EXIT_CONFIG, EXIT_FAILED, EXIT_REACHED, ChildSpec
from runtime.logs import StructLogger, configure_logging

STOP_TIMEOUT_S = 5.0
LOG_TAIL_LINES = 15


def stop_process(proc: subprocess.Popen[Any], timeout_s: float = STOP_TIMEOUT_S,
                 kill_wait_s: float = 5.0) -> int | None:
    """SIGTERM by PID, wait ``timeout_s``, then SIGKILL and wait ``kill_wait_s``: the exit code (negative: the
    signal that ended it), None only if even SIGKILL left it unreaped (a process stuck in the kernel)."""
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.kill(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.kill(proc.pid, signal.SIGKILL)
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=kill_wait_s)
    return proc.returncode


def parent_death_prefix() -> list[str]:
    """``setpriv --pdeathsig TERM --`` (util-linux) if available: the child gets SIGTERM if the launcher dies.

    So even a launcher killed with SIGKILL leaves no process behind. Without setpriv the launcher still stops
    its children on every other way out (exit, error, SIGINT, SIGTERM)."""
    return ["setpriv", "--pdeathsig", "TERM", "--"] if shutil.which("setpriv") else []


class Child:
    """A started child process: its own session (so a terminal's SIGINT reaches only the launcher), log file,
    and SIGTERM when its parent dies (:func:`parent_death_prefix`)."""

    def __init__(self, name: str, argv: Sequence[str], log_path: Path, env: dict[str, str]) -> None:
        self.name = name
        self.argv = list(argv)
        self.log_path = log_path
        with open(log_path, "wb") as log:
            self.proc = subprocess.Popen(
                [*parent_death_prefix(), *self.argv],
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                env=env,
                start_new_session=True,
            )

    @property
    def pid(self) -> int:
        return self.proc.pid

    def poll(self) -> int | None:
        return self.proc.poll()

    def stop(self, timeout_s: float = STOP_TIMEOUT_S) -> int | None:
        """SIGTERM by PID, then SIGKILL after ``timeout_s``; the exit code (negative: killed by a signal)."""
        return stop_process(self.proc, timeout_s, timeout_s)

    def tail(self, lines: int = LOG_TAIL_LINES) -> list[str]:
        return log_tail(self.log_path, lines)


def log_tail(path: Path, lines: int = LOG_TAIL_LINES) -> list[str]:
    """The last ``lines`` lines of a log file (empty if it cannot be read)."""
    try:
        return path.read_text(errors="replace").splitlines()[-lines:]
    except OSError:
        return []


def child_env(extra: dict[str, str] | None = None) -> dict[str, str]:
    """The children's environment: ours, without systemd's notify variables (they are not units)."""
    env = {k: v for k, v in os.environ.items() if k not in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID")}
    env.update({"PYTHONUNBUFFERED": "1", "RUST_LOG": env.get("RUST_LOG", "warn")})
    env.update(extra or {})
    return env


# -- the group of processes on the bus, inside the private network namespace


GROUP_EXIT_FILE = "bus-group-exit.json"


def group_argv(run_dir: Path, specs: Iterable[ChildSpec]) -> list[str]:
    """The argv that starts the bus processes inside a fresh private network namespace."""
    spec_path = run_dir / "bus-group.json"
    spec_path.write_text(
        json.dumps({"run_dir": str(run_dir), "children": [{"name": s.name, "argv": list(s.argv)} for s in specs]})
    )
    return netns.private_netns_argv([sys.executable, "-m", "runtime.launch.children", "group", str(spec_path)])


def group_main(spec_path: str) -> int:
    """Inside the namespace: start the bus processes, stop all when one exits or on SIGTERM/SIGINT.

    Writes ``bus-group-exit.json`` ({"name", "exit_code"} of the first child that exited by itself) for the
    launcher; exits 0 when stopped by a signal, 1 when a child exited first.
    """
    configure_logging("bus-group")
    log = StructLogger("rhex.bus-group")
    spec = json.loads(Path(spec_path).read_text())
    run_dir = Path(spec["run_dir"])
    signalled: list[int] = []

    def on_signal(signum: int, _frame: Any) -> None:
        signalled.append(signum)

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    if not netns.in_private_netns():
        log.error("not inside a private network namespace", interfaces=netns.interface_names())
        return EXIT_FAILED
    wakeups = Wakeups()
    wakeups.wake_on_signals()
    children = {
        c["name"]: Child(c["name"], c["argv"], run_dir / f"{c['name']}.log", child_env()) for c in spec["children"]
    }
    for c in children.values():
        wakeups.watch_exit(c.name, c.proc)
    log.info("started", children={c.name: c.pid for c in children.values()}, interfaces=netns.interface_names())
    first: Child | None = None
    while not signalled and first is None:
        exited = wakeups.wait(None).exited
        if exited:
            first = children[exited[0]]
    wakeups.close()
    if first is not None:
        code = first.poll()
        (run_dir / GROUP_EXIT_FILE).write_text(json.dumps({"name": first.name, "exit_code": code}))
        log.error("child exited", name=first.name, exit_code=code)
    for name in table.stop_order(list(children)):  # the driver before the twin: its STOP still has a listener
        children[name].stop()
    log.info("stopped", exit_codes={c.name: c.poll() for c in children.values()})
    return EXIT_FAILED if first is not None else EXIT_REACHED


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "group":
        sys.exit(group_main(sys.argv[2]))
    sys.stderr.write("usage: python -m runtime.launch.children group SPEC.json (started by `rhex-servo up`)\n")
    sys.exit(EXIT_CONFIG)
