# ruff: noqa: F811  (pytest fixtures are imported from tests.fixtures.zenoh_net and used as arguments)
"""The node base across real processes: router subprocess, client sessions over tcp/127.0.0.1, signals, sd_notify.

Every network here is a router on a free loopback port with multicast scouting off; every child is stopped by
PID at teardown; every wait is bounded. A publisher waits for its subscriber with ``Publisher.wait_matched``
(zenoh sends nothing before it knows of one); a test that sends a burst and counts every message publishes it
with congestion control BLOCK (``_burst``): under DROP, zenoh may drop a put when its transmit queue is full,
which a loaded machine reaches after two or three back-to-back express puts (docs/runtime.md, "Congestion
control per key").
"""

from __future__ import annotations

import dataclasses
import json
import signal
import threading
import time
from pathlib import Path

import pytest
import zenoh

from runtime import keys
from runtime.config import load_config
from runtime.messages import (
    CameraFrame,
    GaitCommand,
    Goal,
    GoalReply,
    Health,
    PoseEstimate,
    encode,
)
from runtime.node import EXIT_CONFIG, EXIT_NO_ROUTER, EXIT_OK, Node, NodeError
from runtime.pubsub import wait_matched, wait_queryable
from tests.fixtures.zenoh_net import (  # noqa: F401  (fixtures)
    Child,
    client_session,
    free_port,
    node_config,
    router,
    spawn,
    test_config_text,
    wait_until,
    zenoh_port,
)

pytestmark = pytest.mark.integration

IDLE = "tests.fixtures.zenoh_net"


def _node(config_path: Path, name: str, **kw: object) -> Node:
    """An in-process node (no signal handling: pytest owns the main thread's signals)."""
    return Node(name, load_config(config_path), handle_signals=False, **kw)  # type: ignore[arg-type]


def _burst(stream: keys.Stream) -> keys.Stream:
    """``stream`` published with congestion control BLOCK: for a test burst in which every message must arrive."""
    return dataclasses.replace(stream, congestion="block")


def test_waiting_for_a_subscriber_fails_in_bounded_time_when_nobody_subscribes(router, node_config) -> None:
    with _node(node_config, "pose") as a:
        pub = a.publisher(keys.POSE)
        t0 = time.monotonic()
        with pytest.raises(TimeoutError, match=r"^no subscriber \(the supervisor\) matched rhex/test/pose/estimate "
                                               r"within 0\.5 s$"):
            pub.wait_matched(0.5, "the supervisor")
        waited = time.monotonic() - t0
        assert 0.5 <= waited < 5.0, f"waited {waited:.2f} s"
        assert not pub.matching
        with _node(node_config, "supervisor") as b:  # the same wait returns once somebody does subscribe
            b.subscribe(keys.POSE)
            pub.wait_matched(5.0, "the supervisor")
            assert pub.matching


def test_two_clients_exchange_typed_messages_through_the_router(router, node_config, client_session) -> None:
    with _node(node_config, "supervisor") as a, _node(node_config, "driver") as b:
        sub = b.subscribe(keys.GAIT_COMMAND, delivery="fifo", capacity=16, max_age_s=5.0)
        pub = a.publisher(_burst(keys.GAIT_COMMAND))  # five express puts back to back: none may be dropped
        pub.wait_matched(5.0, "the driver's subscription")
        sent = [pub.publish(speed_level=i % 3, forward_mps=[0.0, 0.1, 0.2][i % 3], turn_radps=0.1 * i)
                for i in range(5)]
        got = [sub.recv(timeout_s=5.0) for _ in range(5)]
        assert got == sent
        assert [m.seq for m in got] == [0, 1, 2, 3, 4]
        assert all(m.source == "supervisor" and m.epoch_ns == a.epoch_ns for m in got)

        # A raw, independent client session on the same router injects garbage and a wrong type:
        # both are rejected with a counted reason and the next good message still arrives.
        raw = client_session().declare_publisher(keys.GAIT_COMMAND.key("test"),
                                                 congestion_control=zenoh.CongestionControl.BLOCK)
        wait_matched(raw, 5.0, "the driver's subscription, seen from the raw session")
        raw.put(b"\xc1 not msgpack")
        raw.put(encode(Health(source="x", seq=0, stamp_ns=time.monotonic_ns(), process="x",
                              state="running", healthy=True, uptime_s=0.0)))
        raw.put(encode(sent[-1]))  # a replay of the last command
        # Two sessions, no ordering between them: let the injected samples land before the next good one.
        wait_until(lambda: sub.counters().get("received", 0) == 8, 5.0, "the three injected samples")
        last = pub.publish(speed_level=0, forward_mps=0.0, turn_radps=0.0, stop=True)
        wait_until(lambda: sub.counters().get("received", 0) == 9, 5.0, "the next command")
        assert sub.drain() == [last]
        counts = sub.counters()
        assert counts["malformed"] == 1
        assert counts["wrong_type"] == 1
        assert counts["duplicate"] == 1
        assert counts["accepted"] == 6


def test_ring_keeps_only_the_newest_and_fifo_counts_overflow(router, node_config) -> None:
    with _node(node_config, "pose") as a, _node(node_config, "supervisor") as b:
        ring = b.subscribe(keys.POSE, max_age_s=5.0)  # declared ring(1)
        fifo = b.subscribe(keys.POSE, delivery="fifo", capacity=3, max_age_s=5.0)
        pub = a.publisher(_burst(keys.POSE))  # ten puts back to back, every one counted by both buffers
        pub.wait_matched(5.0, "the supervisor's subscriptions")
        for i in range(10):
            pub.publish(valid=False, status="no_bearings", bearings_seq=i, bearings_stamp_ns=0, frame_stamp_ns=0)
        wait_until(lambda: ring.counters().get("received", 0) == 10, 5.0, "10 samples on the ring")
        wait_until(lambda: fifo.counters().get("received", 0) == 10, 5.0, "10 samples on the fifo")
        newest = ring.latest()
        assert newest is not None and newest.bearings_seq == 9
        assert ring.counters()["overwritten"] == 9
        assert [m.bearings_seq for m in fifo.drain()] == [0, 1, 2]
        assert fifo.counters()["overflow"] == 7


def test_staleness_is_judged_when_the_value_is_used(router, node_config) -> None:
    with _node(node_config, "pose") as a, _node(node_config, "supervisor") as b:
        sub = b.subscribe(keys.POSE, max_age_s=0.2)
        pub = a.publisher(keys.POSE)
        pub.wait_matched(5.0, "the supervisor's subscription")
        pub.publish(valid=True, status="OK", x_m=0.1, y_m=-1.0, theta_rad=0.0, bearings_seq=0,
                    bearings_stamp_ns=0, frame_stamp_ns=0)  # one put into an empty queue: DROP cannot drop it
        wait_until(lambda: sub.counters().get("received", 0) >= 1, 5.0, "the pose to arrive")
        time.sleep(0.3)  # the value ages in the buffer: this is the condition under test, not synchronisation
        assert sub.try_recv() is None
        assert sub.counters()["stale"] == 1
        assert sub.fresh() is None


def test_camera_frames_through_shared_memory(router, node_config) -> None:
    with _node(node_config, "capture") as a, _node(node_config, "vision") as b:
        sub = b.subscribe(keys.CAMERA_FRAME, max_age_s=5.0)
        pub = a.publisher(keys.CAMERA_FRAME)
        pub.wait_matched(5.0, "vision's subscription")
        data = bytes(range(256)) * (640 * 480 * 3 // 256)
        sent = pub.publish(width=640, height=480, capture_stamp_ns=time.monotonic_ns(), data=data)
        got = sub.recv(timeout_s=5.0)
        assert isinstance(got, CameraFrame) and got == sent
        assert pub.counts["published_shm"] == 1 and pub.counts.get("shm_fallback", 0) == 0


def test_goal_queryable_round_trip_and_bad_request(router, node_config, client_session) -> None:
    with _node(node_config, "supervisor") as sup, _node(node_config, "goal", liveliness=False) as op:

        def on_goal(goal: Goal) -> GoalReply:
            return sup.make(GoalReply, accepted=True, pose=goal.pose, zeta_goal=(2.0, 1.57, 1.1))

        sup.serve(keys.GOAL, on_goal)
        wait_queryable(op.session, keys.GOAL.key("test"), 5.0, "the supervisor's goal queryable")
        request = op.make(Goal, kind="pose", pose=(0.0, -1.6, 0.0))
        replies = op.query(keys.GOAL, request, timeout_s=2.0)
        assert len(replies) == 1 and isinstance(replies[0], GoalReply)
        assert replies[0].accepted and replies[0].pose == (0.0, -1.6, 0.0) and replies[0].source == "supervisor"

        raw = client_session()
        errors = [r.err.payload.to_bytes().decode() for r in raw.get(keys.GOAL.key("test"), payload=b"\x01\x02",
                                                                       timeout=2.0) if r.err is not None]
        assert len(errors) == 1 and errors[0].startswith("malformed")
        with pytest.raises(NodeError):
            op.query(keys.GAIT_COMMAND, request)


def test_liveliness_token_disappears_when_the_process_is_killed(router, node_config, spawn) -> None:
    events: list[tuple[str, bool, float]] = []
    appeared, vanished = threading.Event(), threading.Event()

    def on_change(process: str, alive: bool) -> None:
        if process == "victim":
            events.append((process, alive, time.monotonic()))
            (appeared if alive else vanished).set()

    with _node(node_config, "watcher", liveliness=False) as watcher:
        watcher.watch_alive(on_change)
        child = spawn("victim", ["idle", "victim", "--config", str(node_config)], module=IDLE)
        child.wait_ready()
        assert appeared.wait(5.0), "the victim's token never appeared"
        # A liveliness query right after the subscriber saw the token was seen (twice in ~25 runs of this file,
        # load average 7-9 on 2 cores) to return no token at all, not even the router's: ask until it answers
        # with both, bounded. The absence check below asks the same way, so an empty answer cannot pass it.
        wait_until(lambda: {"router", "victim"} <= watcher.alive_processes(), 5.0, "a query listing the victim")
        killed_at = time.monotonic()
        child.kill()  # SIGKILL: no chance to undeclare anything
        assert vanished.wait(5.0), "the token outlived its process"
        print(f"liveliness token gone {1000 * (events[-1][2] - killed_at):.1f} ms after SIGKILL")
        wait_until(lambda: "router" in (names := watcher.alive_processes()) and "victim" not in names, 5.0,
                   "a query listing the router but not the victim")


def test_client_reconnects_after_the_router_restarts(router, node_config) -> None:
    with _node(node_config, "supervisor") as a, _node(node_config, "driver") as b:
        sub = b.subscribe(keys.GAIT_COMMAND, max_age_s=5.0)
        pub = a.publisher(keys.GAIT_COMMAND)

        def one_through() -> GaitCommand | None:
            pub.publish(speed_level=1, forward_mps=0.1, turn_radps=0.0)
            return sub.recv(timeout_s=0.1)

        pub.wait_matched(5.0, "the driver's subscription")
        assert wait_until(one_through, 5.0, "a command before the restart")
        # After the restart, publishing until one command lands is the measurement, not a warm-up papered over:
        # both clients reconnect and re-declare to the new router on their own retry schedules, and the time
        # until a command gets through again is what this test reports.
        router.kill()
        assert wait_until(lambda: not a.session.info.routers_zid(), 5.0, "the client to notice the router died")
        restarted_at = time.monotonic()
        router.start()
        assert wait_until(one_through, 15.0, "a command after the router restarted")
        print(f"traffic resumed {time.monotonic() - restarted_at:.2f} s after the router was READY again")
        assert a.session.info.routers_zid() and b.session.info.routers_zid()


def test_router_sigterm_is_a_clean_exit(router) -> None:
    child = router.child
    assert child is not None
    t0 = time.monotonic()
    child.signal(signal.SIGTERM)
    assert child.wait(timeout_s=5.0) == EXIT_OK
    elapsed = time.monotonic() - t0
    assert elapsed < 5.0
    child.notify.drain()
    assert any("STOPPING=1" in m for m in child.notify.messages)
    stopped = [e for e in child.log_events() if e.get("event") == "stopped"]
    assert stopped and stopped[-1]["reason"] == "signal SIGTERM" and stopped[-1]["exit_code"] == 0


def test_node_process_sigterm_sigint_and_duration_exit_zero(router, node_config, spawn) -> None:
    for signum in (signal.SIGTERM, signal.SIGINT):
        child = spawn("n", ["idle", "n", "--config", str(node_config)], module=IDLE)
        child.wait_ready()
        child.signal(signum)
        assert child.wait(timeout_s=5.0) == EXIT_OK, child.stderr()
        assert child.log_events()[-1]["reason"] == f"signal {signal.Signals(signum).name}"
    timed = spawn("t", ["idle", "t", "--config", str(node_config), "--duration", "0.5"], module=IDLE)
    timed.wait_ready()
    assert timed.wait(timeout_s=5.0) == EXIT_OK
    assert timed.log_events()[-1]["reason"] == "duration"


def test_watchdog_is_fed_only_while_the_loop_reports_healthy(router, node_config, spawn) -> None:
    with _node(node_config, "watcher", liveliness=False, health=False) as watcher:
        health = watcher.subscribe(keys.HEALTH, process="wd", delivery="fifo", capacity=64, max_age_s=5.0)
        child = spawn(
            "wd", ["idle", "wd", "--config", str(node_config), "--unhealthy-after", "0.5"], module=IDLE,
            env={"WATCHDOG_USEC": "200000"},  # WatchdogSec=0.2: a feed is due every 50 ms
        )
        child.wait_ready()
        child.notify.wait_for("WATCHDOG=1", 2.0)
        child.notify.wait_for("WATCHDOG=1", 2.0)

        def unhealthy() -> bool:
            h = health.recv(timeout_s=0.5)
            return h is not None and not h.healthy and h.status == "unhealthy"

        wait_until(unhealthy, 10.0, "the loop to report unhealthy")
        child.notify.drain()
        with pytest.raises(TimeoutError):
            child.notify.wait_for("WATCHDOG=1", 0.6)  # three watchdog periods: systemd would restart us
        assert child.proc.poll() is None  # the process itself is still running; only systemd would act


def test_health_reports_a_stalled_loop(router, node_config, spawn) -> None:
    with _node(node_config, "watcher", liveliness=False, health=False) as watcher:
        health = watcher.subscribe(keys.HEALTH, process="hung", delivery="fifo", capacity=64, max_age_s=5.0)
        child = spawn("hung", ["idle", "hung", "--config", str(node_config), "--hang-after", "0.3"], module=IDLE)
        child.wait_ready()
        states: list[str] = []

        def stalled() -> bool:
            h = health.recv(timeout_s=0.5)
            if h is not None:
                states.append(h.state)
            return h is not None and h.state == "stalled" and not h.healthy

        wait_until(stalled, 10.0, "a Health saying stalled")
        assert "running" in states


def test_client_waits_for_a_late_router_and_gives_up_without_one(tmp_path, spawn) -> None:
    port = free_port()
    cfg = tmp_path / "late.toml"
    cfg.write_text(test_config_text(port))
    child = spawn("early", ["idle", "early", "--config", str(cfg)], module=IDLE)
    with pytest.raises(TimeoutError):
        child.notify.wait_for("READY=1", 0.8)  # no router yet: not ready
    late = spawn("router", ["router", "--config", str(cfg)])
    late.wait_ready()
    child.wait_ready()

    lonely = tmp_path / "lonely.toml"
    lonely.write_text(test_config_text(free_port()).replace("connect_timeout_s = 10.0", "connect_timeout_s = 1.0"))
    gives_up = spawn("lonely", ["idle", "lonely", "--config", str(lonely)], module=IDLE)
    assert gives_up.wait(timeout_s=10.0) == EXIT_NO_ROUTER
    assert any(e.get("event") == "no zenoh session" for e in gives_up.log_events())


def test_bad_configuration_exits_2_naming_the_field(tmp_path, spawn) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[supervisor]\nbeta = -1\n")
    child = spawn("router", ["router", "--config", str(bad)])
    assert child.wait(timeout_s=10.0) == EXIT_CONFIG
    errors = [e["error"] for e in child.log_events() if e.get("event") == "bad configuration"]
    assert errors == [f"{bad}: supervisor.beta: expected float > 0.0, got -1"]


def test_echo_prints_messages_and_rejections_as_json_lines(router, node_config, client_session, spawn) -> None:
    echo = spawn("echo", ["echo", "drive/**", "--count", "2", "--duration", "20", "--config", str(node_config)])
    echo.wait_ready()
    with _node(node_config, "supervisor", health=False) as a:
        pub = a.publisher(keys.GAIT_COMMAND)
        pub.wait_matched(5.0, "echo's subscription")
        sent = pub.publish(speed_level=2, forward_mps=0.2, turn_radps=-0.3)
        # Two sessions have no order between them: the garbage goes once echo has printed the command.
        wait_until(lambda: echo.stdout().endswith("\n"), 5.0, "echo to print the command")
        client_session().put(keys.GAIT_COMMAND.key("test"), b"\x81\xa4type")  # truncated
        assert echo.wait(timeout_s=10.0) == EXIT_OK, echo.stderr()
    lines = [json.loads(line) for line in echo.stdout().splitlines()]
    assert lines[0] == {"key": "rhex/test/drive/command", "message": {
        "type": "GaitCommand", "source": "supervisor", "seq": 0, "stamp_ns": sent.stamp_ns, "epoch_ns": a.epoch_ns,
        "version": 1, "speed_level": 2, "forward_mps": 0.2, "turn_radps": -0.3, "stop": False,
        "frame_stamp_ns": None, "replayed": False}}
    assert lines[1]["key"] == "rhex/test/drive/command" and lines[1]["rejected"] in ("truncated", "malformed")


def test_echo_liveliness_lists_processes(router, node_config, spawn) -> None:
    echo = spawn("echo", ["echo", "--liveliness", "--count", "1", "--duration", "10", "--config", str(node_config)])
    assert echo.wait(timeout_s=10.0) == EXIT_OK, echo.stderr()
    assert json.loads(echo.stdout().splitlines()[0])["process"] == "router"


def test_pose_invalid_carries_no_numbers_end_to_end(router, node_config) -> None:
    """The schema rule survives the wire: a consumer never sees a number in an invalid pose."""
    with _node(node_config, "pose") as a, _node(node_config, "supervisor") as b:
        sub = b.subscribe(keys.POSE, max_age_s=5.0)
        pub = a.publisher(keys.POSE)
        pub.wait_matched(5.0, "the supervisor's subscription")
        with pytest.raises(ValueError):
            pub.publish(valid=False, status="stale_bearings", x_m=1.0, y_m=0.0, theta_rad=0.0,
                        bearings_seq=1, bearings_stamp_ns=0, frame_stamp_ns=0)
        pub.publish(valid=False, status="stale_bearings", bearings_seq=1, bearings_stamp_ns=0, frame_stamp_ns=0)
        got = sub.recv(timeout_s=5.0)
        assert isinstance(got, PoseEstimate) and not got.valid and got.x_m is None
