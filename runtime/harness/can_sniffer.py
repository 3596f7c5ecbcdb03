"""A CAN sniffer: every frame on a bus, recorded from a background thread, with bounded event-driven waits."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from drivers.can_bus import CanBusConfig, CanLink, ReceivedFrame


class BusSniffer:
    """Records every frame on a bus from a background thread; waits are bounded and event-driven."""

    def __init__(self, config: CanBusConfig) -> None:
        self.link = CanLink.open(config)
        self.frames: list[ReceivedFrame] = []
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="can-sniffer", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            frame = self.link.recv(0.05)
            if frame is not None:
                with self._cond:
                    self.frames.append(frame)
                    self._cond.notify_all()

    def count(self) -> int:
        with self._cond:
            return len(self.frames)

    def snapshot(self, start: int = 0) -> list[ReceivedFrame]:
        with self._cond:
            return list(self.frames[start:])

    def wait_for(
        self, predicate: Callable[[ReceivedFrame], bool], timeout_s: float, start: int = 0
    ) -> ReceivedFrame | None:
        """The first frame from index ``start`` on satisfying ``predicate``, waiting up to ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        index = start
        with self._cond:
            while True:
                while index < len(self.frames):
                    frame = self.frames[index]
                    index += 1
                    if predicate(frame):
                        return frame
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._cond.wait(remaining)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.link.close()
