"""Mutual TLS and the router's access-control list, built from our configuration and ``keys.PROCESSES``.

Every process joins the robot's zenoh network as a client of the router over ``tls/…`` with a certificate
whose common name (CN) is its process name, signed by the robot's own CA (``deploy/make-certs.sh``). The
router requires and verifies client certificates (``enable_mtls``) and applies an access-control list with
``default_permission = "deny"`` in which each CN is a subject. The rules are derived from the declared I/O of
each process (:data:`runtime.keys.PROCESSES`), so the ACL cannot drift from the code:

* a process may ``put`` only its declared ``publishes`` keys plus its own ``health/<name>``, and hold only its
  own ``alive/<name>`` liveliness token — so only the ``supervisor`` CN may put on ``drive/command``;
* it may subscribe (and is sent samples) only on its declared ``subscribes`` keys; ``subscribes_all``
  (telemetry) reads every key of the robot but puts on none but its own health;
* ``serves`` (the supervisor's ``control/goal`` queryable) and ``queries``: only the ``operator`` CNs
  (``[acl] operators``) may query ``control/goal``; the goal tool is not a process of the robot;
* an operator may also watch every key and liveliness (read-only ground station, ``rhex-servo echo``).

Zenoh 1.x clients filter on the writer's side: a publisher sends only when the router has told it of a
matching subscriber. Every process is therefore granted ``declare_subscriber`` *egress* on ``rhex/<id>/**``
(it learns who subscribes to what — wildcard subscribers such as telemetry's included), and a querier
``declare_queryable`` egress; without those an authorised put never leaves its process. What a process may
*put* is checked on ingress at the router, whatever the client's own session believes.

The settings are the typed sections ``[zenoh.tls]`` and ``[zenoh.acl]`` of the configuration
(:class:`~runtime.config.TlsSection`, :class:`~runtime.config.AclSection`, validated by ``runtime.config``).
The functions here are pure: they turn them into zenoh json5 paths → values, which
:func:`runtime.session.zenoh_config` inserts for one session (:func:`session_entries`; the router's session gets
the ACL, derived at its start from ``[robot] id``), before ``[zenoh.extra]``, the escape hatch, whose entries win.
``python -m runtime.security`` prints the ACL or the ``--set`` arguments a systemd unit gives its process.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar

import msgspec
from msgspec import Meta

from runtime import keys
from runtime.config import AclSection, ConfigError, RobotConfig, TlsSection, default_config, load_config

ROUTER = "router"
OPERATOR = "operator"
"""Default CN of the operator's tools (``rhex-servo goal``, ``rhex-servo echo``)."""

TOOLS = frozenset({"goal", "echo"})
"""Process names that are operator tools, not processes of the robot: they present an operator certificate."""

TLS_PREFIX = "transport/link/tls"
ACL_KEY = "access_control"
PROTOCOLS_KEY = "transport/link/protocols"

AclMessage = Literal[
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "declare_queryable",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
]
Flow = Literal["ingress", "egress"]
Role = Literal["router", "client"]
CN = Annotated[str, Meta(pattern=r"^[A-Za-z0-9_-]{1,32}$")]


class SecurityError(ConfigError):
    """A security setting that cannot work (missing certificate, plain endpoint with TLS on, ...)."""


# ---------------------------------------------------------------------------------------------------------
# settings: the [zenoh.tls] and [zenoh.acl] sections of runtime.config

TlsSettings = TlsSection
"""``[zenoh.tls]`` (defined with the rest of the schema in runtime/config.py)."""
AclSettings = AclSection
"""``[zenoh.acl]`` (defined with the rest of the schema in runtime/config.py)."""


_Section = TypeVar("_Section", bound=msgspec.Struct)


def _section(kind: type[_Section], default: _Section, field: str, fields: Mapping[str, Any]) -> _Section:
    try:
        return msgspec.convert({**msgspec.to_builtins(default), **fields}, kind)
    except msgspec.ValidationError as e:
        raise ConfigError(f"{field}: {e}") from None


def tls_settings(**fields: Any) -> TlsSection:
    """``[zenoh.tls]`` with the embedded defaults and ``fields`` changed, validated (for code and tests)."""
    return _section(TlsSection, default_config().zenoh.tls, "zenoh.tls", fields)


def acl_settings(**fields: Any) -> AclSection:
    """``[zenoh.acl]`` with the embedded defaults and ``fields`` changed, validated."""
    return _section(AclSection, default_config().zenoh.acl, "zenoh.acl", fields)


@dataclass(frozen=True)
class TlsFiles:
    """The three PEM files one session uses."""

    root_ca: str
    certificate: str
    private_key: str


def identity_of(process: str | None, tls: TlsSection | None = None) -> str:
    """The certificate CN a session presents: ``[zenoh.tls] identity``, else its process name (tools: operator).

    Raises SecurityError naming ``zenoh.tls.identity`` when neither is known (a session opened without its
    process name): guessing a certificate would be worse than refusing to start.
    """
    if tls is not None and tls.identity:
        return tls.identity
    if process is None:
        raise SecurityError(
            "zenoh.tls.identity: this session was opened without a process name, so it cannot pick its "
            "certificate; set zenoh.tls.identity (or pass process= to runtime.session.open_session)"
        )
    return OPERATOR if process in TOOLS else keys.check_name("process name", process)


def tls_files(tls: TlsSection, process: str | None) -> TlsFiles:
    """Resolve the CA, certificate and key paths of ``process`` (no file is read)."""
    ident = identity_of(process, tls)
    base = Path(tls.cert_dir)
    return TlsFiles(
        root_ca=tls.root_ca or str(base / "ca.pem"),
        certificate=tls.certificate or str(base / f"{ident}.pem"),
        private_key=tls.private_key or str(base / f"{ident}.key"),
    )


# ---------------------------------------------------------------------------------------------------------
# the zenoh TLS entries


def endpoint_protocol(endpoint: str) -> str:
    """``tls/127.0.0.1:7447`` → ``tls``."""
    return endpoint.split("/", 1)[0]


def tls_entries(
    files: TlsFiles,
    role: Role,
    *,
    verify_name_on_connect: bool = True,
    listens: bool | None = None,
    protocols: Sequence[str] = ("tls",),
) -> dict[str, Any]:
    """``transport/link/tls/*`` entries for a router (listens; also connects to other routers) or a client.

    ``enable_mtls`` is needed on both sides: the router then requires a client certificate, and a client
    only presents its certificate when it is set. A session that listens (a router; a peer with listen
    endpoints: ``listens``, default ``role == "router"``) also gets the listen certificate and the protocol
    whitelist ``protocols`` (``["tls"]``: nothing but TLS is accepted).
    """
    entries: dict[str, Any] = {
        f"{TLS_PREFIX}/root_ca_certificate": files.root_ca,
        f"{TLS_PREFIX}/enable_mtls": True,
        f"{TLS_PREFIX}/connect_certificate": files.certificate,
        f"{TLS_PREFIX}/connect_private_key": files.private_key,
        f"{TLS_PREFIX}/verify_name_on_connect": verify_name_on_connect,
    }
    if listens is None:
        listens = role == "router"
    if listens:
        entries[f"{TLS_PREFIX}/listen_certificate"] = files.certificate
        entries[f"{TLS_PREFIX}/listen_private_key"] = files.private_key
        entries[PROTOCOLS_KEY] = list(dict.fromkeys(protocols))
    return entries


def check_endpoints(field: str, endpoints: Iterable[str], exempt: Iterable[str] = ()) -> None:
    """Raise SecurityError unless every endpoint is ``tls/…`` or exempt (a plain link bypasses the certificates)."""
    allowed_plain = set(exempt)
    plain = [e for e in endpoints if not e.startswith("tls/") and e not in allowed_plain]
    if plain:
        raise SecurityError(
            f"{field}: with zenoh.tls enabled every endpoint must be tls/HOST:PORT "
            f"(or in zenoh.tls.plain_endpoints), got {plain}"
        )


def check_files(files: TlsFiles, field: str = "zenoh.tls") -> None:
    """Raise SecurityError naming the file that is missing or unreadable (checked at start, not at connect)."""
    for name in ("root_ca", "certificate", "private_key"):
        path = getattr(files, name)
        try:
            with open(path, "rb") as f:
                head = f.read(64)
        except OSError as e:
            raise SecurityError(f"{field}.{name}: cannot read {path}: {e.strerror or e}") from None
        if b"-----BEGIN " not in head:
            raise SecurityError(f"{field}.{name}: {path} is not a PEM file")


# ---------------------------------------------------------------------------------------------------------
# the access-control list


@dataclass(frozen=True)
class Grant:
    """One allow rule of one subject: these ``messages`` in these ``flows`` on these key expressions."""

    subject: str
    purpose: str
    messages: tuple[AclMessage, ...]
    flows: tuple[Flow, ...]
    key_exprs: tuple[str, ...]

    @property
    def rule_id(self) -> str:
        return f"{self.subject}:{self.purpose}"

    def rule(self) -> dict[str, Any]:
        return {
            "id": self.rule_id,
            "permission": "allow",
            "flows": list(self.flows),
            "messages": list(self.messages),
            "key_exprs": list(self.key_exprs),
        }


def _stream_keys(robot_id: str, streams: Iterable[keys.Stream[Any]], process: str) -> tuple[str, ...]:
    out: list[str] = []
    for s in streams:
        k = s.key(robot_id, process if "{process}" in s.suffix else None)
        if k not in out:
            out.append(k)
    return tuple(out)


def _reading(subject: str, key_exprs: tuple[str, ...]) -> list[Grant]:
    """Subscribe to ``key_exprs`` and be sent their samples."""
    return [
        Grant(subject, "subscribe", ("declare_subscriber",), ("ingress",), key_exprs),
        Grant(subject, "receive", ("put",), ("egress",), key_exprs),
    ]


def _watching_alive(subject: str, robot_id: str) -> list[Grant]:
    """Follow every liveliness token of the robot (subscriber and query, and the tokens and replies sent)."""
    alive = (keys.all_alive(robot_id),)
    return [
        Grant(subject, "watch-alive", ("declare_liveliness_subscriber", "liveliness_query"), ("ingress",), alive),
        Grant(subject, "alive-tokens", ("liveliness_token", "reply"), ("egress",), alive),
    ]


def _querying(subject: str, key_exprs: tuple[str, ...]) -> list[Grant]:
    """Query ``key_exprs`` and be sent the replies (and the queryables' declarations, for routing)."""
    return [
        Grant(subject, "query", ("query",), ("ingress",), key_exprs),
        Grant(subject, "query-replies", ("reply", "declare_queryable"), ("egress",), key_exprs),
    ]


def process_grants(robot_id: str, name: str, io: keys.ProcessIO) -> list[Grant]:
    """What the process ``name`` may do, from its declared I/O (see the module docstring)."""
    own = _stream_keys(robot_id, io.outputs, name)  # publishes + health/<name>
    grants = [
        Grant(name, "publish", ("put",), ("ingress",), own),
        # Writer-side filtering: a publisher sends only to subscribers it was told of. It is told of every
        # subscriber of the robot (wildcard ones included, e.g. telemetry's rhex/<id>/**); what it may put
        # is still only ``own``, checked on ingress.
        Grant(name, "publish-matching", ("declare_subscriber",), ("egress",), (keys.everything(robot_id),)),
        Grant(name, "alive", ("liveliness_token",), ("ingress",), (keys.alive_key(robot_id, name),)),
    ]
    reads = (keys.everything(robot_id),) if io.subscribes_all else _stream_keys(robot_id, io.subscribes, name)
    grants += _reading(name, reads)
    if io.watches_alive:
        grants += _watching_alive(name, robot_id)
    served = _stream_keys(robot_id, io.serves, name)
    grants += [
        Grant(name, "serve", ("declare_queryable", "reply"), ("ingress",), served),
        Grant(name, "serve-queries", ("query",), ("egress",), served),
    ]
    grants += _querying(name, _stream_keys(robot_id, io.queries, name))
    return [g for g in grants if g.key_exprs]


def operator_grants(robot_id: str, operator: str, processes: Mapping[str, keys.ProcessIO]) -> list[Grant]:
    """An operator: query every queryable some process serves; watch every key and liveliness read-only."""
    queryables = tuple(dict.fromkeys(k for n, io in processes.items() for k in _stream_keys(robot_id, io.serves, n)))
    grants = _querying(operator, queryables)
    grants += _reading(operator, (keys.everything(robot_id),))
    grants += _watching_alive(operator, robot_id)
    return [g for g in grants if g.key_exprs]


def access_control(
    robot_id: str,
    *,
    processes: Mapping[str, keys.ProcessIO] | None = None,
    operators: Sequence[str] = (OPERATOR,),
) -> dict[str, Any]:
    """The router's ``access_control`` table: default deny, one subject (a certificate CN) per process."""
    keys.robot_root(robot_id)
    procs = keys.PROCESSES if processes is None else processes
    overlap = sorted(set(operators) & set(procs))
    if overlap:
        raise SecurityError(f"zenoh.acl.operators: {overlap} are process names; an operator needs its own CN")
    by_subject: dict[str, list[Grant]] = {}
    for name, io in procs.items():
        # The router is the ACL's host (its own session is local, never a remote face); the tools present an
        # operator certificate, so their process names are no subjects.
        if name != ROUTER and name not in TOOLS:
            by_subject[name] = process_grants(robot_id, name, io)
    for op in operators:
        by_subject[keys.check_name("operator CN", op)] = operator_grants(robot_id, op, procs)
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for subject, grants in by_subject.items():
        if not grants:
            continue
        subjects.append({"id": subject, "cert_common_names": [subject]})
        rules += [g.rule() for g in grants]
        policies.append({"id": subject, "rules": [g.rule_id for g in grants], "subjects": [subject]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def allowed(acl: Mapping[str, Any], cn: str, message: AclMessage, flow: Flow, key: str) -> bool:
    """Whether ``acl`` lets the subject with certificate CN ``cn`` do this (an offline check for docs/tests).

    Key matching supports the ``*`` and ``**`` chunks this module writes; the router's own matcher is zenoh's.
    """
    subjects = {s["id"] for s in acl["subjects"] if cn in s.get("cert_common_names", ())}
    rule_ids = {r for p in acl["policies"] if subjects & set(p["subjects"]) for r in p["rules"]}
    for rule in acl["rules"]:
        if rule["id"] in rule_ids and message in rule["messages"] and flow in rule["flows"]:
            if any(key_matches(expr, key) for expr in rule["key_exprs"]):
                permission: str = rule["permission"]
                return permission == "allow"
    default_permission: str = acl["default_permission"]
    return default_permission == "allow"


def key_matches(expr: str, key: str) -> bool:
    """Does the key expression ``expr`` (chunks, ``*`` = one chunk, ``**`` = any number) match ``key``?"""

    def match(e: list[str], k: list[str]) -> bool:
        if not e:
            return not k
        if e[0] == "**":
            return any(match(e[1:], k[i:]) for i in range(len(k) + 1))
        return bool(k) and (e[0] == "*" or e[0] == k[0]) and match(e[1:], k[1:])

    return match(expr.split("/"), key.split("/"))


# ---------------------------------------------------------------------------------------------------------
# putting it together: the entries of one session


def security_entries(
    tls: TlsSection,
    acl: AclSection,
    *,
    process: str | None,
    role: Role,
    robot_id: str,
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
) -> dict[str, Any]:
    """The zenoh entries for one session (empty with TLS off). Raises SecurityError on an unsafe mix.

    The configuration schema already refuses these mixes at load; they are checked again here because a
    session can be given other endpoints than the configuration's (``zenoh_config(connect=...)``).
    """
    if acl.enabled and not tls.enabled:
        raise SecurityError("zenoh.acl.enabled: the ACL identifies processes by certificate; enable zenoh.tls")
    if not tls.enabled:
        return {}
    if acl.enabled and tls.plain_endpoints:
        raise SecurityError("zenoh.tls.plain_endpoints: expected none with zenoh.acl enabled")
    prefix = "router" if role == "router" else "zenoh"
    check_endpoints(f"{prefix}.connect", connect, tls.plain_endpoints)
    check_endpoints(f"{prefix}.listen", listen, tls.plain_endpoints)
    protocols = ["tls", *(endpoint_protocol(e) for e in (*listen, *connect) if not e.startswith("tls/"))]
    entries = tls_entries(
        tls_files(tls, process),
        role,
        verify_name_on_connect=tls.verify_name_on_connect,
        listens=role == "router" or bool(listen),
        protocols=protocols,
    )
    if role == "router" and acl.enabled:
        entries[ACL_KEY] = access_control(robot_id, operators=acl.operators)
    return entries


def session_entries(
    cfg: RobotConfig, *, process: str | None, role: Role, connect: Sequence[str], listen: Sequence[str]
) -> dict[str, Any]:
    """What :func:`runtime.session.zenoh_config` inserts for one session: :func:`security_entries` of
    ``[zenoh.tls]``/``[zenoh.acl]``, after checking that the PEM files can be read (so a missing or
    unreadable key is a configuration error at start, exit code 2, naming the field and the path)."""
    z = cfg.zenoh
    entries = security_entries(
        z.tls, z.acl, process=process, role=role, robot_id=cfg.robot.id, connect=connect, listen=listen
    )
    if z.tls.enabled:
        check_files(tls_files(z.tls, process))
    return entries


def secured(cfg: RobotConfig, tls: TlsSection, acl: AclSection, *, process: str, role: Role) -> RobotConfig:
    """``cfg`` with ``[zenoh.tls]``/``[zenoh.acl]`` replaced, for a session of ``process`` in ``role``.

    The identity is resolved to ``process``'s certificate name (so the result works whatever name the
    session is opened with), the whole configuration is validated again by the schema, and the entries
    and PEM files are checked as at a session's start.
    """
    if tls.enabled and not tls.identity:
        tls = msgspec.structs.replace(tls, identity=identity_of(process, tls))
    if role == "router":
        connect, listen = cfg.router.connect, cfg.router.listen
    else:
        connect, listen = cfg.zenoh.connect, cfg.zenoh.listen
    security_entries(tls, acl, process=process, role=role, robot_id=cfg.robot.id, connect=connect, listen=listen)
    data = msgspec.to_builtins(cfg)
    data["zenoh"]["tls"], data["zenoh"]["acl"] = msgspec.to_builtins(tls), msgspec.to_builtins(acl)
    try:
        out = msgspec.convert(data, RobotConfig)
    except msgspec.ValidationError as e:
        raise SecurityError(str(e)) from None
    if tls.enabled:
        check_files(tls_files(tls, process))
    return out


# ---------------------------------------------------------------------------------------------------------
# the --set arguments of a systemd unit


def unit_arguments(process: str, cert_dir: str = "%d") -> list[str]:
    """The ``--set`` arguments of a systemd unit: its certificates are in ``cert_dir`` (``%d``, the unit's
    credentials directory, where ``LoadCredential=`` put them) under its process's certificate name.

    Everything else (TLS and ACL on, the endpoints) is in robot.toml. The identity is given explicitly, so the
    unit names the credentials it loads whatever name the process opens its session with.
    """
    return [f"--set=zenoh.tls.cert_dir={cert_dir}", f"--set=zenoh.tls.identity={identity_of(process)}"]


# ---------------------------------------------------------------------------------------------------------
# python -m runtime.security


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m runtime.security", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    p_acl = sub.add_parser("acl", help="print the router's access_control table as JSON")
    p_acl.add_argument("--config", default=None, help="robot.toml (for [robot] id and [zenoh.acl] operators)")
    p_acl.add_argument("--robot-id", default=None, help="robot id (instead of the configuration's)")
    p_acl.add_argument("--operator", action="append", default=None, help="operator CN (repeatable)")
    p_args = sub.add_parser("args", help="print the --set arguments a systemd unit gives its process")
    p_args.add_argument("process")
    p_args.add_argument("--cert-dir", default="%d", help="where the unit's certificates are (default: %%d)")
    args = parser.parse_args(argv)
    try:
        if args.cmd == "args":
            for a in unit_arguments(args.process, args.cert_dir):
                sys.stdout.write(a + "\n")
            return 0
        cfg = load_config(args.config)
        operators = tuple(args.operator) if args.operator else cfg.zenoh.acl.operators
        acl = access_control(args.robot_id or cfg.robot.id, operators=operators)
        sys.stdout.write(json.dumps(acl, indent=2) + "\n")
        return 0
    except (ConfigError, keys.KeyLayoutError, OSError, ValueError) as e:
        sys.stderr.write(f"python -m runtime.security: {e}\n")
        return 2


if __name__ == "__main__":
    sys.exit(main())
