"""Well-hashed checkpoints that do not fit the learner: refused before anything is applied, the resume falls
back to the good previous file, `earl sessions check` says so, and a failed write never loses the good file.
The full table (83 agent files, 80 reproduce files) is bench/crafted_checkpoints.py."""

import os
import queue
import signal

import numpy as np
import pytest

from bench.crafted_checkpoints import _DROP, _set, agent_mutations
from processes.agent import AgentService
from rig import checkpoint
from rig.agent.live import live_for_session
from rig.checkpoint_validation import check_session_state
from rig.config import build_config
from rig.experiment.reproduce import CHECKPOINT_KIND as REPRODUCE_KIND
from rig.experiment.reproduce import Reproduction, build_parser, protocol_from_args
from rig.experiment.reproduce import main as reproduce_main
from rig.messages import AgentStep
from rig.session import CHECKPOINT_KIND, Session
from rig.settings import load_settings
from rig.sessions_cli import main as sessions_main
from rig.world.maze import load_maze
from tests.conftest import wait_for
from tests.test_reproduce import reference, rows, settings_file, tiny_args  # noqa: F401 (fixtures)

SETTINGS = "[non-social]\n\n[early]\nmagnitude = 2.0\nwindow = [2, 3]\n"
AGENT = {"cap": 60, "trials": 20, "setting": "early", "autostart": False, "pace_seconds": 0.0}
# The kinds that crashed the agent (traceback, exit 1) or were refused without trying the previous file.
# (The live agent's LiveRun runs the CPU kernel now: the same kinds of damage on its state.)
ISSUE_KINDS = (
    "fstate of shape 1x3",
    "fstate of shape 5x4",
    "position outside the maze",
    "istate an int",
    "w1 as a list",
    "record missing fields",
    "manual_events = 'lots'",
    "records = 5",
    "w1 NaN",
    "config variant unknown switch",
)


def config(router, tmp_path):
    settings = tmp_path / "settings.toml"
    settings.write_text(SETTINGS)
    return build_config(
        {
            "rig": {"connect": router, "session_dir": str(tmp_path / "sessions")},
            "agent": {**AGENT, "settings_file": str(settings)},
        }
    )


@pytest.fixture
def session_with_two_checkpoints(bus_factory, router, tmp_path):
    """A session three trials in, closed: checkpoint.bin and a good checkpoint.prev.bin."""
    cfg = config(router, tmp_path)
    service = AgentService(cfg, bus_factory("builder"))
    service.begin(service.setting)
    while len(service.records) < 3:
        service.step()
    service.close()
    return cfg, service.session.path


def write_crafted(session_dir, name):
    path, value = {n: (p, v) for n, p, v in agent_mutations()}[name]
    state = checkpoint.load(session_dir / "checkpoint.bin", CHECKPOINT_KIND)
    (session_dir / "checkpoint.bin").write_bytes(checkpoint.encode(CHECKPOINT_KIND, _set(state, path, value)))


@pytest.mark.parametrize("kind", ISSUE_KINDS)
def test_a_checkpoint_that_does_not_fit_falls_back_to_the_good_previous_file(
    kind, session_with_two_checkpoints, bus_factory, caplog
):
    cfg, session_dir = session_with_two_checkpoints
    prev = (session_dir / "checkpoint.prev.bin").read_bytes()
    prev_trial = len(checkpoint.load(session_dir / "checkpoint.prev.bin", CHECKPOINT_KIND)["records"]) + 1
    write_crafted(session_dir, kind)
    crafted = (session_dir / "checkpoint.bin").read_bytes()
    service = AgentService(cfg, bus_factory("builder2"))
    said = service.begin(service.setting)
    assert service.session.path == session_dir and service.live.trial == prev_trial, said
    assert "does not fit this learner" in caplog.text and "checkpoint.prev.bin" in caplog.text
    assert (session_dir / "checkpoint.prev.bin").read_bytes() == prev  # the good file is where it was
    assert (session_dir / "checkpoint.refused.bin").read_bytes() == crafted  # kept aside for a person
    done = len(service.records)
    while len(service.records) < done + 1:  # the resumed learner runs
        service.step()
    service.close()
    for name in ("checkpoint.bin", "checkpoint.prev.bin"):  # the crafted file never becomes a checkpoint
        assert (session_dir / name).read_bytes() != crafted


def test_check_and_repair_say_what_a_resume_will_do(session_with_two_checkpoints, capsys):
    cfg, session_dir = session_with_two_checkpoints
    flags = ["--set", f"agent.settings_file={cfg.agent.settings_file}"]  # cap and trials: the session's own
    assert sessions_main(["check", str(session_dir), *flags]) == 0
    write_crafted(session_dir, "fstate of shape 1x3")
    capsys.readouterr()
    assert sessions_main(["check", str(session_dir), *flags]) == 1
    out = capsys.readouterr().out
    assert "would fall back to checkpoint.prev.bin" in out and "fstate" in out
    assert sessions_main(["repair", str(session_dir), *flags]) == 0
    assert "repaired" in capsys.readouterr().out
    assert sessions_main(["check", str(session_dir), *flags]) == 0  # repair leaves what check accepts
    # both files unusable: check says the resume refuses the session, repair does not claim to fix it
    for name in ("checkpoint.bin", "checkpoint.prev.bin"):
        state = checkpoint.load(session_dir / name, CHECKPOINT_KIND)
        (session_dir / name).write_bytes(checkpoint.encode(CHECKPOINT_KIND, _set(state, "records", 5)))
    capsys.readouterr()
    assert sessions_main(["check", str(session_dir), *flags]) == 1
    assert "a resume would refuse this session" in capsys.readouterr().out
    assert sessions_main(["repair", str(session_dir), *flags]) == 1
    assert "not repaired" in capsys.readouterr().out


def test_the_check_refuses_without_touching_the_learner(session_with_two_checkpoints, bus_factory):
    cfg, session_dir = session_with_two_checkpoints
    state = checkpoint.load(session_dir / "checkpoint.bin", CHECKPOINT_KIND)
    service = AgentService(cfg, bus_factory("builder2"))
    make = lambda: service._learner(service.setting, Session.all_in(session_dir.parent)[0].info)  # noqa: E731
    check_session_state(state, make)  # the real state fits
    live = make()
    before = live.runner.w1.copy()
    with pytest.raises(checkpoint.CheckpointError, match="w1"):
        check_session_state(_set(state, "live/kernel/w1", lambda t: t.astype(np.float32)), lambda: live)
    assert np.array_equal(live.runner.w1, before)
    with pytest.raises(checkpoint.CheckpointError, match="records"):
        check_session_state(_set(state, "records", _DROP), make)


def test_a_failed_write_keeps_the_last_good_checkpoint_and_its_previous(tmp_path):
    path = tmp_path / "checkpoint.bin"
    checkpoint.save(path, "k", {"n": 1})
    checkpoint.save(path, "k", {"n": 2})
    blocker = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    blocker.mkdir()  # the new file cannot be written (as on a full disk)
    with pytest.raises(OSError):
        checkpoint.save(path, "k", {"n": 3})
    assert checkpoint.load(path, "k") == {"n": 2}
    assert checkpoint.load(checkpoint.previous_path(path), "k") == {"n": 1}
    blocker.rmdir()
    checkpoint.save(path, "k", {"n": 3})
    assert checkpoint.load(path, "k") == {"n": 3} and checkpoint.load(checkpoint.previous_path(path), "k") == {"n": 2}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.bin", "checkpoint.prev.bin"]


def test_the_agent_process_resumes_from_the_previous_file_and_stays_up(
    session_with_two_checkpoints, router, spawn, bus_factory
):
    """Before: a position of shape 1x3 (the torch state then) passed the load, crashed the first step (exit 1), and close() made
    the crafted state the previous file."""
    cfg, session_dir = session_with_two_checkpoints
    prev_trial = len(checkpoint.load(session_dir / "checkpoint.prev.bin", CHECKPOINT_KIND)["records"]) + 1
    write_crafted(session_dir, "fstate of shape 1x3")
    crafted = (session_dir / "checkpoint.bin").read_bytes()
    steps: queue.Queue = queue.Queue()
    watcher = bus_factory("test", log_to_bus=False)
    watcher.subscribe("agent/step", steps.put)
    flags = [
        f"rig.connect={router}",
        f"rig.session_dir={session_dir.parent}",
        "agent.cap=60",
        "agent.trials=20",
        f"agent.settings_file={cfg.agent.settings_file}",
        "agent.setting=early",
        "agent.pace_seconds=0",
    ]
    agent = spawn.start("agent", ["-m", "processes.agent", *[a for f in flags for a in ("--set", f)]])
    seen: list[AgentStep] = []

    def resumed_and_finished_a_trial() -> bool:
        assert agent.poll() is None, agent.log_path.read_text()
        while not steps.empty():
            seen.append(steps.get())
        return any(s.trial > prev_trial for s in seen)

    wait_for(resumed_and_finished_a_trial, 60, "the resumed agent to finish a trial")
    assert min(s.trial for s in seen) == prev_trial and {s.session for s in seen} == {session_dir.name}
    agent.send_signal(signal.SIGTERM)
    assert agent.wait(timeout=60) == 0
    log = agent.log_path.read_text()
    assert "Traceback" not in log and "does not fit this learner" in log
    info = Session.all_in(session_dir.parent)[0].info
    maze, setting = load_maze(cfg.agent.maze), load_settings(cfg.agent.settings_file)["early"]

    def learner():
        return live_for_session(cfg, info, maze, setting)

    for name in ("checkpoint.bin", "checkpoint.prev.bin"):  # both good ones; the crafted one is set aside
        data = (session_dir / name).read_bytes()
        assert data != crafted
        check_session_state(checkpoint.decode(data, CHECKPOINT_KIND), learner)


@pytest.mark.parametrize(
    "path, value",
    [
        ("csv_bytes", -1),
        ("csv_bytes", "x"),
        ("runner", 5),
        ("sessions", [1]),
        ("runner/trials_done", [1]),
        ("compute_seconds", "x"),
        ("runner/w1", lambda t: t.astype(np.float32)),
    ],
)
def test_reproduce_falls_back_from_a_checkpoint_that_does_not_fit(
    path,
    value,
    tmp_path,
    settings_file,  # noqa: F811 (a fixture imported above)
    reference,  # noqa: F811
    capsys,
):
    """Before: a traceback (exit 1) for each, and csv_bytes = -1 silently dropped rows."""
    out = tmp_path / "out"
    protocol, maze, settings = protocol_from_args(build_parser().parse_args(tiny_args(out, settings_file)))

    def interrupt(rows_written: int) -> None:
        if rows_written >= 12:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        Reproduction(out, protocol, maze, settings, checkpoint_seconds=0.0001, progress=False, on_rows=interrupt).run()
    state = checkpoint.load(out / "checkpoint.pt", REPRODUCE_KIND)
    (out / "checkpoint.pt").write_bytes(checkpoint.encode(REPRODUCE_KIND, _set(state, path, value)))
    assert reproduce_main(tiny_args(out, settings_file)) == 0
    assert sorted(rows(out)) == sorted(rows(reference))  # nothing dropped, nothing twice
