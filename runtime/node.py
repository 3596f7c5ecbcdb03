"""The node base every rhex-servo process is built on: session, liveliness, typed pub/sub, health, shutdown.

A process entry point looks like::

    def run(args):
        return run_process("vision", args, main)

    def main(node: Node) -> int:
        frames = node.subscribe(keys.CAMERA_FRAME)            # ring(1): only the newest frame is kept
        out = node.publisher(keys.BEARINGS)
        node.ready()                                          # sd_notify READY=1
        while node.running:
            frame = frames.recv(timeout_s=0.5)                # None on timeout or shutdown (or: node.inputs)
            node.heartbeat()                                  # this loop is alive → feed the watchdog
            if frame is not None:
                out.publish(status="ok", zeta=..., frame_seq=frame.seq, frame_stamp_ns=frame.capture_stamp_ns)
        return 0

:class:`Node` opens the zenoh session described by ``[zenoh]`` (client/peer, or router for ``rhex-servo
router``; multicast scouting off unless configured; a link lease so hung peers are noticed; a connect retry so
a client survives a router restart), declares ``rhex/<id>/alive/<name>``, publishes
:class:`~runtime.messages.Health` every ``[runtime] health_period_s``, logs JSON lines on stderr, stops
cleanly on SIGINT/SIGTERM or after ``--duration``, and speaks sd_notify (READY, WATCHDOG only while the loop
reports healthy, STOPPING).

The pieces live in small modules: :mod:`runtime.session` (zenoh configuration), :mod:`runtime.pubsub`
(typed publishers, ring/fifo subscriptions with per-stream checks), :mod:`runtime.logs` (JSON lines),
:mod:`runtime.sdnotify`. Their public names are re-exported here.
"""

from __future__ import annotations

import argparse
import collections
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

import zenoh

from runtime import keys, scheduling
from runtime.config import ConfigError, RobotConfig, add_config_arguments, config_from_args, config_to_dict
from runtime.logs import JsonFormatter, StructLogger, configure_logging
from runtime.messages import (
    Health,
    Message,
    MessageError,
    decode,
    encode,
    tag_of,
)
from runtime.pubsub import Publisher, Subscription
from runtime.sdnotify import SdNotifier
from runtime.session import SessionError, open_session, zenoh_config

__all__ = [
    "EXIT_CONFIG",
    "EXIT_ERROR",
    "EXIT_NO_ROUTER",
    "EXIT_OK",
    "STREAM_DEFAULT",
    "JsonFormatter",
    "Node",
    "NodeError",
    "Publisher",
    "SessionError",
    "StructLogger",
    "Subscription",
    "add_node_arguments",
    "configure_logging",
    "open_session",
    "run_process",
    "zenoh_config",
]

M = TypeVar("M", bound=Message)
R = TypeVar("R", bound=Message)

EXIT_OK = 0  # stopped by a signal, by --duration, or the process finished its job
EXIT_ERROR = 1  # an unexpected exception
EXIT_CONFIG = 2  # bad command line or configuration (argparse uses 2 as well)
EXIT_NO_ROUTER = 3  # no zenoh router/peer answered within [zenoh] connect_timeout_s

LOGGER_ROOT = "rhex"


class NodeError(RuntimeError):
    """The node cannot be used as asked (not open, not a queryable stream, ...)."""


def _ignore_signal(_signum: int, _frame: Any) -> None:
    """Python-level handler for SIGINT/SIGTERM; the work happens in Node._watch_signals."""


class _StreamDefault:
    """Sentinel: use the stream's declared value."""


STREAM_DEFAULT: Any = _StreamDefault()


class Node:
    """One rhex-servo process on the zenoh network. Use as a context manager; see the module docstring.

    ``mode`` overrides ``[zenoh] mode`` (the router passes ``"router"``). ``liveliness=False`` and
    ``health=False`` make a quiet tool session (``rhex-servo echo``) that does not appear as a process.
    """

    def __init__(
        self,
        name: str,
        config: RobotConfig,
        *,
        duration_s: float | None = None,
        mode: str | None = None,
        liveliness: bool = True,
        health: bool = True,
        config_sources: tuple[str, ...] = (),
        handle_signals: bool = True,
    ) -> None:
        self.name = keys.check_name("process name", name)
        self.config = config
        self.robot_id = config.robot.id
        self.mode = mode or config.zenoh.mode
        self.duration_s = duration_s
        self.epoch_ns = time.monotonic_ns()
        self.log = StructLogger(f"{LOGGER_ROOT}.{name}")
        self.notifier = SdNotifier()
        self.exit_code = EXIT_OK
        self.stop_reason: str | None = None
        self.counters: collections.Counter[str] = collections.Counter()
        self.last_error: str | None = None
        self._liveliness = liveliness
        self._health = health
        self._config_sources = config_sources
        self._handle_signals = handle_signals
        self._stop = threading.Event()
        self.scheduling = scheduling.SchedulingResult("normal", 0, sys.getswitchinterval())
        self._latency = scheduling.LatencyRequest(None, -1, None)
        self._ready = False
        self._heartbeat_ns: int | None = None
        self._healthy = True
        self._status = ""
        self._session: zenoh.Session | None = None
        self._token: Any = None
        self._publishers: list[Publisher[Any]] = []
        self._subscriptions: list[Subscription[Any]] = []
        self._declared: list[Any] = []
        self._health_pub: Publisher[Health] | None = None
        self._threads: list[threading.Thread] = []
        self._timer: threading.Timer | None = None
        self._old_handlers: dict[int, Any] = {}
        self._old_wakeup_fd = -1
        self._wakeup_fds: tuple[int, int] | None = None
        self._signal_thread: threading.Thread | None = None
        self._signals = 0
        self._lock = threading.Lock()

    # -- lifecycle ----------------------------------------------------------------------------------------

    @property
    def session(self) -> zenoh.Session:
        if self._session is None:
            raise NodeError(f"{self.name}: the session is not open (use the Node as a context manager)")
        return self._session

    def __enter__(self) -> Node:
        self._install_signals()
        if self.duration_s is not None:
            self._timer = threading.Timer(self.duration_s, self.stop, args=("duration",))
            self._timer.daemon = True
            self._timer.start()
        self.log.info(
            "starting",
            mode=self.mode,
            robot=self.robot_id,
            duration_s=self.duration_s,
            config=list(self._config_sources) or ["defaults"],
        )
        rt = self.config.runtime
        self.scheduling = scheduling.apply(
            self.name,
            switch_interval_s=rt.switch_interval_s,
            priority=rt.realtime_priority,
            processes=rt.realtime_processes,
        )  # before the session: zenoh's threads inherit the policy
        if self.scheduling.problem:
            self.log.warning("real-time scheduling not applied", problem=self.scheduling.problem)
        self._latency = scheduling.hold_cpu_latency(self.name, rt.cpu_dma_latency_us)
        if self._latency.problem:
            self.log.warning("CPU latency request not held", problem=self._latency.problem)
        try:
            self._session = open_session(
                self.config,
                process=self.name,
                mode=self.mode,
                should_stop=lambda: self._stop.is_set(),
                log=self.log,
            )
            if self._liveliness:
                self._token = self._session.liveliness().declare_token(keys.alive_key(self.robot_id, self.name))
            if self._health:
                self._health_pub = self.publisher(keys.HEALTH)
                self._publish_health()
                t = threading.Thread(target=self._health_loop, name=f"{self.name}-health", daemon=True)
                t.start()
                self._threads.append(t)
        except BaseException:
            self._teardown()
            raise
        self.log.info(
            "session open",
            zid=str(self._session.zid()),
            routers=[str(z) for z in self._session.info.routers_zid()],
            scheduling=self.scheduling.describe(),
            cpu_latency=self._latency.describe(),
        )
        return self

    def __exit__(self, exc_type: Any, exc: BaseException | None, tb: Any) -> None:
        if exc is not None and not isinstance(exc, KeyboardInterrupt):
            self.exit_code = EXIT_ERROR
            self.last_error = f"{type(exc).__name__}: {exc}"[:256]
            self.log._log(logging.ERROR, "failed", exc_info=(exc_type, exc, tb), error=self.last_error)
            exc._rhex_logged = True  # type: ignore[attr-defined]
        self.stop(self.stop_reason or ("error" if exc is not None else "exit"))
        self._teardown()

    def _teardown(self) -> None:
        self.notifier.stopping()
        if self._timer is not None:
            self._timer.cancel()
        if self._health_pub is not None and self._session is not None:
            try:
                self._publish_health()
            except (zenoh.ZError, MessageError):
                pass
        for t in self._threads:
            t.join(timeout=2.0)
        for s in self._subscriptions:
            s.close()
        for p in self._publishers:
            p.close()
        for d in self._declared:
            try:
                d.undeclare()
            except zenoh.ZError:
                pass
        if self._token is not None:
            try:
                self._token.undeclare()
            except zenoh.ZError:
                pass
        if self._session is not None:
            self._session.close()  # type: ignore[no-untyped-call]  # zenoh stub leaves close() unannotated
            self._session = None
        self.notifier.close()
        self._latency.close()
        self._restore_signals()
        self.log.info("stopped", reason=self.stop_reason, exit_code=self.exit_code)

    # Signals: a Python-level handler that takes a lock can deadlock against the very code it interrupted,
    # so the handlers do nothing; the C-level wakeup fd carries the signal number to a watcher thread,
    # which stops the node. A second SIGINT/SIGTERM while stopping exits at once.

    def _install_signals(self) -> None:
        if not self._handle_signals or threading.current_thread() is not threading.main_thread():
            return
        r, w = os.pipe()
        os.set_blocking(w, False)
        self._wakeup_fds = (r, w)
        self._old_wakeup_fd = signal.set_wakeup_fd(w, warn_on_full_buffer=False)
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old_handlers[sig] = signal.signal(sig, _ignore_signal)
        t = threading.Thread(target=self._watch_signals, args=(r,), name=f"{self.name}-signals", daemon=True)
        t.start()
        self._signal_thread = t

    def _watch_signals(self, fd: int) -> None:
        while True:
            try:
                data = os.read(fd, 64)
            except OSError:
                return
            for signum in data:
                if signum == 0 or not data:
                    return
                if signum in (signal.SIGINT, signal.SIGTERM):
                    self._signals += 1
                    if self._signals > 1:
                        os._exit(EXIT_ERROR)  # the operator insists
                    self.stop(f"signal {signal.Signals(signum).name}")
            if not data:
                return

    def _restore_signals(self) -> None:
        if self._wakeup_fds is None:
            return
        signal.set_wakeup_fd(self._old_wakeup_fd)
        for sig, handler in self._old_handlers.items():
            signal.signal(sig, handler)
        self._old_handlers.clear()
        r, w = self._wakeup_fds
        os.write(w, b"\x00")
        if self._signal_thread is not None:
            self._signal_thread.join(timeout=1.0)
        os.close(w)
        os.close(r)
        self._wakeup_fds = None

    def stop(self, reason: str = "requested") -> None:
        """Ask the node to stop: ``running`` turns False and every waiting ``recv`` returns None."""
        if self._stop.is_set():
            return
        self.stop_reason = reason
        self._stop.set()
        for s in list(self._subscriptions):
            s.wake()

    def fail(self, error: str, exit_code: int = EXIT_ERROR) -> None:
        """Record an error, set the exit code and stop."""
        self.last_error = error[:256]
        self.exit_code = exit_code
        self.log.error("fatal", error=error)
        self.stop("error")

    @property
    def running(self) -> bool:
        """False once a signal, ``--duration`` or :meth:`stop` asked the node to stop."""
        return not self._stop.is_set()

    def wait(self, timeout_s: float) -> bool:
        """Sleep up to ``timeout_s`` unless stopped; True if still running."""
        return not self._stop.wait(timeout_s)

    def inputs(self, subscription: Subscription[M], timeout_s: float) -> Iterator[M | None]:
        """A process loop's input: each message of ``subscription`` as it is received, or None when none came
        within ``timeout_s`` (the loop publishes "stale"); ends as soon as the node is asked to stop."""
        while self.running:
            message = subscription.recv(timeout_s=timeout_s)
            if message is None and not self.running:
                return
            yield message

    def ticks(self, rate_hz: float) -> Iterator[int]:
        """Yield 0, 1, 2, ... at ``rate_hz`` without drift (a late tick is not repeated) until stopped."""
        period_ns = int(1e9 / rate_hz)
        nxt = time.monotonic_ns()
        i = 0
        while self.running:
            yield i
            i += 1
            nxt += period_ns
            now = time.monotonic_ns()
            if nxt < now:  # overran: skip the missed ticks
                self.counters["ticks_missed"] += (now - nxt) // period_ns + 1
                nxt = now + period_ns - (now - nxt) % period_ns
            if not self.wait((nxt - now) / 1e9):
                return

    # -- sd_notify and health ----------------------------------------------------------------------------

    def ready(self, status: str | None = None) -> None:
        """Declare the process started (sd_notify READY=1); Health turns from ``starting`` to ``running``."""
        self._ready = True
        self.notifier.ready(status)
        self.log.info("ready", status=status)

    def heartbeat(self, healthy: bool = True, status: str = "") -> None:
        """Report that the loop is alive. Only healthy heartbeats feed the systemd watchdog."""
        self._heartbeat_ns = time.monotonic_ns()
        self._healthy = healthy
        self._status = status
        if healthy:
            self.notifier.watchdog()

    def health_message_fields(self) -> dict[str, Any]:
        """The fields of the Health this node would publish now."""
        now = time.monotonic_ns()
        loop_age = None if self._heartbeat_ns is None else (now - self._heartbeat_ns) / 1e9
        stalled = loop_age is not None and loop_age > self.config.runtime.stall_timeout_s
        if not self.running:
            state = "stopping"
        elif not self._ready:
            state = "starting"
        else:
            state = "stalled" if stalled else "running"
        counters: dict[str, int] = dict(self.counters)
        for p in self._publishers:
            for k, v in p.counts.items():
                counters[f"{p.stream.suffix.split('/{')[0]}.{k}"[:64]] = v
        for s in self._subscriptions:
            for k, v in s.counters().items():
                counters[f"{s.label}.{k}"[:64]] = v
        return {
            "process": self.name,
            "state": state,
            "healthy": bool(self._healthy and not stalled and self.exit_code == EXIT_OK),
            "status": (self._status or (self.stop_reason or ""))[:256],
            "counters": dict(list(counters.items())[:256]),
            "last_error": self.last_error,
            "uptime_s": (now - self.epoch_ns) / 1e9,
            "loop_age_s": loop_age,
        }

    def _publish_health(self) -> None:
        if self._health_pub is not None:
            self._health_pub.publish(**self.health_message_fields())

    def _health_loop(self) -> None:
        period = self.config.runtime.health_period_s
        while self.wait(period):
            try:
                self._publish_health()
            except (zenoh.ZError, MessageError) as e:
                self.log.every(10.0, "health", logging.WARNING, "health not published", error=str(e))

    # -- pub/sub helpers ---------------------------------------------------------------------------------

    def key(self, stream: keys.Stream[Any]) -> str:
        """Full key of a stream for this robot (health: this process's own key)."""
        return stream.key(self.robot_id, self.name if "{process}" in stream.suffix else None)

    def publisher(self, stream: keys.Stream[M], *, shm: bool | None = None) -> Publisher[M]:
        """A publisher for ``stream`` on this robot. ``shm`` defaults to the stream's flag and ``[zenoh]``."""
        use_shm = (stream.shm if shm is None else shm) and self.config.zenoh.shared_memory
        pub: Publisher[M] = Publisher(
            self.session,
            stream,
            self.key(stream),
            source=self.name,
            epoch_ns=self.epoch_ns,
            shm=use_shm,
            log=self.log,
        )
        self._publishers.append(pub)
        return pub

    def subscribe(
        self,
        stream: keys.Stream[M],
        *,
        max_age_s: float | None = STREAM_DEFAULT,
        delivery: keys.Delivery | None = None,
        capacity: int | None = None,
        process: str | None = None,
        on_arrival: Callable[[], None] | None = None,
    ) -> Subscription[M]:
        """Subscribe to ``stream`` with its declared delivery and max age (each overridable).

        For ``health/{process}``, ``process`` picks one process; without it every process's health is matched.
        ``on_arrival`` is called on zenoh's thread after each sample is buffered (to wake an event loop).
        """
        if "{process}" in stream.suffix:
            key_expr = (
                stream.key(self.robot_id, process)
                if process
                else keys.key(self.robot_id, stream.suffix.replace("{process}", "*"))
            )
        else:
            key_expr = stream.key(self.robot_id)
        sub: Subscription[M] = Subscription(
            self.session,
            key_expr,
            stream.message,
            delivery=delivery or stream.delivery,
            capacity=capacity or stream.capacity,
            max_age_s=stream.max_age_s if max_age_s is STREAM_DEFAULT else max_age_s,
            label=stream.suffix.split("/{")[0],
            log=self.log,
            running=lambda: self.running,
            on_arrival=on_arrival,
        )
        self._subscriptions.append(sub)
        return sub

    def subscribe_any(
        self,
        key_expr: str,
        *,
        delivery: keys.Delivery = "fifo",
        capacity: int = 256,
        max_age_s: float | None = None,
    ) -> Subscription[Message]:
        """Subscribe to any key expression, decoding whatever message type arrives (telemetry, echo)."""
        sub: Subscription[Message] = Subscription(
            self.session,
            key_expr,
            None,
            delivery=delivery,
            capacity=capacity,
            max_age_s=max_age_s,
            label="any",
            log=self.log,
            running=lambda: self.running,
        )
        self._subscriptions.append(sub)
        return sub

    def make(self, message_type: type[M], **fields: Any) -> M:
        """A message with this node's header (seq counted per type), e.g. a query reply."""
        with self._lock:
            seq = self.counters[f"made.{tag_of(message_type)}"]
            self.counters[f"made.{tag_of(message_type)}"] += 1
        return message_type(source=self.name, epoch_ns=self.epoch_ns, seq=seq, stamp_ns=time.monotonic_ns(), **fields)

    def serve(self, stream: keys.Stream[M], handler: Callable[[M], Message]) -> None:
        """Declare the queryable ``stream``: decode each request, reply with ``handler(request)``'s message.

        A request that fails validation gets an error reply naming the reason. ``handler`` runs on zenoh's
        callback thread; exceptions become error replies and are logged.
        """
        if not stream.queryable or stream.reply is None:
            raise NodeError(f"{stream.suffix} is not a queryable stream")
        key = self.key(stream)
        reply_type = stream.reply

        def on_query(query: zenoh.Query) -> None:
            try:
                payload = query.payload
                try:
                    request = decode(b"" if payload is None else payload.to_bytes(), stream.message)
                except MessageError as e:
                    self.counters[f"{stream.suffix}.{e.reason.value}"] += 1
                    query.reply_err(f"{e.reason.value}: {e.detail}"[:512].encode())
                    return
                try:
                    reply = handler(request)
                    if not isinstance(reply, reply_type):
                        raise TypeError(f"handler returned {type(reply).__name__}, not {tag_of(reply_type)}")
                    data = encode(reply)
                except Exception as e:  # the handler is user code: report, never crash the callback thread
                    self.log.exception("query handler failed", key=key)
                    query.reply_err(f"error: {type(e).__name__}: {e}"[:512].encode())
                    return
                query.reply(key, data)
                self.counters[f"{stream.suffix}.served"] += 1
            finally:
                query.drop()  # type: ignore[no-untyped-call]  # zenoh stub leaves drop() unannotated

        self._declared.append(self.session.declare_queryable(key, on_query))

    def query(self, stream: keys.Stream[M], request: M, *, timeout_s: float = 2.0) -> list[Message]:
        """Send ``request`` to the queryable ``stream``; return the decoded replies (raise on error ones)."""
        if stream.reply is None:
            raise NodeError(f"{stream.suffix} is not a queryable stream")
        replies: list[Message] = []
        errors: list[str] = []
        for reply in self.session.get(self.key(stream), payload=encode(request), timeout=timeout_s):
            if reply.ok is not None:
                replies.append(decode(reply.ok.payload.to_bytes(), stream.reply))
            elif reply.err is not None:
                errors.append(reply.err.payload.to_bytes().decode(errors="replace"))
        if errors and not replies:
            raise NodeError(f"{self.key(stream)}: {'; '.join(errors)}")
        return replies

    def watch_alive(self, callback: Callable[[str, bool], None]) -> None:
        """Call ``callback(process, alive)`` for each liveliness change (and for the tokens present now)."""

        def on_sample(sample: zenoh.Sample) -> None:
            name = keys.process_of_alive_key(self.robot_id, str(sample.key_expr))
            if name is not None:
                callback(name, sample.kind == zenoh.SampleKind.PUT)

        self._declared.append(
            self.session.liveliness().declare_subscriber(keys.all_alive(self.robot_id), on_sample, history=True)
        )

    def alive_processes(self, timeout_s: float = 1.0) -> set[str]:
        """The processes holding a liveliness token right now."""
        names: set[str] = set()
        for reply in self.session.liveliness().get(keys.all_alive(self.robot_id), timeout=timeout_s):
            if reply.ok is not None:
                name = keys.process_of_alive_key(self.robot_id, str(reply.ok.key_expr))
                if name is not None:
                    names.add(name)
        return names


# ---------------------------------------------------------------------------------------------------------
# entry points


def add_node_arguments(parser: argparse.ArgumentParser) -> None:
    """``--config``, ``--set``, ``--duration`` and ``--log-level``: the options every process takes."""
    add_config_arguments(parser)
    parser.add_argument(
        "--duration",
        metavar="S",
        type=float,
        default=None,
        help="stop cleanly after S seconds (default: run until SIGINT/SIGTERM)",
    )
    parser.add_argument(
        "--log-level",
        choices=("debug", "info", "warning", "error"),
        default=None,
        help="override [runtime] log_level",
    )


def process_config(name: str, args: argparse.Namespace) -> tuple[RobotConfig, StructLogger] | int:
    """A process's logging, ``--duration`` check and configuration: ``(cfg, log)``, or :data:`EXIT_CONFIG`
    (logged) for a bad one. Logging starts at ``--log-level`` (else info), then ``[runtime] log_level``."""
    level = getattr(args, "log_level", None)
    configure_logging(name, level or "info")
    log = StructLogger(f"{LOGGER_ROOT}.{name}")
    duration = getattr(args, "duration", None)
    if duration is not None and not duration > 0:
        log.error("bad arguments", error=f"--duration: expected seconds > 0, got {duration}")
        return EXIT_CONFIG
    try:
        cfg = config_from_args(args)
    except ConfigError as e:
        log.error("bad configuration", error=str(e))
        return EXIT_CONFIG
    if level is None:
        configure_logging(name, cfg.runtime.log_level)
    return cfg, log


def run_process(
    name: str,
    args: argparse.Namespace,
    main: Callable[[Node], int | None],
    **node_options: Any,
) -> int:
    """Load the configuration, run ``main(node)`` inside a :class:`Node`, and return the exit code.

    Configuration errors → :data:`EXIT_CONFIG` with the error logged; no router → :data:`EXIT_NO_ROUTER`.
    """
    loaded = process_config(name, args)
    if isinstance(loaded, int):
        return loaded
    cfg, log = loaded
    duration = getattr(args, "duration", None)
    sources = tuple([args.config] if getattr(args, "config", None) else []) + tuple(
        f"--set {o}" for o in getattr(args, "overrides", []) or []
    )
    try:
        with Node(name, cfg, duration_s=duration, config_sources=sources, **node_options) as node:
            node.log.debug("configuration", config=config_to_dict(cfg))
            code = main(node)
            if code is not None and node.exit_code == EXIT_OK:
                node.exit_code = int(code)
        return node.exit_code
    except SessionError as e:
        log.error("no zenoh session", error=str(e))
        return EXIT_NO_ROUTER
    except ConfigError as e:
        log.error("bad configuration", error=str(e))
        return EXIT_CONFIG
    except Exception as e:
        if not getattr(e, "_rhex_logged", False):
            log.exception("failed", error=f"{type(e).__name__}: {e}")
        return EXIT_ERROR
