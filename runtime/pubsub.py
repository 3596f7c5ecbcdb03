"""Typed publishers and bounded subscriptions over one zenoh session.

Delivery is chosen per stream (``runtime.keys``): ``ring`` keeps the newest N samples (latest wins), ``fifo``
keeps up to N in order and counts what overflowed. Both are bounded buffers filled from zenoh's callback
thread; neither ever blocks the network thread, and both support ``recv(timeout_s)``, which zenoh's own
channels do not. Every sample goes through a :class:`~runtime.messages.Receiver` at the moment the consumer
takes it, so age is judged when the value is used, not when it arrived.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections.abc import Callable
from typing import Any, Generic, TypeVar

import zenoh

from runtime import keys
from runtime.logs import StructLogger
from runtime.messages import Message, MessageError, Receiver, encode, tag_of

M = TypeVar("M", bound=Message)

_PRIORITY = {
    "real_time": zenoh.Priority.REAL_TIME,
    "interactive_high": zenoh.Priority.INTERACTIVE_HIGH,
    "data_high": zenoh.Priority.DATA_HIGH,
    "data": zenoh.Priority.DATA,
    "data_low": zenoh.Priority.DATA_LOW,
    "background": zenoh.Priority.BACKGROUND,
}

_CONGESTION = {
    "drop": zenoh.CongestionControl.DROP,
    "block": zenoh.CongestionControl.BLOCK,
}


def _is_matched(entity: zenoh.Publisher | zenoh.Querier) -> bool:
    """``entity.matching_status.matching``: whether a subscriber (a querier: a queryable) matches now."""
    # zenoh's stub declares the property as ``bool``; at run time it is a MatchingStatus (always truthy)
    status: zenoh.MatchingStatus = entity.matching_status  # type: ignore[assignment]
    return status.matching


def wait_matched(entity: zenoh.Publisher | zenoh.Querier, timeout_s: float, what: str | None = None) -> None:
    """Return once a raw zenoh publisher has a matching subscriber (a querier: a matching queryable), or raise
    TimeoutError after ``timeout_s``.

    ``matching_status`` is a ``MatchingStatus`` object, always truthy: the answer is its ``.matching``. The wait
    is on an event set by a matching listener (declared before the status is read, so a change in between is
    not missed), not a polling loop. ``what`` names the awaited subscriber or queryable in the error.
    """
    matched = threading.Event()

    def on_status(status: zenoh.MatchingStatus) -> None:
        if status.matching:
            matched.set()

    listener = entity.declare_matching_listener(on_status)
    try:
        if _is_matched(entity):
            matched.set()
        if not matched.wait(timeout_s):
            kind = "queryable" if isinstance(entity, zenoh.Querier) else "subscriber"
            awaited = f" ({what})" if what else ""
            raise TimeoutError(f"no {kind}{awaited} matched {entity.key_expr} within {timeout_s:g} s")
    finally:
        listener.undeclare()  # type: ignore[no-untyped-call]  # zenoh stub leaves undeclare() unannotated


def wait_queryable(session: zenoh.Session, key_expr: str, timeout_s: float, what: str | None = None) -> None:
    """Return once ``session`` knows a queryable on ``key_expr`` (a querier declared only to learn it), or raise
    TimeoutError naming the key (and ``what``) after ``timeout_s``."""
    querier = session.declare_querier(key_expr)
    try:
        wait_matched(querier, timeout_s, what)
    finally:
        querier.undeclare()  # type: ignore[no-untyped-call]  # zenoh stub leaves undeclare() unannotated


class Publisher(Generic[M]):
    """Publishes one stream's messages, filling the header (source, epoch, seq, stamp) and validating first.

    Congestion control is the stream's ``congestion`` (``runtime.keys``): DROP for every key of the product,
    so a slow consumer never stalls a producer (a stale command is worth nothing; the driver's deadman covers
    gaps); BLOCK only for test publishers that send bursts and count every message. Streams marked ``shm`` go
    through a zenoh shared-memory buffer when ``[zenoh] shared_memory`` is on; if allocation fails the message
    goes as plain bytes and ``shm_fallback`` is counted.

    zenoh filters puts on the writer's side: until this session knows of a matching subscriber, a put is not
    sent at all. :attr:`matching` says whether it knows of one now; :meth:`wait_matched` waits for it.
    """

    def __init__(
        self,
        session: zenoh.Session,
        stream: keys.Stream[M],
        key: str,
        *,
        source: str,
        epoch_ns: int,
        shm: bool,
        log: StructLogger,
    ) -> None:
        self.stream = stream
        self.key = key
        self.source = source
        self.epoch_ns = epoch_ns
        self.log = log
        self.message_type = stream.message
        self._pub = session.declare_publisher(
            key,
            congestion_control=_CONGESTION[stream.congestion],
            priority=_PRIORITY[stream.priority],
            express=stream.express,
        )
        self._lock = threading.Lock()
        self._seq = 0
        self._shm = shm
        self._provider: Any = None
        self.counts: collections.Counter[str] = collections.Counter()

    @property
    def matching(self) -> bool:
        """Whether this session knows of at least one subscriber matching the key (its own ones included)."""
        return _is_matched(self._pub)

    def wait_matched(self, timeout_s: float, what: str | None = None) -> None:
        """Return once a subscriber matches the key; TimeoutError naming the key (and ``what``) after ``timeout_s``."""
        wait_matched(self._pub, timeout_s, what)

    def publish(self, **fields: Any) -> Message:
        """Build the message from ``fields`` plus a fresh header, send it, and return it."""
        with self._lock:
            message = self.message_type(
                source=self.source,
                epoch_ns=self.epoch_ns,
                seq=self._seq,
                stamp_ns=time.monotonic_ns(),
                **fields,
            )
            self._send(message)
            self._seq += 1
        return message

    def put(self, message: Message) -> None:
        """Send a prebuilt message as is (forwarding, replay, tests). Validated like any other."""
        if not isinstance(message, self.message_type):
            raise TypeError(f"{self.key} carries {tag_of(self.message_type)}, not {type(message).__name__}")
        with self._lock:
            self._send(message)

    def _send(self, message: Message) -> None:
        data = encode(message)
        if self._shm and len(data) > 4096:
            buf = self._shm_buffer(len(data))
            if buf is not None:
                buf[0 : len(data)] = data
                self._pub.put(zenoh.ZBytes(buf))
                self.counts["published"] += 1
                self.counts["published_shm"] += 1
                return
            self.counts["shm_fallback"] += 1
        self._pub.put(data)
        self.counts["published"] += 1

    def _shm_buffer(self, size: int) -> Any:
        try:
            if self._provider is None:
                self._provider = zenoh.shm.ShmProvider.default_backend(max(16 << 20, 8 * size))
            return self._provider.alloc(size, zenoh.shm.GarbageCollect())
        except (zenoh.ZError, AttributeError, TypeError, RuntimeError) as e:
            if self._provider is None:
                self._shm = False  # no shared memory on this host: stop trying
            self.log.every(
                10.0,
                f"shm:{self.key}",
                logging.WARNING,
                "shared memory unavailable",
                key=self.key,
                error=str(e),
            )
            return None

    def close(self) -> None:
        try:
            self._pub.undeclare()  # type: ignore[no-untyped-call]  # zenoh stub leaves undeclare() unannotated
        except zenoh.ZError:
            pass


class Subscription(Generic[M]):
    """A bounded buffer of one key expression's samples, decoded and checked when taken.

    ``delivery="ring"`` keeps the newest ``capacity`` samples (older ones are dropped and counted as
    ``overwritten``); ``"fifo"`` keeps up to ``capacity`` in arrival order and drops (and counts as
    ``overflow``) what arrives while full. Use one consuming thread per subscription. ``on_arrival`` is
    called (on zenoh's callback thread) after each sample is buffered.
    """

    def __init__(
        self,
        session: zenoh.Session,
        key_expr: str,
        message_type: type[M] | None,
        *,
        delivery: keys.Delivery,
        capacity: int,
        max_age_s: float | None,
        label: str,
        log: StructLogger,
        running: Callable[[], bool] = lambda: True,
        on_arrival: Callable[[], None] | None = None,
    ) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.log = log
        self._running = running
        self._on_arrival = on_arrival
        self.key_expr = key_expr
        self.label = label
        self.delivery = delivery
        self.capacity = capacity
        self.receiver: Receiver[M] = Receiver(message_type, max_age_s=max_age_s)
        self.max_age_s = max_age_s
        self.last: M | None = None
        self.last_key: str | None = None
        self._buf: collections.deque[tuple[str, bytes]] = collections.deque()
        self._cond = threading.Condition()
        self._closed = False
        self.counts: collections.Counter[str] = collections.Counter()
        self._sub = session.declare_subscriber(key_expr, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.PUT:
            return
        item = (str(sample.key_expr), sample.payload.to_bytes())
        with self._cond:
            self.counts["received"] += 1
            if len(self._buf) >= self.capacity:
                if self.delivery == "ring":
                    self._buf.popleft()
                    self.counts["overwritten"] += 1
                else:
                    self.counts["overflow"] += 1
                    return
            self._buf.append(item)
            self._cond.notify()
        if self._on_arrival is not None:  # e.g. wake a loop that sleeps on a selector (runtime.launch.events)
            self._on_arrival()

    def _take(self, timeout_s: float | None) -> tuple[str, bytes] | None:
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        with self._cond:
            while not self._buf:
                if self._closed or not self._running():
                    return None
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    return None
                self._cond.wait(remaining)
            return self._buf.popleft()

    def _check(self, item: tuple[str, bytes]) -> M | None:
        key, payload = item
        try:
            message = self.receiver.accept(payload, key=key)
        except MessageError as e:
            self.log.every(
                1.0,
                f"reject:{self.label}:{e.reason.value}",
                logging.WARNING,
                "message rejected",
                key=key,
                reason=e.reason.value,
                detail=e.detail[:200],
            )
            return None
        self.last, self.last_key = message, key
        return message

    def recv(self, timeout_s: float | None = None) -> M | None:
        """The next accepted message, waiting up to ``timeout_s`` (None: until shutdown); skips rejects."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            item = self._take(remaining)
            if item is None:
                return None
            message = self._check(item)
            if message is not None:
                return message

    def recv_or_error(self, timeout_s: float | None = None) -> tuple[str, M | MessageError] | None:
        """The next sample as (key, message) or (key, the MessageError that rejected it); None on timeout.

        For tools that must show what was rejected (``rhex-servo echo``); counters are kept as in :meth:`recv`.
        """
        item = self._take(timeout_s)
        if item is None:
            return None
        key, payload = item
        try:
            message = self.receiver.accept(payload, key=key)
        except MessageError as e:
            return key, e
        self.last, self.last_key = message, key
        return key, message

    def try_recv(self) -> M | None:
        """The next accepted message if one is waiting, else None (never blocks)."""
        return self.recv(timeout_s=0.0)

    def drain(self) -> list[M]:
        """Every waiting message that passes the checks, oldest first."""
        with self._cond:
            items = list(self._buf)
            self._buf.clear()
        return [m for m in (self._check(i) for i in items) if m is not None]

    def latest(self) -> M | None:
        """The newest accepted message among those waiting (all are checked, so counters stay exact)."""
        messages = self.drain()
        return messages[-1] if messages else None

    def fresh(self, max_age_s: float | None = None, now_ns: int | None = None) -> M | None:
        """The last accepted message if its stamp is at most ``max_age_s`` old (default: the stream's)."""
        limit = self.max_age_s if max_age_s is None else max_age_s
        if self.last is None:
            return None
        if limit is None:
            return self.last
        now = time.monotonic_ns() if now_ns is None else now_ns
        return self.last if now - self.last.stamp_ns <= limit * 1e9 else None

    def counters(self) -> dict[str, int]:
        """Buffer counts (received, overwritten, overflow) and receiver counts (accepted, each reason)."""
        with self._cond:
            out = dict(self.counts)
        out.update(self.receiver.counts)
        return out

    def wake(self) -> None:
        with self._cond:
            self._cond.notify_all()

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        try:
            self._sub.undeclare()  # type: ignore[no-untyped-call]  # zenoh stub leaves undeclare() unannotated
        except zenoh.ZError:
            pass


# ---------------------------------------------------------------------------------------------------------
# the node
