"""The bus layer over a real router on loopback."""

import logging
import queue

import pytest

from rig import messages
from rig.bus import Bus, BusError
from rig.messages import AgentTrial, FeedbackCommand, LogRecord


def trial(n: int) -> AgentTrial:
    return AgentTrial(
        session="s",
        setting="a",
        run=0,
        trial=n,
        steps=100 + n,
        capped=False,
        env_reward=10.0,
        social_reward=0.0,
        social_events=0,
    )


def wait_for(q: "queue.Queue", timeout: float = 5.0):
    return q.get(timeout=timeout)


def test_typed_roundtrip(bus_factory):
    a, b = bus_factory("agent"), bus_factory("dashboard")
    got: queue.Queue = queue.Queue()
    b.subscribe("cmd/feedback", got.put)
    sent = FeedbackCommand(expression="happy", time=1.5)
    # a subscriber may need a moment to be routed: publish until it arrives
    for _ in range(50):
        a.publish("cmd/feedback", sent)
        try:
            assert wait_for(got, 0.1) == sent
            break
        except queue.Empty:
            continue
    else:
        pytest.fail("message never arrived")


def test_malformed_payloads_are_dropped_and_logged(bus_factory, caplog):
    a, b = bus_factory("scripts"), bus_factory("agent")
    got: queue.Queue = queue.Queue()
    b.subscribe("cmd/feedback", got.put)
    good = messages.encode(FeedbackCommand(expression="fear"))
    bad = [
        b"not json",
        b"{}",
        b'{"schema":"cmd.feedback/1","expression":"angry"}',
        b'{"schema":"cmd.head/1","expression":"happy"}',
        b"[1,2]",
        b"\xff\xfe",
    ]
    with caplog.at_level(logging.WARNING, logger="rig.bus"):
        for _ in range(50):
            for payload in bad:
                a.put_raw("cmd/feedback", payload)
            a.put_raw("cmd/feedback", good)
            try:
                first = wait_for(got, 0.1)
                break
            except queue.Empty:
                continue
        else:
            pytest.fail("the good message never arrived")
    assert first.expression == "fear"
    assert any("malformed" in r.getMessage() for r in caplog.records)
    # rate limited: far fewer log lines than bad payloads sent
    assert sum("malformed" in r.getMessage() for r in caplog.records) < 3


def test_handler_exception_does_not_kill_subscription(bus_factory):
    a, b = bus_factory("scripts"), bus_factory("agent")
    got: queue.Queue = queue.Queue()
    calls = []

    def handler(msg):
        calls.append(msg)
        if len(calls) == 1:
            raise RuntimeError("boom")
        got.put(msg)

    b.subscribe("cmd/feedback", handler)
    for _ in range(50):
        a.publish("cmd/feedback", FeedbackCommand(expression="happy"))
        try:
            wait_for(got, 0.1)
            break
        except queue.Empty:
            continue
    assert len(calls) >= 2


def test_history_for_late_joiners(bus_factory):
    agent = bus_factory("agent")
    pub = agent.publisher("agent/trial", history=50)
    for n in range(1, 6):
        pub.put(messages.encode(trial(n)))
    late = bus_factory("dashboard")
    got: queue.Queue = queue.Queue()
    late.subscribe("agent/trial", got.put, history=True)
    trials = sorted(wait_for(got).trial for _ in range(5))
    assert trials == [1, 2, 3, 4, 5]


def test_liveliness(bus_factory):
    watcher = bus_factory("dashboard")
    events: queue.Queue = queue.Queue()
    watcher.watch_alive(lambda name, alive: events.put((name, alive)))
    camera = bus_factory("camera")
    seen = set()
    while ("camera", True) not in seen:
        seen.add(wait_for(events))
    assert "camera" in watcher.alive()
    camera.close()
    while ("camera", False) not in seen:
        seen.add(wait_for(events))


def test_warnings_are_forwarded_to_log_key(bus_factory):
    dash = bus_factory("dashboard", log_to_bus=False)
    got: queue.Queue = queue.Queue()
    dash.subscribe("log/*", got.put, kind=LogRecord)
    camera = bus_factory("camera")
    for _ in range(50):
        logging.getLogger("rig.test").warning("camera vanished")
        try:
            record = wait_for(got, 0.1)
            break
        except queue.Empty:
            continue
    else:
        pytest.fail("no log record")
    assert record.process == "camera" and record.message == "camera vanished" and record.level == "WARNING"
    camera.close()


def test_closed_bus_refuses_use(bus_factory):
    bus = bus_factory("x")
    bus.close()
    with pytest.raises(BusError, match="closed"):
        bus.publish("cmd/feedback", FeedbackCommand(expression="happy"))


def test_unreachable_router_gives_clear_error():
    from tests.conftest import free_port

    with pytest.raises(BusError, match="cannot reach"):
        Bus.connect(f"tcp/127.0.0.1:{free_port()}", process="x", timeout=0.5)
