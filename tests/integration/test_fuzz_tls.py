"""Hostile input over mutual TLS with the router's access-control list on, against the running graph.

The graph of runtime/harness/graph.py (router, sim-robot on the test CAN bus, capture, vision, pose, an idle
supervisor, driver — separate OS processes) runs with ``[zenoh.tls]`` and ``[zenoh.acl]`` on, every process
presenting its own certificate from deploy/make-certs.sh (identity given per process, as each systemd unit
does). The test's observer presents the operator certificate (it may read every key and set goals).

For every key some process subscribes to, the key's legitimate publisher is paused (SIGSTOP) so that what
the subscribers count is the attack alone, and then

1. sessions holding *unauthorised* certificates — a CN the ACL does not know (``intruder``, signed by the
   robot's CA) and a known CN that may not put on the key (``telemetry``) — put the hostile payload set of the
   plain hostile-input test (tests/integration/test_safety_chain.py, imported); the subscribers' Health
   counters show that nothing was even received;
2. a session holding an *authorised* certificate — a fresh key with the CN of the key's publisher, signed by
   the robot's CA, as an attacker who stole the CA key (or the publisher's key) would hold — puts the same
   set; the ACL lets it through, every subscriber receives every payload, accepts none, and counts each one
   as a rejection (or as dropped by its ring buffer, which is counted too).

Throughout, the supervisor is idle (it never asks to walk), so any walking GAIT_CMD frame on the CAN bus would
be forged: there must be none; and no process may die.
"""

from __future__ import annotations

import contextlib
import json
import shutil
import subprocess
import threading
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from runtime import keys, security
from runtime.harness.graph import PROCESSES, ROBOT, Graph, GraphError, GraphSpec, is_walk_cmd, observer_config
from runtime.messages import Health, MessageError, Reject, decode
from runtime.pubsub import wait_matched
from tests.integration.test_safety_chain import _hostile_payloads

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[2]
MAKE_CERTS = REPO / "deploy" / "make-certs.sh"
ROUNDS = 2  # the hostile set is sent this many times per key (the random payload differs each time)
BLOCK = zenoh.CongestionControl.BLOCK  # the attacks are bursts counted put by put: none may be dropped on the way
REJECTIONS = tuple(r.value for r in Reject)
DROPPED = ("overwritten", "overflow")  # a ring(1)/fifo subscription drops unchecked samples, and counts them


def make_pki(base: Path) -> tuple[Path, Path]:
    """The robot's PKI (every process, the operator, and ``intruder``) and the attacker's certificates: fresh
    keys with the publishers' CNs, signed by the robot's CA."""
    own, stolen = base / "own", base / "stolen"
    subprocess.run(
        [
            "sh",
            str(MAKE_CERTS),
            "--out",
            str(own),
            "router",
            "capture",
            "vision",
            "pose",
            "supervisor",
            "driver",
            "sim_robot",
            "telemetry",
            "operator",
            "intruder",
        ],
        check=True,
        capture_output=True,
        timeout=60,
    )
    stolen.mkdir()
    for name in ("ca.pem", "ca.key"):
        shutil.copy2(own / name, stolen / name)
    publishers = sorted({p for s in subscribed_streams() for p in keys.publishers_of(s)})
    subprocess.run(
        ["sh", str(MAKE_CERTS), "--out", str(stolen), *publishers], check=True, capture_output=True, timeout=60
    )
    return own, stolen


def subscribed_streams() -> list[keys.Stream]:
    """Every key some process subscribes to (the plain hostile-input test's set)."""
    return sorted(
        {s for p in keys.PROCESSES.values() for s in p.subscribes if "{process}" not in s.suffix},
        key=lambda s: s.suffix,
    )


def tls_client(port: int, certs: Path, cn: str, ca: Path) -> Any:
    """A raw zenoh client (independent of the runtime's session code) presenting ``certs/<cn>.pem``."""
    c = observer_config([f"tls/127.0.0.1:{port}"])
    files = security.TlsFiles(str(ca), str(certs / f"{cn}.pem"), str(certs / f"{cn}.key"))
    security.check_files(files)
    for k, v in security.tls_entries(files, "client").items():
        c.insert_json5(k, json.dumps(v))
    return zenoh.open(c)


class TlsGraph(Graph):
    """The fixture graph with every process on its own certificate, and an operator observer."""

    def __init__(self, spec: GraphSpec, certs: Path) -> None:
        super().__init__(spec)
        self.certs = certs
        text = self.config_path.read_text().replace(f"tcp/127.0.0.1:{self.port}", f"tls/127.0.0.1:{self.port}")
        self.config_path.write_text(
            f"{text}\n[zenoh.tls]\nenabled = true\ncert_dir = {json.dumps(str(certs))}\n\n[zenoh.acl]\nenabled = true\n"
        )
        self.spec.router_overrides = ("zenoh.tls.identity=router",)

    def argv(self, name: str, *extra: str) -> tuple[list[str], str]:
        args, module = super().argv(name, *extra)
        return [*args, "--set", f"zenoh.tls.identity={name}"], module  # as each unit does

    def _open_observer(self) -> None:
        self.session = tls_client(self.port, self.certs, "operator", self.certs / "ca.pem")
        self.truth = self._recorder(keys.SIM_TRUTH)
        self.status = self._recorder(keys.DRIVER_STATUS)
        self.commands = self._recorder(keys.GAIT_COMMAND)
        self.state = self._recorder(keys.CONTROL_STATE)
        self.poses = self._recorder(keys.POSE)


class HealthBoard:
    """The latest Health of every process with its arrival time (the operator may read health/*)."""

    def __init__(self, session: Any) -> None:
        self._latest: dict[str, tuple[float, Health]] = {}
        self._cond = threading.Condition()
        self._sub = session.declare_subscriber(keys.key(ROBOT, "health/*"), self._on)

    def _on(self, sample: Any) -> None:
        try:
            msg = decode(sample.payload.to_bytes(), Health)
        except MessageError:
            return
        with self._cond:
            self._latest[msg.process] = (time.monotonic(), msg)
            self._cond.notify_all()

    def fresh(self, names: Sequence[str], after: float, timeout_s: float = 5.0) -> dict[str, dict[str, int]]:
        """The counters of each of ``names`` from a Health that arrived after ``after``."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                got = {n: self._latest[n] for n in names if n in self._latest and self._latest[n][0] > after}
                if len(got) == len(names):
                    return {n: dict(h.counters) for n, (_, h) in got.items()}
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise GraphError(
                        f"no Health from {sorted(set(names) - set(got))} after {after:.3f} within {timeout_s} s"
                    )
                self._cond.wait(min(remaining, 0.1))

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self._sub.undeclare()


def quiet(
    board: HealthBoard, readers: Sequence[str], label: str, after: float, timeout_s: float = 10.0
) -> dict[str, dict[str, int]]:
    """The readers' counters once nothing more arrives on ``label``: two Health reports in a row from every
    reader with the same received count (a bounded wait on what the readers report, not a settling sleep)."""
    deadline = time.monotonic() + timeout_s
    previous = board.fresh(readers, after)
    while True:
        current = board.fresh(readers, time.monotonic())
        if all(current[r].get(f"{label}.received", 0) == previous[r].get(f"{label}.received", 0) for r in readers):
            return current
        if time.monotonic() > deadline:
            raise GraphError(f"{label} still arriving at {readers} after {timeout_s} s: {current}")
        previous = current


def delta(after: dict[str, int], before: dict[str, int], label: str, names: Sequence[str]) -> int:
    return sum(after.get(f"{label}.{n}", 0) - before.get(f"{label}.{n}", 0) for n in names)


def settled(after: dict[str, int], before: dict[str, int], label: str, sent: int) -> bool:
    """Every one of ``sent`` payloads has arrived, and everything that arrived has been counted as rejected or
    dropped (a reader's ring may still hold one unchecked sample for a moment)."""
    received = delta(after, before, label, ("received",))
    return received >= sent and delta(after, before, label, (*REJECTIONS, *DROPPED)) == received


@pytest.fixture(scope="module")
def secure_graph(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[TlsGraph, Path, Path]]:
    from runtime import netns
    from tests.fixtures.can_bus import free_udp_port

    try:
        can = netns.can_test_bus_config(port=free_udp_port())
    except netns.CanTestBusUnavailableError as e:
        pytest.skip(f"no cross-process CAN bus: {e}")
    base = Path(tmp_path_factory.mktemp("fuzz-tls"))
    own, stolen = make_pki(base)
    graph = TlsGraph(GraphSpec(workdir=base / "graph", can=can, supervisor_idle=True), own)
    try:
        graph.start()
        yield graph, own, stolen
    finally:
        graph.close()


def test_hostile_input_from_stolen_certificates_is_rejected_and_unauthorised_input_never_arrives(
    secure_graph: tuple[TlsGraph, Path, Path],
) -> None:
    graph, own, stolen = secure_graph
    t_start = time.monotonic()
    graph.state.wait_for(lambda s: s.mode == "idle", 20.0, what="the idle supervisor's state over TLS")
    graph.status.wait_for(lambda d: True, 10.0, what="the driver's status over TLS")
    # TLS is really on: the router refuses a plain TCP client on its port
    plain = observer_config([f"tcp/127.0.0.1:{graph.port}"], connect_timeout_ms=800)
    with pytest.raises(zenoh.ZError):
        zenoh.open(plain).close()
    board = HealthBoard(graph.session)
    ca = own / "ca.pem"
    sessions = {cn: tls_client(graph.port, own, cn, ca) for cn in ("intruder", "telemetry")}
    rng = np.random.default_rng(5)
    mark = graph.bus_mark()
    report = []
    try:
        for stream in subscribed_streams():
            key = stream.key(ROBOT)
            label = stream.suffix
            (publisher,) = keys.publishers_of(stream)
            readers = [n for n in keys.subscribers_of(stream) if n in PROCESSES and n != publisher]
            assert readers, stream.suffix
            thief = tls_client(graph.port, stolen, publisher, ca)
            t_pause = graph.pause(publisher)  # from now on the readers count the attack alone
            try:
                before = quiet(board, readers, label, t_pause)  # the paused publisher's last puts have landed
                # 1. unauthorised certificates: the router denies their puts; nothing reaches a reader
                probe = sessions["telemetry"].declare_publisher(key)
                try:  # telemetry's CN learns of subscribers (so its puts do leave its session, to be denied)
                    wait_matched(probe, 5.0, f"a reader, seen by telemetry's session on {key}")
                finally:
                    probe.undeclare()
                refused = 0
                for session in sessions.values():
                    for payload in _hostile_payloads(stream, rng):
                        session.put(key, payload, congestion_control=BLOCK)
                        refused += 1
                # Nothing is awaited here: a denied put never arrives, so there is no event to wait for. A put let
                # through that arrives after this snapshot is counted in step 2, whose exact count then fails.
                unauthorised = board.fresh(readers, time.monotonic())
                for r in readers:
                    got = delta(unauthorised[r], before[r], label, ("received",))
                    assert got == 0, f"{r} received {got} of {refused} unauthorised puts on {key}"
                # 2. a stolen authorised certificate: every payload arrives, none is accepted, each is counted
                probe = thief.declare_publisher(key)
                try:
                    wait_matched(probe, 5.0, f"a reader, seen by the stolen {publisher} certificate")
                finally:
                    probe.undeclare()
                sent = 0
                for _ in range(ROUNDS):
                    for payload in _hostile_payloads(stream, rng):
                        thief.put(key, payload, congestion_control=BLOCK)
                        sent += 1
                deadline = time.monotonic() + 5.0
                while True:
                    after = board.fresh(readers, time.monotonic())
                    if all(settled(after[r], unauthorised[r], label, sent) for r in readers):
                        break
                    if time.monotonic() > deadline:
                        break
                for r in readers:
                    received = delta(after[r], unauthorised[r], label, ("received",))
                    accepted = delta(after[r], unauthorised[r], label, ("accepted",))
                    rejected = delta(after[r], unauthorised[r], label, REJECTIONS)
                    dropped = delta(after[r], unauthorised[r], label, DROPPED)
                    assert received == sent, (
                        f"{r}: {received} puts on {key} arrived for the {sent} stolen-certificate ones"
                        + (" (more: an unauthorised put got through late)" if received > sent else "")
                    )
                    assert accepted == 0, f"{r} accepted {accepted} hostile payloads on {key}"
                    assert rejected + dropped == received, (r, key, received, rejected, dropped, after[r])
                    assert rejected > 0, (r, key, after[r])
                    report.append(
                        f"{key.split('/', 2)[2]} -> {r}: {received} received, {rejected} rejected, "
                        f"{dropped} dropped unchecked, 0 accepted; {refused} unauthorised: 0 received"
                    )
            finally:
                graph.resume(publisher)
                with contextlib.suppress(Exception):
                    thief.close()
            assert time.monotonic() - t_pause < 10.0
            assert not graph.exited(), f"a process died under hostile input on {key}: {graph.exited()}"
        # the graph works on after the attack: every process is back and reporting (and so the driver's loop has
        # run since the last hostile command arrived: any CAN frame it was going to send is on the bus)
        board.fresh(list(PROCESSES), time.monotonic(), timeout_s=15.0)
        walking = [f for f in graph.bus_frames(mark) if is_walk_cmd(f)]
        assert not walking, f"{len(walking)} walking GAIT_CMD frames on the bus (the supervisor is idle: forged)"
        assert not graph.exited(), f"a process died under hostile input: {graph.exited()}\n{graph.describe()}"
    finally:
        board.close()
        for s in sessions.values():
            with contextlib.suppress(Exception):
                s.close()
    print("\nhostile input over mTLS + ACL (" + f"{time.monotonic() - t_start:.1f} s):\n  " + "\n  ".join(report))
