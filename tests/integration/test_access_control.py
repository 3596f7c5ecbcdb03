"""Mutual TLS and the router's access-control list, over real links: who may drive the robot, who may set goals.

A ``rhex-servo router`` subprocess listens on ``tls/127.0.0.1:<free port>`` with the ACL that
runtime/security.py derives from keys.PROCESSES (default deny, one subject per certificate CN), using
certificates made by deploy/make-certs.sh. Client nodes run in this process with their own certificates.
The router runs with zenoh's access-control log at trace level, so every denied message is counted where
it was denied (the router), not only inferred from what did not arrive.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import os
import re
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import zenoh

from runtime import keys, security
from runtime.config import RobotConfig, load_config
from runtime.messages import ControllerState, GaitCommand, Goal, GoalReply, encode
from runtime.node import Node, SessionError
from runtime.pubsub import wait_matched, wait_queryable
from tests.fixtures.zenoh_net import REPO, Child, NotifySocket, free_port, test_config_text, wait_until

pytestmark = pytest.mark.integration

ROBOT = "test"
MAKE_CERTS = REPO / "deploy" / "make-certs.sh"
ACL_LOG = "zenoh::net::routing::interceptor::access_control=trace,zenoh_link_tls=warn,zenoh=error"
# One line per message judged against the permissions cached for its key (the uncached lines around
# "caching permissions for ..." are that cache being computed for every message kind, not messages).
_DENIED = re.compile(
    r"Using cached result: ([0-9a-f]{8,32}) is unauthorized to ([A-Za-z ]+?) \((ingress|egress)\) on (\S+)"
)
_FACE = re.compile(r"([0-9a-f]{8,32}) on \S*CertCommonName\(([A-Za-z0-9_-]+)\)")


@dataclass(frozen=True)
class Pki:
    """Our CA with a certificate per process and operator, and a foreign CA with look-alike names."""

    own: Path
    foreign: Path


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Pki:
    base = tmp_path_factory.mktemp("pki")
    own, foreign = base / "own", base / "foreign"
    subprocess.run(["sh", str(MAKE_CERTS), "--out", str(own)], check=True, capture_output=True, timeout=60)
    subprocess.run(
        ["sh", str(MAKE_CERTS), "--out", str(foreign), "--ca-name", "foreign CA", "supervisor", "router"],
        check=True,
        capture_output=True,
        timeout=60,
    )
    return Pki(own, foreign)


@dataclass
class SecureNet:
    """A router with mTLS + ACL on a free port, and a factory of client nodes with given certificates."""

    port: int
    base: RobotConfig
    router: Child
    pki: Pki

    def config(self, process: str, *, identity: str = "", cert_dir: Path | None = None) -> RobotConfig:
        """A client's configuration: our CA as root, the certificate of ``identity`` (default: the process)."""
        tls = security.tls_settings(
            enabled=True,
            cert_dir=str(cert_dir or self.pki.own),
            root_ca=str(self.pki.own / "ca.pem"),
            identity=identity,
        )
        return security.secured(self.base, tls, security.acl_settings(), process=process, role="client")

    def denied(self) -> collections.Counter[tuple[str, str, str, str]]:
        """(certificate CN, message, flow, key) → how many messages the router denied so far (its ACL log)."""
        text = re.sub(r"\x1b\[[0-9;]*m", "", self.router.stdout())  # zenoh's log goes to stdout
        cn = dict(_FACE.findall(text))
        return collections.Counter(
            (cn.get(zid, "?"), message, flow, key) for zid, message, flow, key in _DENIED.findall(text)
        )


def _start_router(config_path: Path, workdir: Path) -> Child:
    """``rhex-servo router`` (runtime.cli) with zenoh's own log on stderr, waited for by READY=1."""
    notify = NotifySocket()
    env = {k: v for k, v in os.environ.items() if k not in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID")}
    env.update({"NOTIFY_SOCKET": notify.path, "PYTHONUNBUFFERED": "1", "RUST_LOG": ACL_LOG})
    code = "import sys, zenoh; zenoh.init_log_from_env_or('error'); from runtime.cli import main; sys.exit(main())"
    argv = [sys.executable, "-c", code, "router", "--config", str(config_path)]
    stderr_path, stdout_path = workdir / "router.stderr", workdir / "router.stdout"
    with open(stderr_path, "wb") as err, open(stdout_path, "wb") as out:
        proc = subprocess.Popen(argv, cwd=REPO, env=env, stdout=out, stderr=err, stdin=subprocess.DEVNULL)
    child = Child("router", argv, proc, stderr_path, notify, stdout_path)
    child.wait_ready()
    return child


@pytest.fixture
def net(tmp_path: Path, pki: Pki) -> Iterator[SecureNet]:
    port = free_port()
    text = test_config_text(port, ROBOT).replace(f"tcp/127.0.0.1:{port}", f"tls/127.0.0.1:{port}")
    base_path = tmp_path / "robot.toml"
    base_path.write_text(text)
    base = load_config(base_path)
    # The router's own settings: the typed sections as deploy/etc/rhex-servo/robot.toml has them, and the
    # certificate name as its unit gives it (--set zenoh.tls.identity=router).
    router_path = tmp_path / "router.toml"
    tls = f'enabled = true\ncert_dir = {json.dumps(str(pki.own))}\nidentity = "router"'
    router_path.write_text(f"{text}\n[zenoh.tls]\n{tls}\n\n[zenoh.acl]\nenabled = true\n")
    assert load_config(router_path).zenoh.acl.enabled
    router = _start_router(router_path, tmp_path)
    try:
        yield SecureNet(port, base, router, pki)
    finally:
        router.stop(timeout_s=5.0)
        router.notify.close()


@pytest.fixture
def nodes() -> Iterator[Callable[..., Node]]:
    """Open client nodes (in this process, no signal handling); all closed at teardown."""
    opened: list[Node] = []

    def _open(name: str, cfg: RobotConfig, **kw: object) -> Node:
        node = Node(name, cfg, handle_signals=False, **kw).__enter__()  # type: ignore[arg-type]
        opened.append(node)
        return node

    try:
        yield _open
    finally:
        for n in reversed(opened):
            n.__exit__(None, None, None)


def _gait(source: str, seq: int, level: int = 1) -> GaitCommand:
    return GaitCommand(
        source=source, seq=seq, stamp_ns=time.monotonic_ns(), speed_level=level, forward_mps=0.1 * level, turn_radps=0.0
    )


N = 100
BLOCK = zenoh.CongestionControl.BLOCK  # for the tests' bursts, which count every put (docs/runtime.md)


def _burst(stream: keys.Stream) -> keys.Stream:
    """``stream`` published with congestion control BLOCK: a test burst in which every put must leave."""
    return dataclasses.replace(stream, congestion="block")


def wait_matching(node: Node, key: str) -> None:
    """Wait until ``node``'s session knows of a subscriber on ``key`` (zenoh filters on the writer's side:
    before that, a put is not even sent, so the router would have nothing to deny)."""
    probe = node.session.declare_publisher(key)
    try:
        wait_matched(probe, 5.0, f"seen by {node.name}")
    finally:
        probe.undeclare()


def test_only_the_supervisor_certificate_drives_the_robot(net: SecureNet, nodes: Callable[..., Node]) -> None:
    driver = nodes("driver", net.config("driver"))
    sniffer = nodes("telemetry", net.config("telemetry"))
    supervisor = nodes("supervisor", net.config("supervisor"))
    vision = nodes("vision", net.config("vision"))
    commands = driver.subscribe(keys.GAIT_COMMAND, max_age_s=None, delivery="fifo", capacity=4 * N)
    everything = sniffer.subscribe_any(keys.everything(ROBOT), capacity=8 * N)
    # 3 × N puts back to back: BLOCK, so that every one leaves its session and reaches the router's judgement
    authorised = supervisor.publisher(_burst(keys.GAIT_COMMAND))
    hostile = vision.publisher(_burst(keys.GAIT_COMMAND))  # a valid certificate, but CN "vision"
    key = keys.GAIT_COMMAND.key(ROBOT)
    authorised.wait_matched(5.0, "the driver, seen by the supervisor")
    hostile.wait_matched(5.0, "the driver, seen by vision")  # else vision's puts would not even be sent
    for i in range(N):
        authorised.publish(speed_level=1, forward_mps=0.1, turn_radps=0.0)
        hostile.publish(speed_level=3, forward_mps=0.3, turn_radps=0.0)
        # A forged message claiming to be the supervisor's: identity is the certificate, not the source field.
        vision.session.put(key, encode(_gait("supervisor", 10_000 + i, level=2)), congestion_control=BLOCK)
    got: list[GaitCommand] = []
    wait_until(lambda: got.extend(commands.drain()) or len(got) >= N, 5.0, "the driver's commands")
    blocked = ("vision", "Put", "ingress", key)
    # Once the router has denied all 2 × N of vision's puts, none of them can still be on its way to a reader:
    # the driver's and telemetry's buffers hold everything they will ever get from this burst.
    wait_until(lambda: net.denied()[blocked] >= 2 * N, 5.0, "the router to log every denied put")
    denied = net.denied()
    assert denied[blocked] == 2 * N  # every hostile and forged put, denied at the router
    got += commands.drain()
    assert [m.seq for m in got] == list(range(N))
    assert {(m.source, m.speed_level) for m in got} == {("supervisor", 1)}
    seen = [m for m in everything.drain() if isinstance(m, GaitCommand)]
    assert {(m.source, m.speed_level) for m in seen} == {("supervisor", 1)}, "telemetry saw a blocked command"
    assert not [d for d in denied if d[0] == "supervisor" and d[1] == "Put"]


def test_every_declared_stream_flows_and_only_to_its_declared_subscribers(
    net: SecureNet, nodes: Callable[..., Node]
) -> None:
    """The whole graph of keys.PROCESSES under the ACL: each publisher's messages reach exactly its readers."""
    import numpy as np

    from tests.unit.test_fuzz_messages import valid_message

    rng = np.random.default_rng(5)
    procs = [n for n in keys.PROCESSES if n not in ("router", "goal")]
    opened = {n: nodes(n, net.config(n)) for n in procs}
    streams = [s for s in keys.STREAMS if not s.queryable and s is not keys.HEALTH]
    subs = {(n, s.suffix): opened[n].subscribe_any(s.key(ROBOT), capacity=64) for n in procs for s in streams}
    publishers = {
        (n, s.suffix): opened[n].publisher(s) for n in procs for s in streams if s in keys.PROCESSES[n].outputs
    }
    expected = {
        (n, s.suffix): {
            p
            for p in procs
            if (p, s.suffix) in publishers
            and (p == n or keys.PROCESSES[n].subscribes_all or s in keys.PROCESSES[n].subscribes)
        }  # p == n: a session's own subscriber sees its own puts locally, without the router
        for n in procs
        for s in streams
    }
    got: dict[tuple[str, str], set[str]] = {k: set() for k in subs}
    header = ("source", "seq", "stamp_ns", "epoch_ns", "version")
    # A real route warm-up, so a repeat loop: a publisher's matching status turns true at its first matching
    # subscriber (its own session's, at once), not when every declared reader's declaration has reached the
    # router and come back, so each round publishes once on every key until every reader has heard from every
    # declared publisher (bounded; a put that DROP discards in one round is made up by the next).
    deadline = time.monotonic() + 5.0
    while any(got[k] != expected[k] for k in subs) and time.monotonic() < deadline:
        for pub in publishers.values():
            sample = valid_message(pub.stream.message, rng)
            pub.publish(**{k: getattr(sample, k) for k in pub.stream.message.__struct_fields__ if k not in header})
        time.sleep(0.05)
        for k, sub in subs.items():
            got[k] |= {m.source for m in sub.drain()}
    wrong = {k: (sorted(got[k]), sorted(expected[k])) for k in subs if got[k] != expected[k]}
    assert not wrong, wrong  # (reader, key): (sources received, sources declared)


def test_only_an_operator_may_set_the_goal(net: SecureNet, nodes: Callable[..., Node]) -> None:
    supervisor = nodes("supervisor", net.config("supervisor"))
    served: list[Goal] = []

    def handle(goal: Goal) -> GoalReply:
        served.append(goal)
        return supervisor.make(GoalReply, accepted=True, reason="ok", pose=goal.pose)

    supervisor.serve(keys.GOAL, handle)
    operator = nodes("goal", net.config("goal"), liveliness=False, health=False)  # CN "operator"
    wait_queryable(operator.session, keys.GOAL.key(ROBOT), 5.0, "the supervisor's goal queryable, seen by the operator")
    request = operator.make(Goal, kind="pose", pose=(0.0, -1.0, 0.0))
    replies = operator.query(keys.GOAL, request, timeout_s=2.0)
    assert replies, "no reply from the supervisor's goal queryable"
    assert isinstance(replies[0], GoalReply) and replies[0].accepted
    for cn in ("vision", "telemetry", "driver"):
        intruder = nodes(f"{cn}-goal", net.config("goal", identity=cn), liveliness=False, health=False)
        assert intruder.query(keys.GOAL, intruder.make(Goal, kind="snapshot"), timeout_s=0.5) == []
    assert [g.kind for g in served] == ["pose"]


def test_telemetry_may_only_subscribe(net: SecureNet, nodes: Callable[..., Node]) -> None:
    driver = nodes("driver", net.config("driver"))
    commands = driver.subscribe(keys.GAIT_COMMAND, max_age_s=None, delivery="fifo", capacity=64)
    operator = nodes("echo", net.config("echo"), liveliness=False, health=False)  # CN "operator": reads all
    everything = operator.subscribe_any(keys.everything(ROBOT), capacity=256)
    telemetry = nodes("telemetry", net.config("telemetry"))
    for stream in (keys.GAIT_COMMAND, keys.CONTROL_STATE):
        wait_matching(telemetry, stream.key(ROBOT))
    for i in range(10):  # a burst the router must count whole: BLOCK
        telemetry.session.put(keys.GAIT_COMMAND.key(ROBOT), encode(_gait("telemetry", i)), congestion_control=BLOCK)
        state = ControllerState(
            source="telemetry", seq=i, stamp_ns=time.monotonic_ns(), mode="f1", u_forward_mps=0.1, u_turn_radps=0.0
        )
        telemetry.session.put(keys.CONTROL_STATE.key(ROBOT), encode(state), congestion_control=BLOCK)
    for stream in (keys.GAIT_COMMAND, keys.CONTROL_STATE):
        blocked = ("telemetry", "Put", "ingress", stream.key(ROBOT))
        wait_until(lambda b=blocked: net.denied()[b] >= 10, 5.0, f"telemetry's puts on {stream.suffix} denied")
        assert net.denied()[blocked] == 10
    assert commands.drain() == []
    assert {type(m).__name__ for m in everything.drain() if m.source == "telemetry"} <= {"Health"}  # its own only


def test_a_process_holds_only_its_own_liveliness_token(net: SecureNet, nodes: Callable[..., Node]) -> None:
    watcher = nodes("supervisor", net.config("supervisor"))
    changes: list[tuple[str, bool]] = []
    watcher.watch_alive(lambda name, alive: changes.append((name, alive)))
    nodes("driver", net.config("driver"))
    vision = nodes("vision", net.config("vision"))
    vision.session.liveliness().declare_token(keys.alive_key(ROBOT, "driver2"))  # pretend to be another process
    wait_until(lambda: ("vision", True) in changes and ("driver", True) in changes, 5.0, "the real tokens")
    spoof = ("vision", "Liveliness Token", "ingress", keys.alive_key(ROBOT, "driver2"))
    wait_until(lambda: net.denied()[spoof], 5.0, f"the router to deny {spoof}")
    assert ("driver2", True) not in changes
    # an answer that lists the real tokens (an empty one would prove nothing) and not the spoofed one
    listed = wait_until(
        lambda: (names := watcher.alive_processes()) >= {"vision", "driver"} and names,
        5.0,
        "a liveliness query listing vision and the driver",
    )
    assert "driver2" not in listed


def _raw_client(port: int, ca: Path, cert: Path | None, key: Path | None, endpoint: str = "tls") -> zenoh.Config:
    c = zenoh.Config()
    entries: dict[str, object] = {
        "mode": "client",
        "connect/endpoints": [f"{endpoint}/127.0.0.1:{port}"],
        "scouting/multicast/enabled": False,
        "connect/timeout_ms": 800,
        "transport/link/tls/root_ca_certificate": str(ca),
    }
    if cert is not None and key is not None:
        entries.update(
            {
                "transport/link/tls/connect_certificate": str(cert),
                "transport/link/tls/connect_private_key": str(key),
                "transport/link/tls/enable_mtls": True,
            }
        )
    for k, v in entries.items():
        c.insert_json5(k, json.dumps(v))
    return c


def test_a_certificate_from_a_foreign_ca_is_refused(net: SecureNet, nodes: Callable[..., Node]) -> None:
    # Through the node base: a look-alike "supervisor" certificate signed by another CA.
    cfg = net.config("supervisor", cert_dir=net.pki.foreign)
    cfg = load_config_with(cfg, connect_timeout_s=0.8)
    with pytest.raises(SessionError):
        Node("supervisor", cfg, handle_signals=False).__enter__()
    own, foreign = net.pki.own, net.pki.foreign
    refused = {
        "no client certificate": _raw_client(net.port, own / "ca.pem", None, None),
        "plain tcp to the TLS port": _raw_client(net.port, own / "ca.pem", None, None, endpoint="tcp"),
        "foreign CA, raw session": _raw_client(
            net.port, own / "ca.pem", foreign / "supervisor.pem", foreign / "supervisor.key"
        ),
        # The other direction: a client that trusts only the foreign CA refuses our router.
        "router not signed by the trusted CA": _raw_client(
            net.port, foreign / "ca.pem", own / "supervisor.pem", own / "supervisor.key"
        ),
    }
    for what, c in refused.items():
        with pytest.raises(zenoh.ZError):
            zenoh.open(c).close()
            pytest.fail(f"{what}: the session opened")
    # The same client with our CA's certificate is let in (so the refusals above are about the certificate).
    zenoh.open(_raw_client(net.port, own / "ca.pem", own / "supervisor.pem", own / "supervisor.key")).close()
    assert "UnknownIssuer" in net.router.stdout()  # the router's own account of the refusals


def load_config_with(cfg: RobotConfig, **zenoh_fields: float) -> RobotConfig:
    import msgspec

    return msgspec.structs.replace(cfg, zenoh=msgspec.structs.replace(cfg.zenoh, **zenoh_fields))


def test_acl_matches_the_declared_io_of_every_process() -> None:
    """Offline: the table the router gets, read back rule by rule against keys.PROCESSES."""
    acl = security.access_control(ROBOT)
    subjects = {sub["id"] for sub in acl["subjects"]}
    assert subjects == set(keys.PROCESSES) - {"router", "goal"} | {"operator"}  # host and tools are no subjects
    for name, io in keys.PROCESSES.items():
        if name not in subjects:
            continue
        for stream in keys.STREAMS:
            if stream.queryable:
                continue
            k = stream.key(ROBOT, name if "{process}" in stream.suffix else None)
            may_put = stream in io.outputs
            assert security.allowed(acl, name, "put", "ingress", k) == may_put, (name, k)
            may_read = io.subscribes_all or stream in io.subscribes
            assert security.allowed(acl, name, "put", "egress", k) == may_read, (name, k)
        for other in keys.PROCESSES:
            own = security.allowed(acl, name, "liveliness_token", "ingress", keys.alive_key(ROBOT, other))
            assert own == (other == name)
    goal = keys.GOAL.key(ROBOT)
    assert [n for n in (*keys.PROCESSES, "operator") if security.allowed(acl, n, "query", "ingress", goal)] == [
        "operator"
    ]
    assert [n for n in keys.PROCESSES if security.allowed(acl, n, "declare_queryable", "ingress", goal)] == [
        "supervisor"
    ]
    drive = keys.GAIT_COMMAND.key(ROBOT)
    assert [n for n in (*keys.PROCESSES, "operator") if security.allowed(acl, n, "put", "ingress", drive)] == [
        "supervisor"
    ]
    assert not security.allowed(acl, "nobody", "declare_subscriber", "ingress", drive)
    # telemetry puts nothing but its own health
    tele = [g for g in security.process_grants(ROBOT, "telemetry", keys.PROCESSES["telemetry"]) if "put" in g.messages]
    assert {k for g in tele if "ingress" in g.flows for k in g.key_exprs} == {keys.health_key(ROBOT, "telemetry")}


def test_unsafe_or_broken_settings_are_refused_naming_the_field(tmp_path: Path, pki: Pki) -> None:
    """Offline: what security.py refuses before any session is opened (a configuration error, exit code 2)."""
    base = load_config(None, ["zenoh.connect=['tls/127.0.0.1:7447']", "router.listen=['tls/127.0.0.1:7447']"])
    tls = security.tls_settings(enabled=True, cert_dir=str(pki.own))
    off, acl_on = security.tls_settings(), security.acl_settings(enabled=True)
    with pytest.raises(security.SecurityError, match=r"^zenoh\.acl\.enabled: .*enable zenoh\.tls"):
        security.secured(base, off, acl_on, process="x", role="router")
    plain = load_config(None, ["zenoh.connect=['tcp/127.0.0.1:7447']"])
    with pytest.raises(
        security.SecurityError, match=r"^zenoh\.connect: .*tls/HOST:PORT.*, got \['tcp/127\.0\.0\.1:7447'\]"
    ):
        security.secured(plain, tls, security.acl_settings(), process="vision", role="client")
    with pytest.raises(security.SecurityError, match=r"^router\.listen: "):
        security.secured(load_config(), tls, acl_on, process="router", role="router")
    missing = security.tls_settings(enabled=True, cert_dir=str(tmp_path))
    with pytest.raises(security.SecurityError, match=rf"^zenoh\.tls\.root_ca: cannot read {tmp_path}/ca\.pem"):
        security.secured(base, missing, security.acl_settings(), process="vision", role="client")
    (tmp_path / "ca.pem").write_text("not a certificate\n")
    with pytest.raises(security.SecurityError, match=r"^zenoh\.tls\.root_ca: .* is not a PEM file"):
        security.secured(base, missing, security.acl_settings(), process="vision", role="client")
    with pytest.raises(security.SecurityError, match=r"operators: \['vision'\] are process names"):
        security.access_control(ROBOT, operators=("vision",))
    nothing = security.security_entries(off, security.acl_settings(), process="vision", role="client", robot_id=ROBOT)
    assert nothing == {}  # TLS off: nothing changes
    ok = security.secured(base, tls, security.acl_settings(), process="goal", role="client")
    assert ok.zenoh.tls.identity == "operator" and ok.zenoh.extra == {}
    entries = security.session_entries(ok, process=None, role="client", connect=ok.zenoh.connect, listen=())
    assert entries["transport/link/tls/connect_certificate"] == str(pki.own / "operator.pem")
    assert "access_control" not in entries
