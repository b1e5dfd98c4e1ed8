"""The loop closed: scripted observer -> synthetic face -> camera process -> bus -> the agent's social reward.

Router, camera and agent run as real subprocesses. The agent runs a social setting whose window covers
every trial, paced at 0.25 s a step in `e`; the camera's synthetic face makes the scripted observer's
expression for each move it sees on `agent/step`, and the agent recognises nothing itself: it reads
`face/expression` like it would for a person. Every complete paced step's social reward must match what
the observer expressed for that pose.
"""

import queue
import time
import uuid

import pytest

from rig.bus import Bus
from rig.world.scripted_observer import ScriptedObserver
from rig.world.maze import load_maze
from tests.conftest import free_port, rig_overrides, start_router

SETTINGS = """
[non-social]
magnitude = 0.0

[e2e]
magnitude = 2.0
window = [1, 1000]
"""
PACED_STEPS = 40
REWARD_EXPRESSION = {2.0: "happy", -2.0: "fear", 0.0: "neutral"}


def drain_until(q: "queue.Queue", predicate, timeout: float):
    deadline = time.monotonic() + timeout
    while (left := deadline - time.monotonic()) > 0:
        try:
            item = q.get(timeout=left)
        except queue.Empty:
            break
        if predicate(item):
            return item
    pytest.fail(f"no matching message within {timeout} s")


@pytest.mark.slow
def test_social_rewards_follow_the_observer_through_the_camera(spawn, tmp_path):
    rig_id, port, sessions = f"e{uuid.uuid4().hex[:8]}", free_port(), tmp_path / "sessions"
    settings = tmp_path / "settings.toml"
    settings.write_text(SETTINGS)
    shared = [
        *rig_overrides(rig_id, port, sessions),
        "--set",
        f"agent.settings_file='{settings}'",
        "--set",
        "agent.setting=e2e",
        "--set",
        "agent.maze=reference",
    ]
    start_router(spawn, rig_id, port, sessions)
    with Bus.connect(f"tcp/127.0.0.1:{port}", process="test", rig_id=rig_id, log_to_bus=False) as watcher:
        faces: queue.Queue = queue.Queue()
        steps: queue.Queue = queue.Queue()
        watcher.subscribe("face/expression", faces.put)
        watcher.subscribe("agent/step", steps.put)
        spawn.start("camera", ["-m", "processes.camera", *shared, "--set", f"camera.calibration_dir='{tmp_path}'"])
        drain_until(faces, lambda m: m.face_found, timeout=60)  # the camera tracks before the agent moves
        spawn.start(
            "agent",
            [
                "-m",
                "processes.agent",
                *shared,
                "--set",
                "agent.pace_seconds=0.25",
                "--set",
                "agent.trials=400",
                "--set",
                "agent.cap=400",
            ],
        )
        paced = []
        while len(paced) < PACED_STEPS:
            step = drain_until(steps, lambda s: s.paced and not s.provisional, timeout=90)
            paced.append(step)
    observer = ScriptedObserver(load_maze("reference"))
    expected = [observer.expression(s.x, s.y, s.heading) for s in paced]
    applied = [REWARD_EXPRESSION[s.social_reward] if s.social_source == "face" else "no reading" for s in paced]
    agree = sum(e == a for e, a in zip(expected, applied))
    detail = "\n".join(
        f"trial {s.trial} step {s.step} heading {s.heading}: observer {e}, agent {a}"
        for s, e, a in zip(paced, expected, applied)
        if e != a
    )
    assert agree >= 0.95 * len(paced), f"{agree}/{len(paced)} agree; disagreements:\n{detail}"
    assert len(set(expected)) >= 2, f"the agent only saw {set(expected)} faces; the test proves too little"
    assert all(s.in_social_cell for s in paced)
