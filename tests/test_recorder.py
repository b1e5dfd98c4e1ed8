"""The recorder as a real subprocess on a real rig (router, camera, agent), read back independently.

One module-scoped rig records one short social session three times over:
- part 000: the recorder is up before the agent and camera start and is stopped (SIGTERM) once the
  camera has exited and the agent is paused, so it must hold exactly what a subscriber beside it counted;
- part 001: a second recorder starts, the agent goes on, and the recorder is killed with SIGKILL;
- part 002: a third recorder continues the same session in a new file.
The tests then read the files with the `mcap` package's own reader, replay part 000 onto another rig id,
and export it to Parquet.
"""

import json
import signal
import threading
import time
import uuid
from collections import defaultdict

import pyarrow.parquet as pq
import pytest
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader

from rig import messages
from rig.bus import KEPT, Bus
from rig.recording.channels import IMAGE_SCHEMA_NAME
from rig.recording.export import export
from rig.recording.reader import read_metadata, read_part, read_recording
from rig.recording.replay import replay
from rig.recording.writer import part_paths
from tests.conftest import Spawned, free_port, rig_overrides, start_router, wait_for

SETTINGS = """
[non-social]
magnitude = 0.0

[rec]
magnitude = 2.0
window = [1, 1000]
"""
CHUNK_SECONDS = 0.25
# The recorder keeps a preview at most every 2 s and the camera sends 8 a second, so once the subscriber
# has counted PREVIEWS of them the recorder has dropped some unless the camera ran sixteen times slower.
RECORDER_PREVIEW_HZ = 0.5
CAMERA_PREVIEW_HZ = 8.0
PREVIEWS = 4
REACTIONS = 3  # complete paced steps in the first part
# one xdist worker builds the module's rig once and runs every test on it (loadgroup would otherwise
# hand tests to both workers and each would build a rig of its own)
pytestmark = pytest.mark.xdist_group("recorder")


class Counter:
    """What a plain subscriber on earl/<rig>/** received, per key, in order."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.payloads: dict[str, list[bytes]] = defaultdict(list)

    def __call__(self, key: str, payload: bytes) -> None:
        with self.lock:
            self.payloads[key].append(payload)

    def snapshot(self) -> dict[str, list[bytes]]:
        with self.lock:
            return {k: list(v) for k, v in self.payloads.items()}

    def count(self, key: str) -> int:
        with self.lock:
            return len(self.payloads.get(key, ()))


def decoded(payloads, kind):
    return [messages.decode(p, kind) for p in payloads]


def in_order_within(part: list, whole: list) -> bool:
    """Whether `part` is `whole` with some items left out (same order)."""
    rest = iter(whole)
    return all(item in rest for item in part)


def recorded_by_key(path) -> dict[str, list]:
    out: dict[str, list] = defaultdict(list)
    for message in read_part(path):
        out[message.key].append(message)
    return out


def stop(proc, sig=signal.SIGTERM) -> None:
    proc.send_signal(sig)
    proc.wait(timeout=60)


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("recorder")
    spawn = Spawned(tmp)
    rig_id, port, sessions = f"r{uuid.uuid4().hex[:8]}", free_port(), tmp / "sessions"
    settings = tmp / "settings.toml"
    settings.write_text(SETTINGS)
    shared = [
        *rig_overrides(rig_id, port, sessions),
        "--set",
        f"agent.settings_file='{settings}'",
        "--set",
        "agent.setting=rec",
    ]
    agent_args = [
        "-m",
        "processes.agent",
        *shared,
        "--set",
        "agent.pace_seconds=0.02",
        "--set",
        "agent.status_every_seconds=60",
        "--set",
        "agent.trials=400",
        "--set",
        "agent.cap=150",
    ]
    recorder_args = [
        "-m",
        "processes.recorder",
        *shared,
        "--set",
        f"recorder.chunk_seconds={CHUNK_SECONDS}",
        "--set",
        f"recorder.preview_hz={RECORDER_PREVIEW_HZ}",
    ]
    camera_args = [
        "-m",
        "processes.camera",
        *shared,
        "--set",
        f"camera.calibration_dir='{tmp}'",
        "--set",
        f"camera.preview_hz={CAMERA_PREVIEW_HZ}",
    ]
    result = {"tmp": tmp, "rig_id": rig_id, "port": port}
    try:
        start_router(spawn, rig_id, port, sessions)
        watcher = Bus.connect(f"tcp/127.0.0.1:{port}", process="watcher", rig_id=rig_id, log_to_bus=False)
        counter = Counter()
        watcher.subscribe_raw("**", counter)

        # part 000: everything from the agent's first message to its last
        recorder = spawn.start("recorder1", recorder_args)
        wait_for(lambda: "recorder" in watcher.alive(timeout=0.5), 60, "the recorder")
        camera = spawn.start("camera", camera_args)
        spawn.start("agent", agent_args)

        def from_faces() -> int:
            return sum(b'"outcome":"face"' in p for p in counter.snapshot().get("agent/reaction", []))

        wait_for(
            lambda: (
                from_faces() >= REACTIONS
                and counter.count("agent/trial") >= 1
                and counter.count("camera/preview") >= PREVIEWS
            ),
            120,
            f"{REACTIONS} reactions to a face reading, a trial and {PREVIEWS} previews",
        )
        # quiet the rig: no camera, the agent paused (and no periodic status, see agent_args)
        stop(camera)
        watcher.publish("cmd/experiment", messages.ExperimentCommand(action="pause"))
        wait_for(
            lambda: any(b'"state":"paused"' in p for p in counter.snapshot().get("agent/status", [])),
            30,
            "the agent to pause",
        )
        (session,) = [p for p in sessions.iterdir() if p.is_dir()]
        # a marker after the last message of the agent and camera: once it is in the file, so is the rest
        watcher.put_raw("test/marker", b'{"marker": 1}')
        wait_for(
            lambda: any(m.key == "test/marker" for m in read_part(session / "recording-000.mcap")),
            30,
            "the marker in part 000",
        )
        result["part0_counts"] = counter.snapshot()
        stop(recorder)

        # part 001: the run goes on, its recorder is killed mid-session
        recorder = spawn.start("recorder2", recorder_args)
        part1 = session / "recording-001.mcap"
        wait_for(lambda: part1.exists(), 60, "part 001")
        watcher.publish("cmd/experiment", messages.ExperimentCommand(action="resume"))
        wait_for(
            lambda: len({m.log_time_ns // int(CHUNK_SECONDS * 1e9) for m in read_part(part1)}) >= 4,
            60,
            "a second of chunks in part 001",
        )
        result["killed"] = time.time()
        stop(recorder, signal.SIGKILL)

        # part 002: a new recorder continues the same session
        recorder = spawn.start("recorder3", recorder_args)
        part2 = session / "recording-002.mcap"
        wait_for(
            lambda: part2.exists() and any(m.key == "agent/step" for m in read_part(part2)),
            60,
            "agent steps in part 002",
        )
        stop(recorder)
        watcher.close()
        result["session"] = session
        yield result
    finally:
        spawn.kill_all()


@pytest.mark.slow
def test_recording_holds_what_a_subscriber_counted_with_schemas_and_ordered_times(rig):
    path = rig["session"] / "recording-000.mcap"
    counts = {k: len(v) for k, v in rig["part0_counts"].items() if not k.startswith("test/")}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None  # stopped cleanly: indexed
        by_topic = {c.topic.removeprefix("/"): c for c in summary.channels.values()}
        assert all(c.topic.startswith("/") for c in summary.channels.values())  # Foxglove's topic paths
        for topic, channel in by_topic.items():
            if topic.startswith("test/"):
                assert channel.schema_id == 0  # a key the rig has no schema for: kept, schemaless
                continue
            schema = summary.schemas[channel.schema_id]
            if topic == "camera/preview":
                assert schema.name == IMAGE_SCHEMA_NAME
            else:
                kind = messages.kind_for_key(topic)
                assert schema.name == messages.schema_of(kind) and schema.encoding == "jsonschema"
                assert json.loads(schema.data)["type"] == "object"
            assert channel.message_encoding == "json"
        recorded = {
            by_topic_name: summary.statistics.channel_message_counts[c.id] for by_topic_name, c in by_topic.items()
        }
        last: dict[str, int] = {}
        preview_times = []
        for _, channel, message in reader.iter_messages(log_time_order=False):
            assert message.log_time >= last.get(channel.topic, 0), channel.topic
            last[channel.topic] = message.log_time
            assert message.publish_time > 0
            if channel.topic == "/camera/preview":
                preview_times.append(message.log_time)
    for key in ("agent/step", "agent/trial", "agent/status", "agent/reaction", "face/expression"):
        assert key in counts, f"the subscriber saw no {key}"
    previews = counts.pop("camera/preview")
    # a kept key is sent with blocking congestion control: the recording holds exactly what the watcher got;
    # a stream (unpaced agent/step, face/expression) is sent with DROP, which the plain watcher may miss under
    # load and the recorder's advanced subscriber recovers: at least as many (the next test: none missing)
    assert {k: recorded.get(k) for k in counts if k.startswith(KEPT)} == {
        k: n for k, n in counts.items() if k.startswith(KEPT)
    }
    assert all(recorded.get(k, 0) >= n for k, n in counts.items()), (recorded, counts)
    # previews at the recorder's reduced rate: fewer than the camera sent, but some, and spaced by the rate
    assert 0 < recorded["camera/preview"] < previews
    gaps = [b - a for a, b in zip(preview_times, preview_times[1:])]
    assert all(gap >= 1e9 / RECORDER_PREVIEW_HZ for gap in gaps), gaps
    assert read_metadata(path)["session"] == rig["session"].name


@pytest.mark.slow
def test_payloads_are_the_subscribers_in_order_and_reactions_match_steps(rig):
    part0 = recorded_by_key(rig["session"] / "recording-000.mcap")
    for key, payloads in rig["part0_counts"].items():
        if key.startswith(KEPT):
            assert [m.payload for m in part0[key]] == payloads, key
        elif key != "camera/preview":  # a DROP stream: everything the watcher got, in its order (see above)
            assert in_order_within(payloads, [m.payload for m in part0[key]]), key
    # every step from the agent's first to its last before the pause, once each
    step_payloads = [m.payload for m in part0["agent/step"]]
    assert len(set(step_payloads)) == len(step_payloads)
    by_trial = defaultdict(list)
    for s in decoded(step_payloads, messages.AgentStep):
        if not s.provisional:
            by_trial[s.trial].append(s.step)
    assert sorted(by_trial) == list(range(1, len(by_trial) + 1))
    assert all(sorted(n) == list(range(1, len(n) + 1)) for n in by_trial.values())
    steps = {
        (s.trial, s.step): s
        for s in decoded([m.payload for m in part0["agent/step"]], messages.AgentStep)
        if not s.provisional
    }
    reactions = decoded([m.payload for m in part0["agent/reaction"]], messages.AgentReaction)
    assert len(reactions) >= REACTIONS
    for r in reactions:
        step = steps[(r.trial, r.step)]
        assert step.in_social_cell and step.paced == r.paced
        assert step.social_reward == r.social_reward
        if r.outcome == "face":
            assert r.face is not None and r.face.face_found and 0 <= r.face_age_s <= 0.5
            assert step.social_source == "face" and r.human == {"happy": 1, "fear": -1, "neutral": 0}[r.face.dominant]
        else:
            assert r.human == 0.0 or r.outcome == "manual"


@pytest.mark.slow
def test_a_killed_recorder_leaves_a_readable_file_and_the_next_continues_the_session(rig):
    session = rig["session"]
    assert [p.name for p in part_paths(session)] == ["recording-000.mcap", "recording-001.mcap", "recording-002.mcap"]
    killed = list(read_part(session / "recording-001.mcap"))
    independent, ended = 0, None
    with open(session / "recording-001.mcap", "rb") as f:  # the mcap package's own sequential reader
        try:
            for record in StreamReader(f).records:
                independent += isinstance(record, McapMessage)
        except McapError as e:  # no summary or footer: it was killed
            ended = e
    assert ended is not None and independent == len(killed)
    assert killed and killed[-1].log_time_ns / 1e9 > rig["killed"] - 2 * CHUNK_SECONDS - 2.0  # lost ~ a chunk
    steps = [messages.decode(m.payload, messages.AgentStep) for m in killed if m.key == "agent/step"]
    assert steps and {s.session for s in steps} == {session.name}
    after = list(read_part(session / "recording-002.mcap"))
    assert after[0].log_time_ns >= killed[-1].log_time_ns
    assert read_metadata(session / "recording-002.mcap")["session"] == session.name
    later = [messages.decode(m.payload, messages.AgentStep) for m in after if m.key == "agent/step"]
    assert (later[-1].trial, later[-1].step) > (steps[-1].trial, steps[-1].step)
    # the whole session reads as one sequence, part after part; what a restarted recorder refilled from
    # the publishers' caches and an earlier part already holds is left out, and is exactly such a copy
    everything = [m for p in part_paths(session) for m in read_part(p)]
    assert len(list(read_recording(session, repeats=True))) == len(everything)
    whole = list(read_recording(session))
    kept = {(m.part, m.key, m.publish_time_ns, m.payload) for m in whole}
    left_out = [m for m in everything if (m.part, m.key, m.publish_time_ns, m.payload) not in kept]
    assert left_out and len(whole) + len(left_out) == len(everything)
    earlier = {}
    for m in everything:
        earlier.setdefault((m.key, m.publish_time_ns, m.payload), m.part)
    assert all(earlier[(m.key, m.publish_time_ns, m.payload)] < m.part for m in left_out)


@pytest.mark.slow
def test_replay_gives_a_subscriber_the_same_payloads(rig):
    source = list(read_part(rig["session"] / "recording-000.mcap"))
    target = f"{rig['rig_id']}-replay"
    endpoint = f"tcp/127.0.0.1:{rig['port']}"
    received = Counter()
    with (
        Bus.connect(endpoint, process="viewer", rig_id=target, log_to_bus=False) as viewer,
        Bus.connect(endpoint, process="replay", rig_id=target, log_to_bus=False) as player,
    ):
        viewer.subscribe_raw("**", received)
        # The player sends the marker: its session drops a put while it does not yet know of the viewer's
        # subscription (Zenoh filters writes without a matching subscriber), so the player must know first.
        wait_for(
            lambda: player.put_raw("test/ready", b"1") or received.count("test/ready"),
            10,
            "the viewer's subscription, known to the player",
        )
        sent = replay(player, source, speed=10.0)
        player.put_raw("test/done", b"1")
        wait_for(lambda: received.count("test/done"), 30, "the end of the replay")
    got = received.snapshot()
    wanted: dict[str, list[bytes]] = defaultdict(list)
    for m in source:
        if not m.key.startswith(("cmd/", "test/")):
            wanted[m.key].append(m.payload)
    assert sent == sum(len(v) for v in wanted.values()) + sum(1 for m in source if m.key.startswith("test/"))
    for key, payloads in wanted.items():
        if key == "agent/status":
            statuses = decoded(got[key], messages.AgentStatus)
            assert all(s.replay for s in statuses)  # marked, never taken for a live run
            for s in statuses:
                s.replay = False
            assert [messages.encode(s) for s in statuses] == payloads
        else:
            assert got.get(key) == payloads, key


@pytest.mark.slow
def test_export_writes_one_flat_parquet_table_per_key(rig, tmp_path):
    path = rig["session"] / "recording-000.mcap"
    counts = export(read_part(path), tmp_path)
    steps = pq.read_table(tmp_path / "agent.step.parquet")
    assert steps.num_rows == counts["agent/step"]
    assert {"log_time_ns", "publish_time_ns", "x", "y", "heading", "preferences", "provisional"} <= set(
        steps.column_names
    )
    assert steps.column("x").type == "double" and len(steps.column("preferences")[0]) == 5
    faces = pq.read_table(tmp_path / "face.expression.parquet")
    assert {"intensities.happy", "intensities.fear", "intensities.neutral", "confidence"} <= set(faces.column_names)
    reactions = pq.read_table(tmp_path / "agent.reaction.parquet")
    assert {"outcome", "face_age_s", "social_reward", "face.frame", "face.intensities.happy"} <= set(
        reactions.column_names
    )
    previews = pq.read_table(tmp_path / "camera.preview.parquet").column("jpeg").to_pylist()
    assert previews and all(p[:2] == b"\xff\xd8" for p in previews)  # JPEG bytes again
