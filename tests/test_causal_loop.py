"""The causal live loop: a reading judges a paced move only if its frame shows the world after the move.

The rule (`rig.agent.reactions.judge`) as a table; `FaceReadings` waits for the right reading instead of
sleeping; and on the real bus, a camera whose frames are all older than the moves never gives the learner
a reward, each such step and each step without any fresh reading is an explicit outcome, and the trial's
row counts them.
"""

import csv
import logging
import threading
import time

import pytest

from processes.agent import AgentService
from rig.agent.reactions import FaceReadings, Received, judge, judge_frame, totals, unusable_share
from rig.messages import PACED_OUTCOMES, REACTION_COUNT_FIELDS, TRIAL_ROW_FIELDS, AgentTrial, TrialRecord
from tests.conftest import wait_for
from tests.test_agent_process import face, make_cfg

MOVE = 1000.0  # a move published at t = 1000 s


def received(expression="happy", capture=MOVE + 0.1, found=True, arrival=None):
    reading = face(expression, found=found)
    reading.capture_time = capture
    return Received(reading, capture + 0.02 if arrival is None else arrival)


@pytest.mark.parametrize(
    "got, heard, read, lag, outcome, human",
    [
        (None, False, MOVE + 1.0, 0.0, "no_reading", 0.0),
        (received(capture=MOVE - 0.01), True, MOVE + 1.0, 0.0, "before_move", 0.0),  # pixels from before the move
        (received(capture=MOVE - 0.01), False, MOVE + 1.0, 0.0, "no_fresh_reading", 0.0),  # camera went quiet
        (received(capture=MOVE + 0.1), True, MOVE + 1.0, 0.2, "before_move", 0.0),  # sooner than a person reacts
        (received(capture=MOVE + 0.3), True, MOVE + 0.6, 0.2, "face", 1.0),
        (received("fear", capture=MOVE + 0.1), True, MOVE + 0.5, 0.0, "face", -1.0),
        (received("neutral", capture=MOVE + 0.1), True, MOVE + 0.5, 0.0, "face", 0.0),
        (received(capture=MOVE + 0.1, found=False), True, MOVE + 0.5, 0.0, "no_face", 0.0),
        (received(capture=MOVE + 0.1), True, MOVE + 1.0, 0.0, "stale", 0.0),  # after the move, but 0.9 s old
        (received(capture=MOVE + 0.1), False, MOVE + 0.5, 0.0, "face", 1.0),  # arrived before the wait began
    ],
)
def test_the_rule_uses_only_a_reading_captured_after_the_move(got, heard, read, lag, outcome, human):
    r = judge(got, move_time=MOVE, read_time=read, min_lag=lag, stale_s=0.5, heard_since_move=heard)
    assert (r.outcome, r.human, r.source) == (outcome, human, "face" if outcome == "face" else "none")
    if got is not None:
        assert r.face is got.reading and r.face_age_s == pytest.approx(read - got.reading.capture_time)
        assert r.face_latency_s == pytest.approx(got.arrival - got.reading.capture_time)


def test_frame_per_move_uses_the_moves_own_frame_or_says_none_came():
    assert judge_frame(None, read_time=MOVE).outcome == "no_fresh_reading"
    assert judge_frame(received(found=False), read_time=MOVE).outcome == "no_face"
    r = judge_frame(received("fear", capture=MOVE - 50), read_time=MOVE)  # no staleness: it is that frame
    assert (r.outcome, r.human) == ("face", -1.0)


def test_readings_wait_for_a_fresh_one_and_time_out_without_one():
    readings = FaceReadings()
    old = face("happy", age=5.0)
    readings.put(old)
    since = time.time()
    assert readings.wait(lambda r: r.capture_time >= since, timeout=0.05) is None
    assert readings.latest.reading is old and readings.arrivals == 1

    def later() -> None:
        readings.put(face("fear"))

    timer = threading.Timer(0.2, later)
    timer.start()
    got = readings.wait(lambda r: r.capture_time >= since, timeout=60)
    timer.join()
    assert got is not None and got.reading.dominant == "fear" and readings.arrivals == 2


def test_readings_by_move_and_stop():
    readings = FaceReadings()
    tagged = face("happy")
    tagged.move = ("s", 3, 7)
    readings.put(face("fear"))
    readings.put(tagged)
    assert readings.wait_for_move(("s", 3, 7), timeout=0.01).reading is tagged
    stop = threading.Event()
    stop.set()
    started = time.monotonic()
    assert readings.wait_for_move(("s", 3, 8), timeout=60, stop=stop) is None
    assert time.monotonic() - started < 30  # the stop event ends the wait, not the timeout


def test_counts_and_share():
    counts = {o: 0 for o in PACED_OUTCOMES} | {"face": 7, "manual": 1, "stale": 2}
    assert unusable_share(counts) == (2, 10)
    row = AgentTrial.of(
        TrialRecord(
            setting="a", run=0, trial=1, steps=5, capped=False, env_reward=10.0, social_reward=0.0, social_events=0
        ),
        session="s",
        reactions=counts,
    ).row()
    assert all(field in TRIAL_ROW_FIELDS for field in REACTION_COUNT_FIELDS)
    assert totals([row, row, {"trial": 3}]) == {o: 2 * n for o, n in counts.items()}


class LaggyCamera:
    """A camera on the real bus whose every frame was captured `lag` seconds before it is published
    (a camera path slower than the moves); `quiet()` stops it altogether."""

    def __init__(self, bus, lag: float) -> None:
        self.bus, self.lag = bus, lag
        self.silent = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(0.02):
            if not self.silent.is_set():
                self.bus.publish("face/expression", face("happy", age=self.lag))

    def close(self) -> None:
        self._stop.set()
        self._thread.join()


def run_trial(service: AgentService) -> dict:
    """Step until the current trial ends; its row."""
    done = len(service.records)
    for _ in range(100000):
        service.step()
        if len(service.records) > done:
            return service.records[-1]
    pytest.fail("the trial did not end")


def test_a_reading_from_before_the_move_is_never_applied_and_every_miss_is_counted(
    bus_factory, router, tmp_path, caplog
):
    cfg = make_cfg(
        router, tmp_path, setting="early", pace_seconds=0.01, reading_grace_seconds=0.05, expression_stale_seconds=30.0
    )
    service = AgentService(cfg, bus_factory("agent"))
    watcher = bus_factory("watcher", log_to_bus=False)
    reactions: list = []
    trials: list = []
    watcher.subscribe("agent/reaction", reactions.append)
    watcher.subscribe("agent/trial", trials.append)
    service.begin(service.setting)
    camera = LaggyCamera(bus_factory("camera"), lag=2.0)  # happy, but every frame 2 s older than it arrives
    try:
        wait_for(lambda: service.faces.latest is not None, 30, "the laggy camera's readings to reach the agent")
        with caplog.at_level(logging.WARNING, logger="earl.agent"):
            row = run_trial(service)
            while row["n_before_move"] == 0:  # a trial that never entered `e` says nothing
                row = run_trial(service)
        assert row["n_before_move"] > 0 and row["n_face"] == 0 and row["social_events"] == 0
        assert row["social_reward"] == 0.0  # happy on every frame, yet never applied
        assert "paced steps had no usable face reading" in caplog.text

        camera.silent.set()  # then no reading at all
        row = run_trial(service)
        while row["n_no_fresh_reading"] == 0:
            row = run_trial(service)
        assert row["n_face"] == 0 and row["social_reward"] == 0.0
        paced = sum(row[f] for f in REACTION_COUNT_FIELDS)
        assert paced == row["n_no_fresh_reading"] + row["n_before_move"]  # the first steps may still hear one
    finally:
        camera.close()

    # the reactions on the bus say the same, step by step, and the trial rows on disk and on the bus hold
    # the counts
    last = service.records[-1]

    def paced_of_last() -> list:
        return [r for r in list(reactions) if r.paced and r.trial == last["trial"]]

    wait_for(
        lambda: len(paced_of_last()) == sum(last[f] for f in REACTION_COUNT_FIELDS),
        30,
        "every paced reaction of the last trial",
    )
    assert all(r.human == 0.0 and r.social_reward == 0.0 and r.move_time > 0 for r in reactions if r.paced)
    assert [r.outcome for r in paced_of_last()].count("no_fresh_reading") == last["n_no_fresh_reading"]
    with open(service.session.path / "trials.csv") as f:
        on_disk = list(csv.DictReader(f))
    assert int(on_disk[-1]["n_no_fresh_reading"]) == last["n_no_fresh_reading"] > 0
    wait_for(lambda: any(t.trial == last["trial"] for t in list(trials)), 30, "the last agent/trial")
    assert next(t for t in trials if t.trial == last["trial"]).n_no_fresh_reading == last["n_no_fresh_reading"]
    service.close()


def test_earl_check_warns_below_the_shortest_attributable_pace():
    from rig.agent.reactions import SHORTEST_ATTRIBUTABLE_PACE_S
    from rig.check import check_warnings
    from rig.config import build_config

    fast = build_config({"agent": {"pace_seconds": SHORTEST_ATTRIBUTABLE_PACE_S / 2}})
    (warning,) = check_warnings(fast)
    assert "agent.pace_seconds" in warning and str(SHORTEST_ATTRIBUTABLE_PACE_S) in warning
    assert check_warnings(build_config({"agent": {"pace_seconds": SHORTEST_ATTRIBUTABLE_PACE_S}})) == []
    # frame per move has no wall-clock pace to be too short
    assert check_warnings(build_config({"agent": {"pace_seconds": 0.0, "pacing": "frame_per_move"}})) == []


def test_the_dashboard_counts_the_current_trials_paced_outcomes():
    from rig.dashboard.panels import render_reactions_line
    from rig.dashboard.state import LiveState
    from rig.messages import AgentReaction

    def reaction(trial, outcome, paced=True):
        return AgentReaction(
            session="s", run=0, trial=trial, step=1, paced=paced, outcome=outcome, human=0.0, social_reward=0.0
        )

    state = LiveState()
    assert "none yet" in render_reactions_line(state.snapshot().reactions).plain
    for outcome in ("face", "face", "stale", "no_fresh_reading"):
        state.on_reaction(reaction(7, outcome))
    state.on_reaction(reaction(7, "outside_window", paced=False))  # not a paced step: not counted
    line = render_reactions_line(state.snapshot().reactions).plain
    assert line.startswith("trial 7 paced: ") and "face 2" in line and "stale 1" in line and "no fresh 1" in line
    state.on_reaction(reaction(8, "before_move"))  # a new trial starts the counts afresh
    state.on_reaction(reaction(7, "face"))  # a late one of the trial before changes nothing
    assert state.snapshot().reactions == (("s", 0, 8), {"before_move": 1})


def test_the_observer_face_shows_the_virtual_participants_reaction_to_each_paced_move_once():
    from rig.messages import HUMAN_VALUE, AgentStep
    from rig.participants import VirtualParticipant, load_population
    from rig.recognition.observer_face import ObserverFace, Participants
    from rig.recognition.sources import SyntheticFaceSource
    from rig.world.maze import load_maze

    maze = load_maze("reference")
    population = load_population("typical")
    face = ObserverFace(SyntheticFaceSource(), maze, Participants(population, seed=4, pace_seconds=1.0))
    twin = VirtualParticipant(population.participant(2, 4), pace_seconds=1.0)  # run 2, seed 4

    def step(n, heading, provisional):
        return AgentStep(
            session="s",
            setting="a",
            run=2,
            trial=21,
            step=n,
            x=70.0,
            y=70.0,
            heading=heading,
            cell=(3, 3),
            action=0,
            env_reward=0.0,
            social_reward=0.0,
            value=0.0,
            next_value=0.0,
            td_error=0.0,
            preferences=[0.0] * 5,
            in_social_cell=True,
            paced=True,
            provisional=provisional,
        )

    shown = []
    for n in range(60):
        move = step(n, n % 16, provisional=True)
        judgement = HUMAN_VALUE[face.expression_for(move)]
        face.on_step(move)
        face.on_step(step(n, n % 16, provisional=False))  # the complete step: the same move, no new reaction
        expression, intensity = twin.react(judgement)
        want = {"neutral": 1.0} if expression == "neutral" else {expression: intensity, "neutral": 1.0 - intensity}
        assert face.blend == pytest.approx(want)
        shown.append(expression)
    assert len(set(shown)) >= 2  # the participant did react to something


def test_checkpoint_rows_from_before_the_counts_fit_and_bad_counts_are_refused():
    from rig.checkpoint import CheckpointError
    from rig.checkpoint_validation import check_records

    old = {
        "session": "s",
        "setting": "a",
        "run": 0,
        "trial": 1,
        "steps": 10,
        "capped": False,
        "env_reward": 10.0,
        "social_reward": 0.0,
        "social_events": 0,
        "manual_events": 0,
        "time": 0.0,
    }
    check_records([old])  # a session from before the reaction counts resumes
    check_records([{**old, "n_face": 3, "n_stale": 1}])
    with pytest.raises(CheckpointError):
        check_records([{**old, "n_face": "lots"}])
    with pytest.raises(CheckpointError):
        check_records([{**old, "n_face": -1}])


@pytest.mark.parametrize("look, tracker", [("stickers", "stickers"), ("photo", "landmarks")])
def test_frame_per_move_renders_one_tagged_frame_for_each_paced_move(bus_factory, router, tmp_path, look, tracker):
    """The camera in frame-per-move mode, on the real bus: a paced move's provisional step brings one frame,
    rendered for it (the sticker face or the landmark photo face), recognised and published tagged with the
    move; a step that is not a paced move brings none."""
    from processes.camera import CameraService
    from rig.config import build_config
    from rig.messages import AgentStep

    cfg = build_config(
        {
            "rig": {"connect": router, "session_dir": str(tmp_path / "sessions")},
            "agent": {"pacing": "frame_per_move"},
            "camera": {"synthetic_look": look, "tracker": tracker, "calibration_dir": str(tmp_path / "calibration")},
        }
    )
    camera = CameraService(cfg, bus_factory("camera"))
    camera.start()
    stop = threading.Event()
    loop = threading.Thread(target=camera.run, args=(stop,), daemon=True)
    loop.start()
    agent, watcher = bus_factory("agent"), bus_factory("watcher", log_to_bus=False)
    readings: list = []
    watcher.subscribe("face/expression", readings.append)

    def move(n, paced=True, provisional=True):
        return AgentStep(
            session="s",
            setting="a",
            run=0,
            trial=21,
            step=n,
            x=70.0,
            y=70.0,
            heading=11,
            cell=(3, 3),
            action=0,
            env_reward=0.0,
            social_reward=0.0,
            value=0.0,
            next_value=0.0,
            td_error=0.0,
            preferences=[0.0] * 5,
            in_social_cell=True,
            paced=paced,
            provisional=provisional,
        )

    try:
        wait_for(lambda: readings, 120, "the camera's idle frames")  # it runs, and the subscriptions are routed
        for n in (1, 2, 3):
            agent.publish("agent/step", move(n, paced=False))  # not a paced move: no frame for it
            agent.publish_reliably("agent/step", move(n))
            wait_for(lambda: any(r.move == ("s", 21, n) for r in list(readings)), 120, f"the frame of move {n}")
        tagged = [r for r in readings if r.move is not None]
        assert [tuple(r.move) for r in tagged] == [("s", 21, n) for n in (1, 2, 3)]  # exactly one each, in order
        assert all(r.face_found for r in tagged)
    finally:
        stop.set()
        loop.join(30)
        camera.stop()
