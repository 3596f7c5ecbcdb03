"""Two hosts: the onboard stack and a ground station in two network namespaces joined by a veth pair.

Topology (everything inside the private network namespace the test session runs in, tests/conftest.py):

    onboard netns                                               ground netns
    ┌─────────────────────────────────────────────┐            ┌─────────────────────────────────────────┐
    │ router ── tcp/127.0.0.1:P ── sim-robot,      │  veth      │ router ── tcp/127.0.0.1:PG ── echo,     │
    │   capture, vision, pose, supervisor --idle,  │ 10.77.0.1  │   goal (operator)                       │
    │   driver (CAN: udp_multicast on this lo)     │◄══ mTLS ══►│ (connects to tls/10.77.0.1:7447)        │
    │   tls/10.77.0.1:7447                         │ 10.77.0.2  │                                         │
    └─────────────────────────────────────────────┘            └─────────────────────────────────────────┘

The namespaces are held by two ``unshare --net`` processes (bounded ``sleep``), so nothing is mounted under
/run/netns and nothing survives the test: the veth pair disappears with its namespaces. Processes enter a
namespace with ``nsenter --net=/proc/PID/ns/net`` (it execs, so the PID is the process's). The routers link
over mutual TLS with certificates from ``deploy/make-certs.sh`` (onboard ``router`` with the SAN
IP:10.77.0.1, ground ``ground``), configured by ``[zenoh.tls]`` given to each router with ``--set``; their local
endpoints stay plain (``[zenoh.tls] plain_endpoints``). The test's own observer sessions reach each router
through a Unix socket (it crosses network namespaces).

The test: the operator's ``rhex-servo goal`` at the ground station starts the run onboard; control/state and
sim/truth arrive at the ground station (``rhex-servo echo`` there and an observer on the ground router);
``ip link set … down`` on the onboard end cuts the link for a while — onboard the loop keeps walking toward
the goal without holding, nothing arrives at the ground — and when the link is back the ground station hears
the robot again; the run completes onboard (DONE at the goal, seen from the ground too).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import subprocess
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest

from drivers.can_bus import CanBusConfig
from runtime import keys, netns
from runtime.config import toml_value
from runtime.harness.children import hermetic_config_text
from runtime.harness.graph import (
    GOAL,
    ROBOT,
    Graph,
    GraphError,
    GraphSpec,
    Recorder,
    distance,
    observer_config,
    start_process,
)
from runtime.messages import ControllerState, SimTruth
from tests.fixtures.zenoh_net import free_port

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[2]
ONBOARD_IP, GROUND_IP = "10.77.0.1", "10.77.0.2"
LINK_PORT = 7447
START = (0.0, -2.8, 0.0)
CUT_S = 2.5
HOLDER_LIFETIME_S = 600  # the namespace holders end by themselves even if the test process is killed


def run(argv: Sequence[str], timeout_s: float = 15.0) -> str:
    proc = subprocess.run(list(argv), capture_output=True, text=True, timeout=timeout_s, check=False)
    if proc.returncode != 0:
        raise GraphError(f"{' '.join(argv)} failed (exit {proc.returncode}): {proc.stderr.strip()}")
    return proc.stdout


class Namespace:
    """A network namespace held by an ``unshare --net`` process; ``enter`` is the argv prefix into it."""

    def __init__(self, name: str, multicast_lo: bool) -> None:
        self.name = name
        self.link = ""  # its end of the veth pair
        prelude = "ip link set lo up"
        if multicast_lo:  # the onboard CAN bus (udp_multicast) stays on this namespace's lo
            prelude += " && ip link set lo multicast on && ip route add 224.0.0.0/4 dev lo"
        self.proc = subprocess.Popen(
            ["unshare", "--net", "--", "sh", "-c", f"{prelude} && exec sleep {HOLDER_LIFETIME_S}"],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        self.enter = ("nsenter", f"--net=/proc/{self.proc.pid}/ns/net", "--")
        deadline = time.monotonic() + 10.0
        while True:  # ready once the holder has exec'd sleep (the prelude has run)
            with contextlib.suppress(OSError):
                if os.readlink(f"/proc/{self.proc.pid}/exe").endswith("sleep"):
                    break
            if self.proc.poll() is not None or time.monotonic() > deadline:
                err = self.proc.stderr.read().decode() if self.proc.stderr else ""
                raise GraphError(f"namespace {name}: holder exited ({self.proc.poll()}): {err}")
            time.sleep(0.01)

    def ip(self, *args: str) -> str:
        return run([*self.enter, "ip", *args])

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.proc.wait(timeout=5.0)


@contextlib.contextmanager
def two_namespaces() -> Iterator[tuple[Namespace, Namespace]]:
    """Onboard and ground namespaces joined by the veth pair rhx-onb (10.77.0.1) ⇄ rhx-gnd (10.77.0.2)."""
    made: list[Namespace] = []
    tag = f"{os.getpid() % 10000}"
    onb_if, gnd_if = f"rhx-onb{tag}", f"rhx-gnd{tag}"
    try:
        onboard = Namespace("onboard", multicast_lo=True)
        made.append(onboard)
        ground = Namespace("ground", multicast_lo=False)
        made.append(ground)
        run(["ip", "link", "add", onb_if, "type", "veth", "peer", "name", gnd_if])
        try:
            run(["ip", "link", "set", onb_if, "netns", str(onboard.proc.pid)])
            run(["ip", "link", "set", gnd_if, "netns", str(ground.proc.pid)])
        except GraphError:
            with contextlib.suppress(GraphError):
                run(["ip", "link", "del", onb_if])
            raise
        onboard.ip("addr", "add", f"{ONBOARD_IP}/30", "dev", onb_if)
        ground.ip("addr", "add", f"{GROUND_IP}/30", "dev", gnd_if)
        onboard.ip("link", "set", onb_if, "up")
        ground.ip("link", "set", gnd_if, "up")
        onboard.link, ground.link = onb_if, gnd_if
        yield onboard, ground
    finally:
        for ns in reversed(made):
            ns.close()


def make_certs(out: Path) -> Path:
    """CA + onboard router (SAN IP:10.77.0.1) + ground router certificates, by deploy/make-certs.sh."""
    run(
        [
            "sh",
            str(REPO / "deploy" / "make-certs.sh"),
            "--out",
            str(out),
            "--router-san",
            f"IP:{ONBOARD_IP}",
            "router",
            "ground",
        ],
        timeout_s=60.0,
    )
    return out


def link_tls(certs: Path, identity: str, plain: Sequence[str]) -> list[str]:
    """``--set`` settings of a router whose link to the other host is mutual TLS (``[zenoh.tls]``).

    Local links stay plain inside each namespace (tcp/127.0.0.1, and the Unix socket of the test's observer):
    only the link between the hosts is TLS, so they are listed in ``plain_endpoints`` (no ACL here).
    """
    return [
        "zenoh.tls.enabled=true",
        f"zenoh.tls.cert_dir={certs}",
        f"zenoh.tls.identity={identity}",
        f"zenoh.tls.plain_endpoints={toml_value(list(plain), compact=True)}",
    ]


def ground_config(path: Path, port: int, sock: str) -> Path:
    """robot.toml of the ground station: its router links to the robot's (over mTLS: :func:`link_tls`, given
    to the router only); its tools are plain clients of it."""
    path.write_text(hermetic_config_text(port, ROBOT, router_listen=[f"unixsock-stream/{sock}"],
                                         router_connect=[f"tls/{ONBOARD_IP}:{LINK_PORT}"]))  # fmt: skip
    return path


def echo_lines(path: Path) -> list[dict[str, Any]]:
    out = []
    for line in path.read_text(errors="replace").splitlines():
        with contextlib.suppress(json.JSONDecodeError):
            out.append(json.loads(line))
    return out


def test_onboard_loop_runs_while_telemetry_reaches_the_ground_and_survives_a_link_cut(tmp_path: Path) -> None:
    if os.geteuid() != 0 or not netns.in_private_netns():
        pytest.skip("needs root inside the test session's private network namespace (veth pairs, nsenter)")
    for tool in ("unshare", "nsenter", "ip", "openssl"):
        if shutil.which(tool) is None:
            pytest.fail(f"'{tool}' is not on PATH")
    certs = make_certs(tmp_path / "certs")
    ground_port = free_port()
    with contextlib.ExitStack() as stack:
        short = Path(tempfile.mkdtemp(prefix="rhx2h-"))  # AF_UNIX paths are at most 107 bytes
        stack.callback(shutil.rmtree, short, True)
        onboard_sock, ground_sock = str(short / "onboard.sock"), str(short / "ground.sock")
        onboard, ground = stack.enter_context(two_namespaces())
        link = onboard.link
        # the onboard stack (its CAN bus is udp_multicast on the onboard namespace's lo)
        can = CanBusConfig("udp_multicast", netns.TEST_MULTICAST_GROUP, options={"port": 43113})
        graph = Graph(
            GraphSpec(
                workdir=tmp_path / "onboard",
                can=can,
                start=START,
                goal=GOAL,
                sniff=False,
                supervisor_idle=True,
                prefix=onboard.enter,
                observer_endpoints=(f"unixsock-stream/{onboard_sock}",),
            )
        )
        local = (f"tcp/127.0.0.1:{graph.port}", f"unixsock-stream/{onboard_sock}")
        graph.spec.router_overrides = (
            f"router.listen={toml_value([*local, f'tls/{ONBOARD_IP}:{LINK_PORT}'], compact=True)}",
            *link_tls(certs, "router", local),
        )
        stack.callback(graph.close)
        t0 = time.monotonic()
        graph.start()
        # the ground station: its router (linked to the robot over mTLS), an echo subscriber, the operator
        gcfg = ground_config(tmp_path / "ground.toml", ground_port, ground_sock)
        gdir = tmp_path / "ground"
        gdir.mkdir()
        ground_local = (f"tcp/127.0.0.1:{ground_port}", f"unixsock-stream/{ground_sock}")
        gsets = [a for o in link_tls(certs, "ground", ground_local) for a in ("--set", o)]
        grouter = start_process("ground-router", ["router", "--config", str(gcfg), *gsets], gdir, prefix=ground.enter)
        stack.callback(grouter.notify.close)
        stack.callback(grouter.stop, 5.0)
        grouter.notify.wait_for("READY=1", 20.0)
        import zenoh

        gsession = zenoh.open(observer_config([f"unixsock-stream/{ground_sock}"]))
        stack.callback(gsession.close)
        gstate = Recorder(gsession, keys.CONTROL_STATE)
        gtruth = Recorder(gsession, keys.SIM_TRUTH)
        echo = start_process("ground-echo", ["echo", "control/state", "--config", str(gcfg)], gdir, prefix=ground.enter)
        stack.callback(echo.notify.close)
        stack.callback(echo.stop, 5.0)
        gstate.wait_for(lambda s: s.mode == "idle", 20.0, what="the idle supervisor's state at the ground station")
        print(f"\ntwo hosts up in {time.monotonic() - t0:.1f} s")

        # the operator sets the goal from the ground station; the run starts onboard
        goal = start_process("ground-goal", ["goal", *map(str, GOAL), "--config", str(gcfg)], gdir, prefix=ground.enter)
        stack.callback(goal.notify.close)
        assert goal.wait(20.0) == 0, goal.stderr()[-2000:]
        reply = json.loads(goal.stdout().strip().splitlines()[-1])
        assert reply["accepted"] and tuple(reply["pose"]) == GOAL, reply
        t_goal = time.monotonic()
        graph.truth.wait_for(lambda t: t.forward_mps > 0.1, 10.0, t_goal, "the robot walking onboard")
        t_walk, _ = gtruth.wait_for(lambda t: t.forward_mps > 0.1, 5.0, t_goal, "walking truth at the ground")
        time.sleep(0.5)  # the loop runs a while with the link up (the condition under test, not a sync)

        # cut the link on the onboard end
        before_cut = graph.truth.latest()
        t_cut = time.monotonic()
        onboard.ip("link", "set", link, "down")
        try:
            time.sleep(CUT_S)  # the outage under test
            during = graph.state.timed(t_cut)
            truth_during = graph.truth.timed(t_cut)
            ground_during = gstate.timed(t_cut + 0.2)
        finally:
            t_up = time.monotonic()
            onboard.ip("link", "set", link, "up")
        after_cut = graph.truth.latest()
        modes_during = {s.mode for _, s in during}
        # The onboard loop is not disturbed: it keeps stepping at its rate, without a gap, and walks toward the
        # goal. (A HOLD can still happen on this shared 2-core machine when a stale frame is dropped under CPU
        # contention, cut or no cut — the safety chain at work — so holds are bounded, not forbidden.)
        stamps = [a for a, _ in during]
        rate = len(during) / CUT_S
        gap = max((b - a for a, b in zip([t_cut, *stamps], stamps, strict=False)), default=math.inf)
        hold_s = sum(1 for _, s in during if s.mode == "hold") / 30.0
        assert rate > 20, f"control/state onboard at {rate:.0f} Hz during the cut (30 Hz expected)"
        assert gap < 0.3, f"the onboard loop paused {gap:.2f} s during the cut"
        servoing = {"f1", "f2", "track", "settle", "fine", "done", "hold"}  # no emergency, search or idle
        assert modes_during <= servoing, f"onboard loop disturbed by the cut: {modes_during}"
        assert hold_s < 0.25 * CUT_S, f"held {hold_s:.2f} s of the {CUT_S} s cut"
        assert truth_during and max(t.forward_mps for _, t in truth_during) > 0.05
        assert distance(after_cut) < distance(before_cut) - 0.2, (before_cut, after_cut)
        assert not ground_during, f"{len(ground_during)} control states reached the ground through a cut link"
        # the link heals: the ground station hears the robot again
        t_heal, _ = gstate.wait_for(lambda s: True, 15.0, t_up, "control/state at the ground after the link returned")
        gtruth.wait_for(lambda t: True, 5.0, t_up, "sim/truth at the ground after the link returned")
        # and the run completes onboard, seen from the ground station
        t_done, done = gstate.wait_for(lambda s: s.mode == "done", 30.0, t_up, "DONE at the ground station")
        final: SimTruth = graph.truth.latest()
        assert distance(final) < 0.1, final
        holds = [s for _, s in graph.state.timed(t_goal) if s.mode == "hold"]
        deadline = time.monotonic() + 5.0
        while True:  # the echo process prints what it receives; its DONE line may trail the observer's by ms
            echoed = [line for line in echo_lines(echo.stdout_path) if "message" in line]
            if any(line["message"]["mode"] == "done" for line in echoed):
                break
            assert time.monotonic() < deadline, f"rhex-servo echo at the ground never printed DONE: {echo.stderr()}"
            time.sleep(0.05)
        echo_modes = {line["message"]["mode"] for line in echoed}
        print(
            f"goal set at the ground -> truth walking seen at the ground: {(t_walk - t_goal) * 1e3:.0f} ms\n"
            f"link cut {CUT_S} s: onboard control/state at {rate:.1f} Hz (longest gap {gap * 1e3:.0f} ms), "
            f"modes {sorted(modes_during)} (hold {hold_s:.2f} s), "
            f"robot walked {distance(before_cut) - distance(after_cut):.2f} m toward the goal, "
            f"0 messages at the ground\n"
            f"link up -> control/state at the ground again: {(t_heal - t_up) * 1e3:.0f} ms\n"
            f"run done {t_done - t_goal:.1f} s after the goal, {distance(final) * 100:.1f} cm from it; "
            f"{len(holds)} hold states; echo at the ground saw {len(echoed)} states, modes {sorted(echo_modes)}"
        )
        assert isinstance(done, ControllerState)
