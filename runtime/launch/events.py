"""What the supervision loop of ``rhex-servo up`` sleeps on: one selector, no polling.

Three kinds of event wake it:

* a child exits — each child's pidfd (Linux ≥ 5.3) becomes readable; where pidfds are not available a
  daemon thread waits on the process and wakes the loop instead;
* a signal arrives — ``signal.set_wakeup_fd`` writes to the wake pipe (the handlers only record it);
* a zenoh callback fires (liveliness, a message on a subscription) or a child sends ``READY=1`` on the run's
  notification socket (the sd_notify protocol, as under systemd).

The loop itself computes its next deadline (a timeout, the end of the run) and passes it to :meth:`wait`.
"""

from __future__ import annotations

import contextlib
import os
import selectors
import signal
import socket
import subprocess
import threading
from dataclasses import dataclass, field

_WAKE = "wake"
_NOTIFY = "notify"


@dataclass
class Woken:
    """What happened since the last wait: children that exited, notifications received (``READY=1`` …)."""

    exited: list[str] = field(default_factory=list)
    notifications: list[str] = field(default_factory=list)


class Wakeups:
    """One selector over the children's exits, a wake pipe (signals, zenoh callbacks) and a notify socket."""

    def __init__(self) -> None:
        self._selector = selectors.DefaultSelector()
        self._r, self._w = os.pipe()
        os.set_blocking(self._r, False)
        os.set_blocking(self._w, False)
        self._selector.register(self._r, selectors.EVENT_READ, _WAKE)
        self._notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._notify.bind(f"\0rhex-up-{os.getpid()}-{id(self):x}")  # abstract: no path, nothing to clean up
        self._notify.setblocking(False)
        self._selector.register(self._notify, selectors.EVENT_READ, _NOTIFY)
        self._pidfds: dict[int, str] = {}
        self._exited_by_thread: list[str] = []
        self._lock = threading.Lock()
        self._old_wakeup_fd: int | None = None

    @property
    def notify_socket(self) -> str:
        """``NOTIFY_SOCKET`` for a child (``@name``: the abstract namespace, as systemd writes it)."""
        name = self._notify.getsockname()
        text = name.decode() if isinstance(name, bytes) else str(name)
        return "@" + text.lstrip("\0")

    def wake(self) -> None:
        """Wake :meth:`wait` (thread-safe; for zenoh callbacks)."""
        with contextlib.suppress(BlockingIOError):  # a full pipe already holds a wake-up
            os.write(self._w, b"\0")

    def wake_on_signals(self) -> None:
        """Signals (whatever their handlers do) wake :meth:`wait`. Main thread only; undone by :meth:`close`."""
        self._old_wakeup_fd = signal.set_wakeup_fd(self._w, warn_on_full_buffer=False)

    def watch_exit(self, name: str, proc: subprocess.Popen[bytes]) -> None:
        """Wake when ``proc`` exits; :meth:`wait` then lists ``name`` in ``exited``."""
        try:
            fd = os.pidfd_open(proc.pid)
        except (AttributeError, OSError):  # no pidfds here: a thread waits for the process instead
            threading.Thread(target=self._wait_thread, args=(name, proc), name=f"wait-{name}", daemon=True).start()
            return
        self._pidfds[fd] = name
        self._selector.register(fd, selectors.EVENT_READ, name)

    def _wait_thread(self, name: str, proc: subprocess.Popen[bytes]) -> None:
        proc.wait()
        with self._lock:
            self._exited_by_thread.append(name)
        self.wake()

    def wait(self, timeout_s: float | None) -> Woken:
        """Block until an event or ``timeout_s`` (None: no timeout); what happened meanwhile."""
        woken = Woken()
        for key, _mask in self._selector.select(None if timeout_s is None else max(0.0, timeout_s)):
            if key.data == _WAKE:
                with contextlib.suppress(BlockingIOError):
                    while os.read(self._r, 4096):
                        pass
            elif key.data == _NOTIFY:
                with contextlib.suppress(BlockingIOError):
                    while True:
                        woken.notifications += self._notify.recv(4096).decode(errors="replace").splitlines()
            else:
                fd = key.fd
                self._selector.unregister(fd)
                os.close(fd)
                woken.exited.append(self._pidfds.pop(fd))
        with self._lock:
            woken.exited += self._exited_by_thread
            self._exited_by_thread.clear()
        return woken

    def close(self) -> None:
        if self._old_wakeup_fd is not None:
            signal.set_wakeup_fd(self._old_wakeup_fd)
            self._old_wakeup_fd = None
        for fd in list(self._pidfds):
            os.close(fd)
        self._pidfds.clear()
        self._selector.close()
        self._notify.close()
        os.close(self._r)
        os.close(self._w)
