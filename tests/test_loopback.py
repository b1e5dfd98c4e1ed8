"""The in-process bus (rig.loopback) behaves as the Zenoh bus where a service can tell: the same scenario
runs on both and must give the same answers."""

import queue
import threading

import pytest

from rig.messages import AgentStatus, CommandAck, ExperimentCommand, LogRecord, encode, now
from tests.conftest import wait_for
from tests.test_agent_process import face


@pytest.fixture(params=["zenoh", "loopback"])
def buses(request):
    """A bus factory of either kind: the contract below must hold on both."""
    return request.getfixturevalue("bus_factory" if request.param == "zenoh" else "loop_factory")


def status(trial: int) -> AgentStatus:
    return AgentStatus(
        session="s",
        setting="a",
        run=1,
        trial=trial,
        state="running",
        paced=False,
        variant="default",
        trials_total=10,
        maze="reference",
        time=now(),
    )


def routed(send, received: queue.Queue) -> None:
    """Send probes until `received` gets one. Zenoh routes a new subscription to the publisher a moment
    later and drops what is published before (on a loaded machine, seconds); the loopback bus at once."""
    wait_for(lambda: send() or not received.empty(), what="the new subscription to be routed", interval=0.1)


def real(received: queue.Queue, n: int, probe) -> list:
    """The next `n` messages that are not probes."""
    out: list = []
    while len(out) < n:
        message = received.get(timeout=30)
        if not probe(message):
            out.append(message)
    return out


def test_publish_subscribe_history_acks_and_presence_agree(buses):
    agent, dashboard = buses("agent"), buses("dashboard", log_to_bus=False)
    got: queue.Queue = queue.Queue()
    dashboard.subscribe("agent/status", got.put)
    pub = agent.publisher("agent/status", history=2)
    routed(lambda: pub.put(encode(status(0))), got)  # trial 0: a probe
    for trial in (1, 2, 3):
        pub.put(encode(status(trial)))
    assert [s.trial for s in real(got, 3, lambda s: s.trial == 0)] == [1, 2, 3]  # in order
    batched: queue.Queue = queue.Queue()  # a batched subscription: the same messages, the same order
    dashboard.subscribe("log/agent", batched.put, batched=True)
    routed(
        lambda: agent.publish_reliably("log/agent", LogRecord(process="agent", level="INFO", message="probe")), batched
    )
    for n in range(500):
        agent.publish_reliably("log/agent", LogRecord(process="agent", level="INFO", message=str(n)))
    assert [r.message for r in real(batched, 500, lambda r: r.message == "probe")] == [str(n) for n in range(500)]
    # a late joiner that asks for history gets the cache (the last 2), one that does not gets nothing old
    late, plain = queue.Queue(), queue.Queue()
    dashboard.subscribe("agent/status", late.put, history=True)
    dashboard.subscribe("agent/status", plain.put)
    assert sorted(late.get(timeout=30).trial for _ in range(2)) == [2, 3]
    fetched: list = []  # a direct fetch of the caches: the same two, nothing of an uncached key
    assert dashboard.fetch_cached("**", lambda key, payload, ns: fetched.append(key)) == 2
    assert fetched == ["agent/status"] * 2
    # a malformed message is dropped; the subscription lives on
    routed(lambda: pub.put(encode(status(0))), plain)
    agent.put_raw("agent/status", b"{not json")
    pub.put(encode(status(4)))
    assert real(plain, 1, lambda s: s.trial == 0)[0].trial == 4
    # acknowledge answers on ack/<process>; a wildcard subscription needs its kind
    acks: queue.Queue = queue.Queue()
    dashboard.subscribe("ack/*", acks.put, kind=CommandAck)
    with pytest.raises(ValueError, match="wildcard"):
        dashboard.subscribe("ack/*", acks.put)
    routed(lambda: agent.acknowledge("cmd/experiment", "pause", refused="nothing to pause"), acks)
    ack = acks.get(timeout=30)
    assert (ack.process, ack.outcome, ack.detail) == ("agent", "refused", "nothing to pause")
    # presence: tokens come and go, watchers hear both
    changes: queue.Queue = queue.Queue()
    dashboard.watch_alive(lambda name, alive: changes.put((name, alive)))
    wait_for(lambda: {"agent", "dashboard"} <= dashboard.alive(), what="both tokens")
    camera = buses("camera")
    wait_for(lambda: dashboard.present("camera"), what="camera's token")  # Zenoh: routed a moment later
    seen = set()
    while ("camera", True) not in seen:
        seen.add(changes.get(timeout=30))
    camera.close()
    while ("camera", False) not in seen:
        seen.add(changes.get(timeout=30))


def test_a_handler_that_raises_does_not_end_the_subscription(buses):
    camera, agent = buses("camera"), buses("agent", log_to_bus=False)
    got, calls = queue.Queue(), []

    def handler(reading):
        calls.append(reading)
        if len(calls) == 1:
            raise RuntimeError("a bug in a handler")
        got.put(reading)

    agent.subscribe("face/expression", handler)
    routed(lambda: camera.publish("face/expression", face("happy")), got)  # the first one heard raised
    assert len(calls) >= 2 and got.get().dominant == "happy"


def test_publish_checks_the_message_against_the_keys_type(buses):
    bus = buses("dashboard")
    with pytest.raises(TypeError, match="cmd/experiment.*carries ExperimentCommand, not AgentStatus"):
        bus.publish("cmd/experiment", status(1))
    with pytest.raises(KeyError, match="no schema"):
        bus.publish("agent/nonsense", ExperimentCommand(action="start"))


def test_delivery_is_never_on_the_publishers_thread(loop_factory):
    """A service may publish while holding its own lock, and its handler take that lock: no deadlock."""
    a, b = loop_factory("a"), loop_factory("b", log_to_bus=False)
    lock, done = threading.Lock(), threading.Event()

    def handler(record):
        with lock:
            done.set()

    b.subscribe("log/a", handler, kind=LogRecord)
    with lock:
        a.publish("log/a", LogRecord(process="a", level="WARNING", logger="x", message="m", time=now()))
        assert not done.wait(0.2)  # the handler waits for the lock on the hub's thread, not here
    assert done.wait(10)
    loop_factory.hub.settle()
