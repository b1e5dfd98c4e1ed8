"""A recording that loses nothing, with real processes beside a CPU-heavy job (docs/recording.md).

`earl up --headless` runs router, recorder, agent (full step rate) and emotion while a busy loop keeps a core
occupied; an independent subscriber on `earl/<rig>/**` is the witness. A few seconds in, the recorder is
killed (SIGKILL) and `earl up` restarts it; a few seconds later the rig is stopped. The check is
bench/recording.py's witness scenario (`compare`), which runs the same for 60 s: here the run is short to
keep the suite fast, and the figures of the 60 s run are in docs/recording.md.
"""

import re
import signal
import subprocess
import sys
import uuid

import pytest

from bench.recording import Witness, burn, compare, recorder_pids
from rig.messages import RecorderGap
from rig.recording.check import check_recording
from rig.recording.cli import recording_main
from rig.recording.reader import read_part
from rig.recording.writer import part_paths
from tests.conftest import free_port, rig_overrides, wait_for

BEFORE_KILL_STEPS = 600  # steps recorded in the first part before its recorder is killed
AFTER_RESTART_STEPS = 300  # live steps in the restarted recorder's part before the rig is stopped
MAX_STEPS_MISSING_S = 1.0  # of steps across a kill -9, what a gap record may stand for (docs/recording.md)
# one xdist worker builds the module's rig once for both tests (loadgroup would otherwise give each worker one
# test and each would build a rig)
pytestmark = pytest.mark.xdist_group("recording_lossless")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("lossless")
    rig_id, port = f"ll{uuid.uuid4().hex[:6]}", free_port()
    sessions = tmp / "sessions"
    up_log = tmp / "up.log"
    args = [
        sys.executable,
        "-m",
        "rig.cli",
        "up",
        "--headless",
        "--log-dir",
        str(tmp / "logs"),
        "--only",
        "recorder,agent,emotion",
        *rig_overrides(rig_id, port, sessions),
        "--set",
        "agent.setting=non-social",
        "--set",
        "agent.trials=100000",
        "--set",
        "agent.cap=150",
        "--set",
        "recorder.chunk_seconds=0.25",
    ]
    heavy = burn(1)
    witness = up = None
    try:
        with open(up_log, "wb") as out:
            up = subprocess.Popen(args, stdout=out, stderr=subprocess.STDOUT)
        wait_for(lambda: "running; Ctrl-C" in up_log.read_text(), 120, "earl up to start the rig", interval=0.2)
        witness = Witness(f"tcp/127.0.0.1:{port}", rig_id)

        def steps_in(part) -> int:
            return sum(m.key == "agent/step" for m in read_part(part)) if part.exists() else 0

        session = wait_for(
            lambda: next((p for p in sessions.iterdir() if p.is_dir()), None) if sessions.exists() else None,
            120,
            "the agent's session",
            interval=0.2,
        )
        first = session / "recording-000.mcap"
        wait_for(
            lambda: witness.count("emotion/state") and steps_in(first) >= BEFORE_KILL_STEPS,
            120,
            f"{BEFORE_KILL_STEPS} steps in the first part",
            interval=0.3,
        )
        (pid,) = recorder_pids(up_log)
        subprocess.run(["kill", "-9", str(pid)], check=True)
        second = session / "recording-001.mcap"
        wait_for(lambda: len(recorder_pids(up_log)) == 2, 60, "earl up to restart the recorder", interval=0.1)
        wait_for(
            lambda: steps_in(second) >= AFTER_RESTART_STEPS, 120, "steps in the restarted recorder's part", interval=0.3
        )
        up.send_signal(signal.SIGTERM)
        assert up.wait(timeout=120) == 0, up_log.read_text()[-2000:]
        received = witness.close()
        witness = None
        yield {"session": session, "received": received, "up_log": up_log.read_text()}
    finally:
        if witness is not None:
            witness.close()
        for p in heavy:
            p.kill()
            p.wait()
        if up is not None and up.poll() is None:
            up.kill()
            up.wait()


@pytest.mark.slow
def test_nothing_a_subscriber_or_the_emotion_process_received_is_missing_and_no_trial(run):
    result = compare(run["session"], run["received"])
    assert re.search(r"recorder exited with code -9; restarting in 0 s", run["up_log"])
    assert result["parts"] == 2
    # while a recorder ran, everything the witness received is in the file
    assert not +result["live_missing"], result["live_missing"]
    # across the kill: every finished trial; of the steps the emotion process appraised, what the agent's
    # step cache could not refill (a restart slower than the cache is deep, at this step rate) is at most
    # 1 s of steps, all of it inside the restart's gap record
    assert result["steps_witnessed"] > BEFORE_KILL_STEPS
    assert result["trials"] >= 1 and result["trials_missing"] == []
    missing, rate = result["steps_missing"], result["step_rate"]
    assert len(missing) <= rate * MAX_STEPS_MISSING_S, f"{len(missing)} steps missing at {rate:.0f} steps/s"
    assert result["downtime"]["agent/step"] > 0
    assert result["downtime"]["agent/step"] - result["downtime_refilled"]["agent/step"] <= rate * MAX_STEPS_MISSING_S
    if missing:
        (restart,) = [g for g in result["gaps"] if g.reason == "restart"]
        outside = [t for t in result["steps_missing_times_ns"] if not restart.start - 1 <= t / 1e9 <= restart.end + 1]
        assert outside == [], f"{len(outside)} missing steps outside the restart gap {restart}"
    # the last agent message of the stopped run is in the file (the recorder stops after the agent)
    assert result["last_agent_message_recorded"]
    assert result["backwards"] == 0


@pytest.mark.slow
def test_the_restart_is_marked_and_earl_recording_check_reads_the_torn_part(run, capsys):
    session = run["session"]
    check = check_recording(session)
    first, second = check.parts
    assert first.torn and not second.torn  # killed, then stopped cleanly
    assert second.refilled > 0 and second.repeats > 0  # the caches refilled it, repeats left out
    restart = [g for g in check.gaps if g.reason == "restart"]
    assert len(restart) == 1 and isinstance(restart[0], RecorderGap)
    kill_end = max(m.log_time_ns for m in read_part(part_paths(session)[0])) / 1e9
    assert restart[0].start >= kill_end - 1.0 and restart[0].end > restart[0].start
    assert recording_main(["check", str(session)]) == 0
    out = capsys.readouterr().out
    assert "recording-000.mcap" in out and "torn tail" in out and "trials: all" in out
    # a trial that trials.jsonl holds and the recording does not: exit 1, named
    with open(session / "trials.jsonl", "a") as f:
        f.write('{"run": 0, "trial": 99999, "setting": "non-social"}\n')
    assert recording_main(["check", str(session)]) == 1
    assert "run 0 trial 99999" in capsys.readouterr().out
