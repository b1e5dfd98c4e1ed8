"""Session directories: atomic checkpoints with checksums, trial rows reconciled on resume."""

import dataclasses
import json

import pytest
import torch

from rig.checkpoint import CheckpointError, decode, encode
from rig.messages import REACTION_COUNT_FIELDS, AgentTrial
from rig.session import CHECKPOINT_KIND, Session, SessionInfo

INFO = SessionInfo(setting="a", base_seed=0, variant="default", maze="reference", trials=200, cap=5000)


def row(n: int) -> dict:
    return {
        "session": "s",
        "setting": "a",
        "run": 0,
        "trial": n,
        "steps": 100 + n,
        "capped": False,
        "env_reward": 10.0,
        "social_reward": 0.0,
        "social_events": 0,
        "manual_events": 0,
        "time": 0.0,
    }


def test_checkpoint_round_trip_and_every_kind_of_damage():
    state = {"w": torch.arange(6.0), "records": [row(1)], "n": 3}
    data = encode(CHECKPOINT_KIND, state)
    back = decode(data, CHECKPOINT_KIND)
    assert torch.equal(back["w"], state["w"]) and back["records"] == state["records"]
    with pytest.raises(CheckpointError, match="checksum"):
        decode(data[:-10], CHECKPOINT_KIND)  # torn
    flipped = bytearray(data)
    flipped[-5] ^= 0xFF
    with pytest.raises(CheckpointError, match="checksum"):
        decode(bytes(flipped), CHECKPOINT_KIND)  # altered
    with pytest.raises(CheckpointError, match="cannot be loaded"):
        decode(b"PK\x03\x04 something else entirely", CHECKPOINT_KIND)
    with pytest.raises(CheckpointError, match="header"):
        decode(b"", CHECKPOINT_KIND)


def test_crash_between_checkpoint_and_row_restores_the_row(tmp_path):
    session = Session.create(tmp_path, INFO, "[rig]\n")
    for n in (1, 2):
        session.append_trial(row(n))
    # the checkpoint already holds trial 3 but the process died before its row was written
    session.save_checkpoint({"records": [row(1), row(2), row(3)]})
    again = Session.all_in(tmp_path)[0]
    state = again.load_checkpoint()
    again.reconcile_trials(state["records"])
    assert [r["trial"] for r in again.read_trials()] == [1, 2, 3]
    csv_lines = (session.path / "trials.csv").read_text().splitlines()
    assert len(csv_lines) == 4 and csv_lines[-1].split(",")[3] == "3"


def test_rows_past_the_checkpoint_are_set_aside_not_lost(tmp_path):
    session = Session.create(tmp_path, INFO, "")
    for n in (1, 2, 3):
        session.append_trial(row(n))
    session.reconcile_trials([row(1)])  # e.g. checkpoint_every_trials = 3: trials 2-3 run again
    assert [r["trial"] for r in session.read_trials()] == [1]
    aside = [json.loads(line) for line in (session.path / "trials.superseded.jsonl").read_text().splitlines()]
    assert [r["trial"] for r in aside] == [2, 3]


def test_torn_last_row_is_skipped(tmp_path):
    session = Session.create(tmp_path, INFO, "")
    session.append_trial(row(1))
    with open(session.path / "trials.jsonl", "a") as f:
        f.write('{"trial": 2, "ste')  # the power went out mid-line
    assert [r["trial"] for r in session.read_trials()] == [1]
    session.reconcile_trials([row(1)])
    assert (session.path / "trials.jsonl").read_text() == json.dumps(row(1)) + "\n"


def test_previous_checkpoint_is_kept_and_used(tmp_path):
    session = Session.create(tmp_path, INFO, "")
    session.save_checkpoint({"n": 1})
    session.save_checkpoint({"n": 2})
    assert session.load_checkpoint() == {"n": 2}
    session.checkpoint_path.write_bytes(b"junk")
    assert session.load_checkpoint() == {"n": 1}
    session.previous_checkpoint_path.write_bytes(b"junk")
    with pytest.raises(CheckpointError):
        session.load_checkpoint()


def test_discovery_matches_the_run_and_never_reuses_a_directory(tmp_path):
    first = Session.create(tmp_path, INFO, "")
    second = Session.create(tmp_path, INFO, "")
    assert first.path != second.path
    other = Session.create(tmp_path, SessionInfo(**{**INFO.__dict__, "setting": "b"}), "")
    assert Session.find_resumable(tmp_path, INFO).path == second.path
    second.mark("finished")
    assert Session.find_resumable(tmp_path, INFO).path == first.path
    assert Session.next_run_index(tmp_path, INFO) == 1  # all three have run 0: the next one is 1
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "session.json").write_text("{not json")
    assert len(Session.all_in(tmp_path)) == 3  # the unreadable one is skipped (and logged)
    assert other.info.setting == "b"


def test_a_session_written_before_the_variant_switches_reads_back(tmp_path):
    # As the agent wrote them before session.json held the variant's switches; the row layout is unchanged.
    path = tmp_path / "20261201T000000.000000Z-a-run0"
    path.mkdir()
    info = {
        "setting": "a",
        "base_seed": 0,
        "variant": "default",
        "maze": "reference",
        "trials": 200,
        "cap": 5000,
        "run": 0,
        "seed": 0,
    }
    (path / "session.json").write_text(json.dumps({"info": info, "state": "running", "updated": 0.0}))
    (path / "trials.csv").write_text(
        "session,setting,run,trial,steps,capped,env_reward,social_reward,"
        "social_events,manual_events,time\n" + "s,a,0,1,101,False,10.0,0.0,0,0,0.0\n"
    )
    (path / "trials.jsonl").write_text(json.dumps(row(1)) + "\n")
    (session,) = Session.all_in(tmp_path)
    assert session.info.variant_switches == {} and session.info.same_run_as(INFO)
    assert session.verify([row(1)]) == []
    # rows from before the reaction counts read back with zero counts ...
    assert AgentTrial(**session.read_trials()[0]).row() == {**row(1), **{f: 0 for f in REACTION_COUNT_FIELDS}}
    # ... and the session's trials.csv keeps its columns when it goes on (one table per file)
    session.append_trial(AgentTrial(**row(2)).row())
    assert session.verify([row(1), row(2)]) == []
    assert (path / "trials.csv").read_text().splitlines()[0].endswith("manual_events,time")


def test_earl_sessions_says_running_only_for_the_run_an_agent_holds(tmp_path, capsys):
    """On disk `running` means "not ended"; `earl sessions` called a run whose agent had died "running"."""
    from rig.config import build_config
    from rig.owner import acquire, lock_path
    from rig.sessions_cli import main as sessions_main

    cfg = build_config({"rig": {"session_dir": str(tmp_path)}})
    old = Session.create(tmp_path, INFO, "[rig]\n")
    old.append_trial(row(1))
    flags = ["--set", f"rig.session_dir={tmp_path}"]
    assert sessions_main(flags) == 0
    assert capsys.readouterr().out.startswith("interrupted (resumable)")  # no agent holds the rig
    lock = acquire(lock_path(cfg, "agent"), "agent", cfg)  # an agent of this rig runs from now on
    try:
        new = Session.create(tmp_path, dataclasses.replace(INFO, setting="b"), "[rig]\n")
        new.append_trial(row(1))
        assert sessions_main(flags) == 0
        lines = capsys.readouterr().out.splitlines()
        assert lines[0].startswith("interrupted (resumable)") and str(old.path) in lines[0]
        assert lines[1].startswith("running ") and str(new.path) in lines[1]
    finally:
        lock.release()
