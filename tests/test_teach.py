"""The teaching loop (docs/teaching.md): the rendered head, the parent, and the whole loop with real processes.

The parents here are real finished runs (a LiveRun of one short trial), saved in the rig's checkpoint format.
For the loop tests the parent's value net is given a large negative output bias (every state very bad), so
that what it means (fear) is known in advance and the test can check that exactly that reaches the child.
"""

import subprocess
import sys
import uuid

import numpy as np
import pytest

from rig import checkpoint
from rig.checkpoint import CheckpointError
from rig.head.pad import EMOTIONS, pad_to_pose
from rig.recognition.head_render import head_markers, render_head
from rig.recognition.tracking import StickerTracker
from rig.teach.parent import judgement, load_parent
from rig.emotion.tdrl import calibration_pads
from rig.teach.valence import meant
from rig.world.maze import load_maze, parse_maze
from tests.conftest import free_port, rig_overrides, wait_for

OTHER_MAZE = """\
##########
###.....##
###.###.##
###e...b##
###.######
###.######
#F....####
##########
"""


def make_parent(path, maze, value_bias: float | None = None, trials: int = 1) -> None:
    """A finished LiveRun (trials of at most 40 steps) saved at `path`; `value_bias` replaces V's output bias."""
    from rig.agent.live import LiveRun
    from rig.settings import Setting

    run = LiveRun(maze, Setting(name="non-social", magnitude=0.0), trials=trials, cap=40, seed=3)
    while not run.finished:
        run.act()
        run.learn()
    state = run.state_dict()
    if value_bias is not None:
        nets = state["kernel" if "kernel" in state else "engine"]  # the CPU kernel's state, or the torch engine's
        nets["b2"][0, 0] = value_bias  # net 0 is V
        nets["w2"][0, 0] = 0.0
    checkpoint.save(path, "LiveRun", state)


# --- the head renderer -------------------------------------------------------------------------------


def test_the_tracker_finds_every_marker_of_the_rendered_head_in_every_literature_emotion():
    tracker = StickerTracker()
    for name, pad in [("neutral", (0.0, 0.0, 0.0)), *EMOTIONS.items()]:
        pose = pad_to_pose(*pad)
        image, truth = render_head(pose.joints, pose.rgb, rng=np.random.default_rng(0))
        found = tracker.track(image)
        assert found.complete, name
        assert np.abs(found.image_points - truth).max() < 1.0, name


def test_the_markers_follow_the_joints():
    neutral = head_markers({})
    smile = head_markers({"lips": 1.0})
    assert smile[5, 1] < neutral[5, 1] and smile[6, 1] < neutral[6, 1]  # mouth corners up
    lids = head_markers({"left_eyelid": 1.0})
    assert lids[1, 1] < neutral[1, 1] and lids[4, 1] == neutral[4, 1]  # only the left outer end rises


# --- the parent ---------------------------------------------------------------------------------------


def test_the_parents_td_error_is_the_learners_topped_one():
    assert judgement(1.0, 2.0, 0.0, False).td_error == pytest.approx(min(0.99 * 2.0, 2.0) - 1.0)
    assert judgement(1.0, 5.0, 10.0, True).next_value == 0.0  # the food ends the trial: nothing to bootstrap
    assert judgement(1.0, 5.0, 10.0, True).td_error == pytest.approx(9.0)


def test_the_parents_values_are_its_value_net_on_the_worlds_percept(tmp_path):
    """The parent (numpy, so the teacher process loads no torch) reads a pose as the batched torch world
    does, and applies the value net as the torch engine did."""
    import torch

    from rig.world.batched_world import BatchedWorld
    from rig.world.maze import CELL_SIZE

    maze = load_maze("reference")
    make_parent(tmp_path / "parent.bin", maze)
    parent = load_parent(tmp_path / "parent.bin", maze)
    rng = np.random.default_rng(5)
    open_cells = np.argwhere(maze.kind != 1)  # (row, column) of every cell that is not wall
    cells = open_cells[rng.integers(len(open_cells), size=300)]
    poses = np.column_stack(
        [
            (cells[:, 1] + rng.random(300)) * CELL_SIZE,
            (cells[:, 0] + rng.random(300)) * CELL_SIZE,
            rng.integers(16, size=300),
        ]
    )
    percepts = BatchedWorld(maze, 1)._percept_at(torch.tensor(poses[:, :2]), torch.tensor(poses[:, 2]).long())
    w1, b1, w2 = (torch.tensor(w) for w in (parent.w1, parent.b1, parent.w2))  # the checkpoint's V net
    s = percepts.double() * parent.scale + parent.shift
    expected = (torch.sigmoid(s @ w1.T + b1) @ w2 + parent.b2).numpy()
    np.testing.assert_allclose(parent.values(poses), expected, rtol=0, atol=1e-12)
    assert np.ptp(expected) > 0.0  # the poses differ in value: the comparison can tell them apart


def test_a_parent_from_another_maze_an_unfinished_or_a_corrupt_one_is_refused(tmp_path):
    reference = load_maze("reference")
    other = tmp_path / "other.bin"
    make_parent(other, parse_maze(OTHER_MAZE, "other"))
    with pytest.raises(CheckpointError, match="trained on another maze"):
        load_parent(other, reference)
    unfinished = tmp_path / "unfinished.bin"
    from rig.agent.live import LiveRun
    from rig.settings import Setting

    LiveRun(reference, Setting(name="non-social", magnitude=0.0), trials=3, cap=40, seed=3).save(unfinished)
    with pytest.raises(CheckpointError, match="unfinished run"):
        load_parent(unfinished, reference)
    good = tmp_path / "good.bin"
    make_parent(good, reference)
    parent = load_parent(good, reference)
    assert np.isfinite(parent.values(np.array([[150.0, 70.0, 8]]))).all()
    corrupt = tmp_path / "corrupt.bin"
    data = bytearray(good.read_bytes())
    data[len(data) // 2] ^= 0xFF
    corrupt.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="checksum mismatch"):
        load_parent(corrupt, reference)


def test_the_teacher_process_refuses_a_foreign_parent_at_start_with_the_reason(tmp_path):
    maze_file = tmp_path / "other.txt"
    maze_file.write_text(OTHER_MAZE)
    other = tmp_path / "other.bin"
    make_parent(other, parse_maze(OTHER_MAZE, "other"))
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "processes.teacher",
            "--set",
            f"teacher.checkpoint='{other}'",
            "--set",
            "agent.maze=reference",
            "--set",
            f"rig.session_dir='{tmp_path}'",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2, out.stderr
    assert "teacher.checkpoint" in out.stderr and "another maze" in out.stderr


def test_the_parent_means_the_calibration_pose_nearest_its_emotion():
    pads = calibration_pads()
    assert {e: meant(p, pads) for e, p in pads.items()} == {"neutral": "neutral", "happy": "happy", "fear": "fear"}


# --- the whole loop, real processes -------------------------------------------------------------------

SETTINGS = """
[non-social]
magnitude = 0.0

[taught]
magnitude = 2.0
window = [1, 1000]
feedback = "policy"
"""


def test_on_the_wire_the_parent_sends_what_it_means_for_each_paced_move(bus_factory, router, tmp_path):
    """The wire arm's teacher on the real bus: every move gets the parent's emotion on emotion/state, and a
    paced move (judged from its provisional step, once) also its meant valence as a reading tagged with the
    move, which the agent consumes as it would a camera's."""
    from processes.teacher import TeacherService
    from rig.config import build_config
    from rig.messages import AgentStep

    parent_path = tmp_path / "parent.bin"
    make_parent(parent_path, load_maze("reference"), value_bias=-40.0)
    cfg = build_config(
        {
            "rig": {"connect": router},
            "agent": {"pacing": "frame_per_move"},
            "teacher": {"checkpoint": str(parent_path), "channel": "wire"},
        }
    )
    teacher = TeacherService(cfg, bus_factory("teacher"), load_parent(parent_path, load_maze("reference")))
    teacher.start()
    agent, watcher = bus_factory("agent"), bus_factory("watcher", log_to_bus=False)
    readings, emotions = [], []
    watcher.subscribe("face/expression", readings.append)
    watcher.subscribe("emotion/state", emotions.append, history=True)

    def step(n, paced, provisional):
        return AgentStep(
            session="s",
            setting="taught",
            run=0,
            trial=2,
            step=n,
            x=70.0,
            y=70.0 + n,
            heading=11,
            cell=(3, 3),
            action=0,
            env_reward=0.0,
            social_reward=0.0,
            value=0.0,
            next_value=0.0,
            td_error=0.0,
            preferences=[0.0] * 5,
            in_social_cell=paced,
            paced=paced,
            provisional=provisional,
        )

    wait_for(lambda: emotions, 60, "the teacher's first emotion/state")  # neutral until a step
    for n in range(1, 6):
        agent.publish_reliably("agent/step", step(n, paced=n % 2 == 0, provisional=n % 2 == 0))
        if n % 2 == 0:
            agent.publish_reliably("agent/step", step(n, paced=True, provisional=False))  # its complete copy
    wait_for(lambda: len(emotions) >= 6 and len(readings) >= 2, 60, "five judged moves and two wire readings")
    assert [(e.trial, e.step) for e in emotions[1:]] == [(2, n) for n in range(1, 6)]  # each move once
    assert [tuple(r.move) for r in readings] == [("s", 2, 2), ("s", 2, 4)]
    assert all(r.source == "wire" and r.dominant == "fear" for r in readings)


@pytest.mark.slow
@pytest.mark.parametrize("channel", ["face"])
def test_the_child_receives_the_parents_valence_in_its_window(spawn, tmp_path, channel):
    """`earl teach` (earl up with the teacher) runs the loop: the child's paced steps get social rewards
    of the sign the parent means, through the head, the camera and the child's recogniser calibrated on
    the head (face), or as a number on the bus (wire)."""
    from rig.bus import Bus

    rig_id, port, sessions = f"t{uuid.uuid4().hex[:8]}", free_port(), tmp_path / "sessions"
    settings = tmp_path / "settings.toml"
    settings.write_text(SETTINGS)
    parent = tmp_path / "parent.bin"
    # V = -40 everywhere: the parent fears for the child (and its TD errors are small joys): it means fear
    make_parent(parent, load_maze("reference"), value_bias=-40.0)
    shared = [
        *rig_overrides(rig_id, port, sessions),
        "--set",
        f"agent.settings_file='{settings}'",
        "--set",
        "agent.setting=taught",
        "--set",
        "agent.trials=400",
        "--set",
        "agent.cap=400",
        "--set",
        f"camera.calibration_dir='{tmp_path / 'calibration'}'",
    ]
    if channel == "face":  # the child calibrates on the head's own neutral, joy and fear poses
        calibrated = subprocess.run(
            [
                sys.executable,
                "-m",
                "rig.cli",
                "calibrate",
                "--user",
                "head",
                "--auto",
                "--set",
                "camera.source=head",
                *shared,
            ],
            capture_output=True,
            text=True,
            timeout=300,
            stdin=subprocess.DEVNULL,
        )
        assert calibrated.returncode == 0, calibrated.stdout + calibrated.stderr
    up = spawn.start(
        "teach",
        [
            "-m",
            "rig.cli",
            "teach",
            str(parent),
            "--headless",
            *(["--wire"] if channel == "wire" else []),
            "--log-dir",
            str(tmp_path / "logs"),
            *shared,
        ],
    )
    rewarded: list = []

    def connect():
        try:
            return Bus.connect(f"tcp/127.0.0.1:{port}", process="test", rig_id=rig_id, log_to_bus=False)
        except Exception:
            return None

    bus = wait_for(connect, 180, "the router of earl teach", interval=0.5)
    try:
        sources: set = set()
        bus.subscribe("agent/step", lambda s: rewarded.append(s) if s.paced and not s.provisional else None)
        bus.subscribe("face/expression", lambda m: sources.add(m.source))
        wait_for(
            lambda: sum(s.social_reward != 0 for s in rewarded) >= 10,
            400,
            lambda: (
                f"10 non-neutral social rewards (paced so far {len(rewarded)}; log {(tmp_path / 'logs').glob('*.log')})"
            ),
        )
        assert up.poll() is None, up.log_path.read_text()
        nonzero = [s.social_reward for s in rewarded if s.social_reward != 0]
        assert all(r == -2.0 for r in nonzero), nonzero
        assert {s.social_source for s in rewarded if s.social_reward != 0} == {"face"}
        assert sources == ({"head"} if channel == "face" else {"wire"})
    finally:
        bus.close()
        up.terminate()
        up.wait(60)


def test_a_child_calibrated_on_the_head_reads_its_neutral_joy_and_fear(tmp_path):
    """The calibration wizard on the head's own poses (what `earl calibrate --user head` captures), then the
    recogniser on new frames of each pose, swaying and noisy as the camera films them."""
    from rig.config import DEFAULTS
    from rig.recognition.from_config import make_recognizer, tracker_settings
    from rig.recognition.prototypes import CalibrationStore
    from rig.teach.offline import calibrate_on_head, head_source

    prototypes = calibrate_on_head(DEFAULTS.camera, CalibrationStore(tmp_path))
    assert (tmp_path / "head.json").exists()
    recognizer = make_recognizer(DEFAULTS.camera, prototypes)
    for expression, pad in calibration_pads().items():
        pose = pad_to_pose(*pad)
        source, tracker = (
            head_source(DEFAULTS.camera, seed=5),
            StickerTracker(tracker_settings(DEFAULTS.camera, prototypes)),
        )
        reads = [
            recognizer.recognise(tracker.track(source.film(pose.joints, pose.rgb, t=0.7 * i).image)).dominant
            for i in range(5)
        ]
        assert reads == [expression] * 5
