"""The recorder trusts no message: a real `earl-recorder` subprocess, fed by another local client.

Before: a status naming `../../x` or an absolute path made it write outside rig.session_dir; a 100k-deep
status, a NUL byte or an over-long name killed it; `{"replay": true}` from any client stopped the
recording; a 10 MB payload was stored whole."""

import json
import signal

from rig import messages
from rig.messages import AgentStatus, LogRecord
from rig.recording.reader import read_metadata, read_part
from rig.recording.writer import part_paths
from tests.conftest import wait_for


def status(session: str, replay: bool = False) -> bytes:
    return messages.encode(
        AgentStatus(session=session, setting="a", run=0, trial=1, state="running", paced=False, replay=replay)
    )


def note(text: str) -> bytes:
    return messages.encode(LogRecord(process="attacker", level="WARNING", message=text))


def test_hostile_statuses_and_payloads_neither_kill_the_recorder_nor_escape_the_session_dir(
    router, spawn, bus_factory, tmp_path
):
    sessions = tmp_path / "a" / "b" / "sessions"
    flags = [f"rig.connect={router}", f"rig.session_dir={sessions}", "recorder.chunk_seconds=0.1"]
    recorder = spawn.start("recorder", ["-m", "processes.recorder", *[a for f in flags for a in ("--set", f)]])
    client = bus_factory("attacker", log_to_bus=False)
    wait_for(lambda: "recorder" in client.alive(timeout=0.5), 60, "the recorder")
    good = sessions / "good"

    def put_until(path, payload: bytes, key="agent/status"):
        def there() -> bool:
            assert recorder.poll() is None, recorder.log_path.read_text()
            client.put_raw(key, payload)
            return path.exists()

        wait_for(there, 30, f"{path}", interval=0.2)

    good.mkdir(parents=True)
    (good / "session.json").write_text("{}")  # as the agent makes it before it announces the session
    put_until(good / "recording-000.mcap", status("good"))
    outside = [tmp_path / "a" / "escape", tmp_path / "absolute"]
    hostile = [
        status("../../escape"),
        status(str(tmp_path / "absolute")),
        status("a\x00b"),
        status("x" * 300),
        status(".."),
        status("made-up"),
        b'{"schema":"agent.status/1","session":' + b"[" * 100_000 + b"]" * 100_000 + b"}",
        b"\xff\xfe not json",
        json.dumps({"session": "../../escape"}).encode(),
    ]
    big = b'{"schema":"log.record/1","message":"' + b"x" * 10_000_000 + b'"}'
    recorder_log = recorder.log_path

    def noted() -> bool:  # samples can be dropped under load (congestion control DROP): put again until seen
        assert recorder.poll() is None, recorder_log.read_text()
        for payload in hostile:
            client.put_raw("agent/status", payload)
        client.put_raw("agent/status", status("good", replay=True))  # no replay token: not believed
        client.put_raw("log/attacker", big)
        text = recorder_log.read_text()
        return "over the" in text and "replay token" in text and "not a directory name" in text

    wait_for(noted, 60, "the recorder to log the refusals", interval=0.5)

    def recorded(text: bytes) -> bool:  # read_part reads an unfinished file up to its last flushed chunk
        assert recorder.poll() is None, recorder_log.read_text()
        client.put_raw("log/attacker", note(text.decode()))
        return any(text in m.payload for part in part_paths(good) for m in read_part(part))

    wait_for(lambda: recorded(b"last"), 30, "a note after the garbage to be recorded", interval=0.3)
    recorder.send_signal(signal.SIGTERM)
    assert recorder.wait(timeout=60) == 0
    assert "Traceback" not in recorder_log.read_text()
    for path in outside:
        assert not path.exists()
    assert sorted(p.name for p in sessions.iterdir() if p.is_dir()) == ["good"]  # no made-up session either
    (part,) = part_paths(good)
    payloads = [m.payload for m in read_part(part)]
    assert max(len(p) for p in payloads) < messages.MAX_PAYLOAD_BYTES  # the 10 MB one is not stored
    assert any(b"last" in p for p in payloads)  # put after the spoofed replay flag: it did not stop recording
    assert read_metadata(part)["session"] == "good"
