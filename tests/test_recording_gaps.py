"""The pieces of a recording that loses nothing, on the library with the test router (docs/recording.md):
one publisher per key, kept keys cached and numbered, exact timestamps, a refill for a late recorder, gap
records for overflow and misses, the stop order of `earl up`."""

import queue
import re
import threading
from pathlib import Path

import pytest

from processes.recorder import GAP_KEY, RecorderService
from rig import messages
from rig.bus import KEPT_HISTORY, BusError, publish_options
from rig.config import build_config
from rig.messages import AgentStatus, AgentTrial, LogRecord, RecorderGap
from rig.recording.reader import read_part
from rig.recording.writer import part_paths
from tests.conftest import wait_for


def trial(n: int) -> AgentTrial:
    return AgentTrial(
        session="s1",
        setting="a",
        run=0,
        trial=n,
        steps=10,
        capped=False,
        env_reward=1.0,
        social_reward=0.0,
        social_events=0,
    )


def step(n: int, provisional: bool = False) -> messages.AgentStep:
    return messages.AgentStep(
        session="s1",
        setting="a",
        run=0,
        trial=1,
        step=n,
        x=1.0,
        y=2.0,
        heading=0,
        cell=(1, 2),
        action=0,
        env_reward=0.0,
        social_reward=0.0,
        value=0.0,
        next_value=0.0,
        td_error=0.0,
        preferences=[0.2] * 5,
        in_social_cell=False,
        paced=False,
        provisional=provisional,
    )


def note(text: str) -> LogRecord:
    return LogRecord(process="test", level="WARNING", message=text)


def test_one_publisher_per_key_and_kept_keys_block_and_are_cached(bus_factory):
    bus = bus_factory("agent")
    bus.publisher("agent/step", history=50)
    assert bus.publisher("agent/step", history=50) is bus.publisher("agent/step", history=50)
    with pytest.raises(BusError, match=r"already declared agent/step with history=50, block=False"):
        bus.publisher("agent/step", history=5, block=True)
    assert publish_options("agent/trial") == (KEPT_HISTORY, True)
    assert publish_options("agent/trial", 400, block=False) == (400, True)  # kept: always blocks
    assert publish_options("ack/camera") == (KEPT_HISTORY, True)
    assert publish_options("emotion/state", 1) == (1, False)
    with pytest.raises(BusError, match="history_publisher"):
        bus.publish_to_history("agent/trial", trial(1))


def test_a_late_recorder_gets_the_caches_of_the_stream_its_reliable_lane_and_kept_keys(bus_factory):
    agent = bus_factory("agent")
    agent.publisher("agent/step", history=100)
    for i in range(5):
        agent.publish("log/test", note(f"dropped stream {i}"))  # no cache: nobody hears it later
        agent.publish("agent/step", step(i))
    agent.publish_reliably("agent/step", step(99, provisional=True))
    agent.publish("agent/trial", trial(1))
    agent.acknowledge("cmd/experiment", "start")
    late = bus_factory("recorder")
    stream = late.receive_all("**", capacity=1000, on_miss=lambda source, count: None)
    got: list = []
    threading.Thread(target=lambda: [got.append(s) for s in iter(stream.next, None)], daemon=True).start()
    wait_for(lambda: len(got) >= 8, 30, lambda: f"the caches (got {got})")
    seen: dict[str, list[bytes]] = {}
    for key, payload, _, _ in list(got):
        seen.setdefault(key, []).append(payload)
    provisional = messages.encode(step(99, provisional=True))  # a cache of its own: in order within it
    assert [p for p in seen["agent/step"] if p != provisional] == [messages.encode(step(i)) for i in range(5)]
    assert seen["agent/step"].count(provisional) == 1
    assert seen["agent/trial"] == [messages.encode(trial(1))] and len(seen["ack/agent"]) == 1
    assert "log/test" not in seen


def test_fetch_cached_brings_each_cache_whole_with_its_publish_times_and_nothing_uncached(bus_factory):
    agent = bus_factory("agent")
    agent.publisher("agent/step", history=2000)
    for i in range(2500):  # more than the cache holds: the newest 2000 stay
        agent.publish("agent/step", step(i))
    agent.publish("agent/trial", trial(1))
    agent.publish("log/test", note("a dropped stream: no cache"))
    recorder = bus_factory("recorder")
    got: list = []
    count = recorder.fetch_cached("**", lambda key, payload, ns: got.append((key, payload, ns)))
    assert count == len(got) == 2001
    steps = [messages.decode(p, messages.AgentStep).step for k, p, _ in got if k == "agent/step"]
    assert steps == list(range(500, 2500))  # in order, the cache's newest
    assert [k for k, _, _ in got if k != "agent/step"] == ["agent/trial"]
    stamps = [ns for k, _, ns in got if k == "agent/step"]
    assert all(isinstance(ns, int) for ns in stamps) and stamps == sorted(stamps)


def test_publish_time_is_the_zenoh_timestamp_to_the_nanosecond(bus_factory):
    publisher, subscriber = bus_factory("a"), bus_factory("b")
    stamps: queue.Queue = queue.Queue()
    raw: queue.Queue = queue.Queue()
    subscriber.subscribe_raw("log/a", lambda key, payload, ns: stamps.put(ns), stamped=True)
    subscriber.session.declare_subscriber(subscriber.key("log/a"), lambda sample: raw.put(sample.timestamp))
    wait_for(lambda: publisher.publish("log/a", note("x")) or not stamps.empty(), 10)
    ns, stamp = stamps.get(timeout=10), raw.get(timeout=10)
    ntp = stamp.get_time_as_ntp64()
    assert ns == ntp.as_secs() * 1_000_000_000 + ntp.subsec_nanos()  # not cut to microseconds


@pytest.fixture
def recorder(bus_factory, tmp_path):
    (tmp_path / "s1").mkdir()
    (tmp_path / "s1" / "session.json").write_text("{}")
    cfg = build_config(
        {"rig": {"session_dir": str(tmp_path)}, "recorder": {"chunk_seconds": 0.1, "queue_messages": 1000}}
    )
    service = RecorderService(cfg, bus_factory("recorder"))
    assert service.fetched.wait(30)  # its cache fetches are over (nothing cached yet): no refill below
    stop = threading.Event()
    thread = threading.Thread(target=service.run, args=(stop,), daemon=True)

    def finish() -> list:
        if thread.is_alive():
            stop.set()
            thread.join(timeout=10)
        service.close()
        (part,) = part_paths(tmp_path / "s1")
        return list(read_part(part))

    service.start, service.finish = thread.start, finish
    yield service
    stop.set()


def gaps(recorded) -> list[RecorderGap]:
    return [messages.decode(m.payload, RecorderGap) for m in recorded if m.key == GAP_KEY]


def test_what_the_queue_had_no_room_for_is_counted_and_marked_in_the_file_and_on_the_bus(recorder, bus_factory):
    publisher, watcher = bus_factory("test"), bus_factory("watcher")
    announced: queue.Queue = queue.Queue()
    watcher.subscribe(GAP_KEY, announced.put)
    publisher.publisher("log/test", block=True)  # the writer is not running yet: the queue fills
    publisher.publish(
        "agent/status", AgentStatus(session="s1", setting="a", run=0, trial=1, state="running", paced=False)
    )
    for i in range(1500):
        publisher.publish("log/test", note(str(i)))
    wait_for(lambda: recorder.overflowed + recorder._queue.qsize() >= 1501, 30, "every message received")
    recorder.start()
    wait_for(lambda: not recorder._queue.full(), 30, "the writer to make room")  # "after" fits, then
    publisher.publish("log/test", note("after"))
    gap = announced.get(timeout=30)
    recorded = recorder.finish()
    assert gap.reason == "overflow" and gap.count == recorder.overflowed > 0 and gap.end >= gap.start
    assert gaps(recorded) == [gap]
    # (the warnings of this process go out on every bus's log/<process> too: logger set, so left aside)
    notes = [
        r.message
        for r in (messages.decode(m.payload, LogRecord) for m in recorded if m.key == "log/test")
        if not r.logger
    ]
    # every note is recorded or counted (the count may hold a few other keys' messages too), in order
    assert len(notes) < 1501 <= len(notes) + gap.count and notes[-1] == "after"
    assert [int(n) for n in notes[:-1]] == sorted(int(n) for n in notes[:-1])
    times = [m.log_time_ns for m in recorded]
    assert times == sorted(times)


def test_samples_a_cache_could_not_refill_become_a_gap_on_their_key(recorder, bus_factory):
    publisher = bus_factory("test")
    publisher.publisher("emotion/state", history=1)
    recorder.start()
    publisher.publish(
        "agent/status", AgentStatus(session="s1", setting="a", run=0, trial=1, state="running", paced=False)
    )
    publisher.publish("emotion/state", messages.EmotionState(model="m", pleasure=0, arousal=0, dominance=0))
    wait_for(lambda: "emotion/state" in recorder._sources.values(), 30, "a sample from the cached publisher")
    source = next(s for s, key in recorder._sources.items() if key == "emotion/state")
    pub = publisher._publishers["emotion/state"]
    assert source == f"{pub.id.zid}/{pub.id.eid}"  # what Zenoh's miss listener names
    recorder._on_miss(source, 7)  # what Zenoh calls when recovery from the cache failed
    wait_for(lambda: not recorder._misses, 30)
    (gap,) = gaps(recorder.finish())
    assert (gap.reason, gap.count, gap.key, gap.source) == ("missed", 7, "emotion/state", source)


def test_earl_up_stops_the_recorder_after_every_process_it_records(tmp_path):
    from rig.launch import SPECS
    from rig.up import Child, Supervisor

    class Running:
        def poll(self):
            return None

    children = [
        Child(SPECS[name], [], tmp_path / name)
        for name in ("router", "head-emulator", "recorder", "agent", "camera", "emotion", "head")
    ]
    for child in children:
        child.proc = Running()
    groups = [[c.spec.name for c in group] for group in Supervisor(children, build_config({})).stop_groups()]
    assert groups == [["head"], ["agent", "camera", "emotion"], ["head-emulator", "recorder"], ["router"]]


def test_processes_publish_through_the_bus_not_through_raw_publishers():
    # one way to publish (rig.bus.Bus): a raw `.put` on a declared publisher bypasses the key's options
    root = Path(__file__).parents[1]
    raw = re.compile(r"publisher\([^)]*\)\.put\(|\.put\(encode\(|_pub\.put\(")
    found = [
        f"{path.relative_to(root)}:{n}"
        for folder in ("rig", "processes")
        for path in sorted((root / folder).rglob("*.py"))
        if path.name != "bus.py"
        for n, line in enumerate(path.read_text().splitlines(), 1)
        if raw.search(line)
    ]
    assert not found, found
