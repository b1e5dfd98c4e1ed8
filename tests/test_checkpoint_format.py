"""The one checkpoint format: holds no code, is shared by every writer, and reads the old formats safely."""

import hashlib
import importlib.util
import io
import os

import numpy as np
import pytest
import torch

from rig import checkpoint
from rig.agent.live import LiveRun
from rig.agent.live_torch import TorchLiveRun
from rig.agent.runner import BatchRunner, RunSpec
from rig.checkpoint import CheckpointError
from rig.settings import get_setting
from rig.session import Session, SessionInfo
from rig.world.maze import load_maze

MAZE = load_maze("reference")
INFO = SessionInfo(setting="non-social", base_seed=0, variant="default", maze="reference", trials=3, cap=50)


class RunsCode:
    """Unpickling this calls os.system: what a crafted checkpoint would carry."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return os.system, (f"echo ran > '{self.marker}'",)


def old_session_file(state) -> bytes:
    """A checkpoint.bin as rig/session.py wrote it before: a header line with a SHA-256 over a torch pickle."""
    buffer = io.BytesIO()
    torch.save(state, buffer)
    payload = buffer.getvalue()
    return b"earl-checkpoint/1 " + hashlib.sha256(payload).hexdigest().encode() + b"\n" + payload


def old_zip_file(kind, state) -> bytes:
    """A checkpoint as the batch runners and `earl reproduce` wrote it before: a bare torch zip."""
    buffer = io.BytesIO()
    torch.save({"format": "earl-checkpoint/1", "kind": kind, "state": state}, buffer)
    return buffer.getvalue()


def test_a_crafted_checkpoint_that_would_run_code_is_refused_and_runs_nothing(tmp_path):
    marker = tmp_path / "payload-ran"
    session = Session.create(tmp_path / "sessions", INFO, "")
    # a valid header and checksum around a pickle that calls os.system, the resume path of the live agent
    session.checkpoint_path.write_bytes(old_session_file({"records": [], "live": RunsCode(marker)}))
    with pytest.raises(CheckpointError, match="cannot be loaded safely"):
        session.load_checkpoint()
    # the same payload in the old torch-zip container, through the batch runner's and LiveRun's loaders
    crafted = tmp_path / "crafted.pt"
    crafted.write_bytes(old_zip_file("LiveRun", {"engine": RunsCode(marker)}))
    with pytest.raises(CheckpointError, match="cannot be loaded safely"):
        LiveRun.load(crafted, MAZE)
    assert not marker.exists()
    # the control: unpickling the same object the unsafe way does run it, so the test can see a run
    torch.load(io.BytesIO(old_session_file(RunsCode(marker)).partition(b"\n")[2]), weights_only=False)
    assert marker.exists()


def test_every_writer_writes_the_one_format(tmp_path):
    live = LiveRun(MAZE, get_setting("non-social"), trials=3, cap=50)
    live.save(tmp_path / "live.pt")
    runner = BatchRunner(MAZE, [RunSpec(get_setting("non-social"), 0, seed=1)], slots=1, trials=2, cap=50)
    runner.save(tmp_path / "runner.pt")
    session = Session.create(tmp_path / "sessions", INFO, "")
    session.save_checkpoint({"live": live.state_dict(), "records": []})
    for path in (tmp_path / "live.pt", tmp_path / "runner.pt", session.checkpoint_path):
        assert path.read_bytes().startswith(b"earl-checkpoint/2 ")
        assert b"\x80\x02" not in path.read_bytes()[:64]  # no pickle stream anywhere near the start
    # one module, one error type
    assert importlib.util.find_spec("rig.agent.checkpoint") is None
    import rig.session

    assert rig.session.CheckpointError is CheckpointError


def test_state_round_trips_exactly_and_the_previous_file_is_kept(tmp_path):
    state = {
        "w": torch.arange(6.0).reshape(2, 3)[:, 1:],
        "counts": np.arange(4, dtype=np.int64),
        "shape": (3, 4),
        "nested": [{"a": None, "b": True, "c": 1.5}],
        "seed": 2**70,
        "name": "x",
    }
    path = tmp_path / "state.ckpt"
    checkpoint.save(path, "test", state)
    checkpoint.save(path, "test", {**state, "name": "y"})
    back = checkpoint.load(path, "test")
    assert torch.equal(back["w"], state["w"]) and np.array_equal(back["counts"], state["counts"])
    assert back["shape"] == (3, 4) and back["nested"] == state["nested"] and back["seed"] == 2**70
    assert back["name"] == "y"
    assert checkpoint.load(checkpoint.previous_path(path), "test")["name"] == "x"
    path.write_bytes(path.read_bytes()[:-3])  # torn: the previous one is used, and the reason is given
    state_back, skipped = checkpoint.load_latest(path, "test")
    assert state_back["name"] == "x" and "checksum" in skipped
    with pytest.raises(CheckpointError, match="'other'"):
        checkpoint.load(checkpoint.previous_path(path), "other")
    body = b"\x08" + b"\x00" * 7 + b'{"a": 1}'  # a right hash around something that is not safetensors
    with pytest.raises(CheckpointError, match="corrupt"):
        checkpoint.decode(checkpoint.MAGIC + b" " + hashlib.sha256(body).hexdigest().encode() + b"\n" + body, "test")
    with pytest.raises(CheckpointError, match="cannot be checkpointed"):
        checkpoint.save(tmp_path / "bad.ckpt", "test", {"f": open})
    assert not (tmp_path / "bad.ckpt").exists()


def test_old_checkpoints_of_todays_formats_still_load(tmp_path):
    # those files were written by the torch engine's live run; LiveRun resumes them on that engine
    live = TorchLiveRun(MAZE, get_setting("non-social"), trials=3, cap=50)
    for _ in range(40):
        live.act()
        live.learn()
    session = Session.create(tmp_path / "sessions", INFO, "")
    session.checkpoint_path.write_bytes(
        old_session_file(
            {"format": "earl.agent.checkpoint/1", "live": live.state_dict(), "records": [], "manual_events": 2}
        )
    )
    state = session.load_checkpoint()
    assert state["manual_events"] == 2 and "format" not in state
    again = LiveRun(MAZE, get_setting("non-social"), trials=3, cap=50)
    again.load_state_dict(state["live"])
    assert again.pose == live.pose and again.step == live.step
    old = tmp_path / "old-live.pt"
    old.write_bytes(old_zip_file("LiveRun", live.state_dict()))
    assert LiveRun.load(old, MAZE).pose == live.pose
