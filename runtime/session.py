"""The zenoh 1.x session of one process, built from ``[zenoh]`` (and ``[router]`` in router mode).

Multicast scouting stays off unless configured; the link lease makes hung peers visible; the connect retry
lets a client survive a router restart (zenoh re-establishes the session and re-declares everything). A
client started before its router retries in short attempts until ``connect_timeout_s``, so a stop request is
honoured meanwhile. With ``[zenoh.tls]`` on, the session presents the certificate of its process (the
``process`` argument, or ``[zenoh.tls] identity``) and the router's session applies ``[zenoh.acl]``
(runtime/security.py); unreadable PEM files are a configuration error before anything is opened.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from typing import Any

import zenoh

from runtime import security
from runtime.config import ConfigError, RobotConfig
from runtime.logs import StructLogger


class SessionError(RuntimeError):
    """No zenoh session: the router is unreachable within the timeout, or an endpoint cannot be bound."""


def zenoh_config(
    cfg: RobotConfig,
    *,
    process: str | None = None,
    mode: str | None = None,
    connect: tuple[str, ...] | None = None,
    listen: tuple[str, ...] | None = None,
    connect_timeout_ms: int | None = None,
) -> zenoh.Config:
    """The zenoh 1.x configuration for one session from ``[zenoh]`` (and ``[router]`` in router mode).

    ``process`` names the process the session belongs to: with ``[zenoh.tls]`` on it picks the certificate
    (unless ``[zenoh.tls] identity`` does); the router's session (``mode="router"``) also gets the ACL.
    Order: our settings, then the TLS/ACL entries, then ``[zenoh.extra]`` (the escape hatch wins).
    Raises ConfigError (SecurityError) naming the field for an unsafe mix or an unreadable PEM file.
    """
    z = cfg.zenoh
    mode = mode or z.mode
    if mode == "router":
        connect = cfg.router.connect if connect is None else connect
        listen = cfg.router.listen if listen is None else listen
    else:
        connect = z.connect if connect is None else connect
        listen = (z.listen if mode == "peer" else ()) if listen is None else listen
    if connect_timeout_ms is None:
        connect_timeout_ms = -1 if mode != "client" else int(z.connect_timeout_s * 1000)
    c = zenoh.Config()
    entries: list[tuple[str, Any]] = [
        ("mode", mode),
        ("connect/endpoints", list(connect)),
        ("listen/endpoints", list(listen)),
        ("scouting/multicast/enabled", z.multicast_scouting),
        ("scouting/gossip/enabled", z.gossip_scouting),
        # Without multicast there is nothing to wait for at open (zenoh waits 500 ms by default).
        *([] if z.multicast_scouting else [("scouting/delay", 0)]),
        ("transport/link/tx/lease", int(z.lease_s * 1000)),
        ("connect/timeout_ms", connect_timeout_ms),
        ("connect/exit_on_failure", False),
        (
            "connect/retry",
            {
                "period_init_ms": int(z.retry_initial_s * 1000),
                "period_max_ms": int(z.retry_max_s * 1000),
                "period_increase_factor": 2,
            },
        ),
        ("listen/timeout_ms", 0),
        ("listen/exit_on_failure", True),
        ("transport/shared_memory/enabled", z.shared_memory),
        *security.session_entries(
            cfg, process=process, role="router" if mode == "router" else "client", connect=connect, listen=listen
        ).items(),
        *z.extra.items(),
    ]
    for path, value in entries:
        try:
            c.insert_json5(path, json.dumps(value))
        except (zenoh.ZError, ValueError) as e:
            raise ConfigError(f"zenoh: cannot set {path} = {json.dumps(value)}: {e}") from None
    return c


def open_session(
    cfg: RobotConfig,
    *,
    process: str | None = None,
    mode: str | None = None,
    should_stop: Callable[[], bool] = lambda: False,
    log: StructLogger | None = None,
) -> zenoh.Session:
    """Open a session; a client retries for ``connect_timeout_s``, in 0.5 s attempts so a stop is seen.

    ``process`` as for :func:`zenoh_config`. A ConfigError (bad settings, unreadable PEM file) is raised at
    the first attempt, never retried.
    """
    mode = mode or cfg.zenoh.mode
    if mode != "client":
        try:
            return zenoh.open(zenoh_config(cfg, process=process, mode=mode))
        except zenoh.ZError as e:
            raise SessionError(f"zenoh {mode} session: {e}") from None
    deadline = time.monotonic() + cfg.zenoh.connect_timeout_s
    attempts = 0
    while True:
        attempt_ms = max(50, min(500, int((deadline - time.monotonic()) * 1000)))
        try:
            return zenoh.open(zenoh_config(cfg, process=process, mode=mode, connect_timeout_ms=attempt_ms))
        except zenoh.ZError as e:
            attempts += 1
            text = str(e)
            if "Unable to connect" not in text or time.monotonic() >= deadline or should_stop():
                raise SessionError(
                    f"zenoh client: no router at {', '.join(cfg.zenoh.connect)} after {attempts} attempt(s) "
                    f"({cfg.zenoh.connect_timeout_s:g} s): {text.split(' at ')[0]}"
                ) from None
            if log is not None:
                log.every(
                    5.0,
                    "waiting-for-router",
                    logging.WARNING,
                    "waiting for router",
                    endpoints=list(cfg.zenoh.connect),
                    attempts=attempts,
                )
