"""Publisher matching waits and per-key congestion control, on one local zenoh session (no network at all).

The session is a peer with no endpoints to listen on or connect to and multicast scouting off, so the only
subscribers it can match are its own.
"""

from __future__ import annotations

import dataclasses
import json
import re
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from runtime import keys
from runtime.logs import StructLogger
from runtime.messages import Message
from runtime.pubsub import Publisher, wait_matched

RUNTIME_MD = Path(__file__).resolve().parents[2] / "docs" / "runtime.md"


@pytest.fixture
def session() -> Iterator[zenoh.Session]:
    c = zenoh.Config()
    for k, v in {
        "mode": "peer",
        "listen/endpoints": [],
        "connect/endpoints": [],
        "scouting/multicast/enabled": False,
    }.items():
        c.insert_json5(k, json.dumps(v))
    s = zenoh.open(c)
    try:
        yield s
    finally:
        s.close()


def _publisher(session: zenoh.Session, stream: keys.Stream) -> Publisher[Message]:
    key = stream.key("unit", "unit" if "{process}" in stream.suffix else None)
    return Publisher(session, stream, key, source="unit", epoch_ns=1, shm=False, log=StructLogger("unit"))


def test_waiting_for_a_subscriber_times_out_when_nobody_subscribes(session: zenoh.Session) -> None:
    pub = _publisher(session, keys.POSE)
    # zenoh's MatchingStatus object is truthy even unmatched; its bool is `.matching`
    assert pub._pub.matching_status.matching is False
    assert not pub.matching
    t0 = time.monotonic()
    with pytest.raises(TimeoutError, match=r"^no subscriber \(the supervisor\) matched rhex/unit/pose/estimate "):
        pub.wait_matched(0.5, "the supervisor")
    waited = time.monotonic() - t0
    assert 0.5 <= waited < 5.0, f"waited {waited:.2f} s"


def test_the_wait_returns_when_a_subscriber_appears_while_waiting(session: zenoh.Session) -> None:
    pub = _publisher(session, keys.POSE)
    subs: list[zenoh.Subscriber[None]] = []
    timer = threading.Timer(0.2, lambda: subs.append(session.declare_subscriber(pub.key, lambda _s: None)))
    timer.start()
    try:
        pub.wait_matched(10.0)  # woken by the matching listener, not by a poll
        assert pub.matching
    finally:
        timer.join()
    subs[0].undeclare()
    wait_until_unmatched = time.monotonic() + 5.0
    while pub.matching:  # the status follows the subscriber going away, too
        assert time.monotonic() < wait_until_unmatched, "still matched after the subscriber was undeclared"
        time.sleep(0.01)


def test_a_raw_querier_waits_for_a_queryable(session: zenoh.Session) -> None:
    key = keys.GOAL.key("unit")
    querier = session.declare_querier(key)
    try:
        with pytest.raises(TimeoutError, match=r"^no queryable matched rhex/unit/control/goal within 0\.3 s$"):
            wait_matched(querier, 0.3)
        queryable = session.declare_queryable(key, lambda _q: None)
        wait_matched(querier, 5.0)
        queryable.undeclare()
    finally:
        querier.undeclare()


def test_publishers_take_congestion_control_from_the_stream(session: zenoh.Session) -> None:
    for stream in keys.STREAMS:
        if stream.queryable:
            continue
        assert _publisher(session, stream)._pub.congestion_control == zenoh.CongestionControl.DROP, stream.suffix
    burst = dataclasses.replace(keys.GAIT_COMMAND, congestion="block")
    assert _publisher(session, burst)._pub.congestion_control == zenoh.CongestionControl.BLOCK


def test_the_congestion_table_in_docs_runtime_md_is_the_declared_one() -> None:
    text = RUNTIME_MD.read_text()
    section = text.split("### Congestion control per key", 1)[1].split("\n#", 1)[0]
    documented = dict(re.findall(r"^\| `([^`]+)` \| (drop|block) \|", section, flags=re.M))
    declared = {s.suffix.replace("{process}", "<process>"): s.congestion for s in keys.STREAMS if not s.queryable}
    assert documented == declared, "docs/runtime.md 'Congestion control per key' differs from runtime/keys.py"
