"""The dashboard's pure parts: latest-wins state and ordering, reference curve loading, panels, preview."""

import threading

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from rig.config import ConfigError, load_config
from rig.dashboard import panels
from rig.dashboard.curve import round_ticks, tick_label
from rig.dashboard.maze_view import agent_place, arrow, render_maze
from rig.dashboard.preview import decode_jpeg, fit_size, half_blocks
from rig.dashboard.reference import load_reference
from rig.dashboard.state import LiveState
from rig.messages import AgentStatus, AgentStep, AgentTrial, FaceExpression, HeadState
from rig.world.maze import load_maze


def step(trial=1, n=1, run=0, session="s1", time=0.0, x=150.0, y=70.0, heading=8, paced=False):
    return AgentStep(
        session=session,
        setting="a",
        run=run,
        trial=trial,
        step=n,
        x=x,
        y=y,
        heading=heading,
        cell=(int(x // 20), int(y // 20)),
        action=0,
        env_reward=0.0,
        social_reward=0.0,
        value=0.0,
        next_value=0.0,
        td_error=0.0,
        preferences=[0.0] * 5,
        in_social_cell=False,
        paced=paced,
        time=time,
    )


def trial(n, steps, run=0, session="s1", capped=False, time=0.0):
    return AgentTrial(
        session=session,
        setting="a",
        run=run,
        trial=n,
        steps=steps,
        capped=capped,
        env_reward=10.0,
        social_reward=0.0,
        social_events=0,
        time=time,
    )


class Clock:
    def __init__(self, t=100.0):
        self.t = t

    def __call__(self):
        return self.t


# --- ordering -----------------------------------------------------------------------------------------


def test_older_steps_of_the_same_session_are_ignored():
    state = LiveState()
    state.on_step(step(trial=3, n=10))
    state.on_step(step(trial=2, n=900))  # late packet from the previous trial
    state.on_step(step(trial=3, n=9))
    snap = state.snapshot()
    assert (snap.step.value.trial, snap.step.value.step) == (3, 10)
    assert snap.steps_received == 3 and snap.steps_ignored == 2
    state.on_step(step(trial=3, n=11))
    assert state.snapshot().step.value.step == 11


def test_a_new_run_or_restarted_agent_replaces_the_old_one():
    state = LiveState()
    state.on_step(step(run=0, trial=50, n=10, time=10.0))
    state.on_step(step(run=1, trial=1, n=1, time=11.0))
    assert state.snapshot().step.value.run == 1
    # another session (a restarted agent) with counters from the start, but newer in wall-clock time
    state.on_step(step(session="s2", run=0, trial=1, n=1, time=12.0))
    assert state.snapshot().step.value.session == "s2"
    # a straggler from the old session, older in time, is ignored
    state.on_step(step(session="s1", run=1, trial=2, n=5, time=11.5))
    assert state.snapshot().step.value.session == "s2"


def test_older_status_does_not_overwrite_newer():
    state = LiveState()
    state.on_status(AgentStatus(session="s", setting="a", run=0, trial=5, state="running", paced=False, time=2.0))
    state.on_status(AgentStatus(session="s", setting="a", run=0, trial=4, state="paused", paced=False, time=1.0))
    assert state.snapshot().status.value.trial == 5


def test_curve_is_the_current_runs_trials_in_order_whatever_the_arrival_order():
    state = LiveState()
    for n in (3, 1, 2):
        state.on_trial(trial(n, 100 * n, run=1))
    state.on_trial(trial(1, 999, run=0))  # a previous run's trial from the history cache
    state.on_trial(trial(2, 5000, run=1, capped=True))  # a repeated trial replaces the earlier one
    state.on_status(AgentStatus(session="s1", setting="a", run=1, trial=4, state="running", paced=False))
    snap = state.snapshot()
    assert snap.curve == ((1, 100), (2, 5000), (3, 300))
    assert snap.capped == {2}
    assert snap.curve_key == ("s1", 1)


def test_without_status_the_run_with_the_newest_trial_is_shown():
    state = LiveState()
    state.on_trial(trial(1, 10, run=0, time=1.0))
    state.on_trial(trial(1, 20, run=1, time=2.0))
    assert state.snapshot().curve == ((1, 20),)


def test_concurrent_writers_and_readers():
    state = LiveState()

    def writer(offset):
        for n in range(1, 2001):
            state.on_step(step(trial=1, n=n))
            state.on_trial(trial(n % 50 + 1, n))

    threads = [threading.Thread(target=writer, args=(k,)) for k in range(3)]
    for t in threads:
        t.start()
    while any(t.is_alive() for t in threads):
        snap = state.snapshot()
        assert list(snap.curve) == sorted(snap.curve)
    for t in threads:
        t.join()
    snap = state.snapshot()
    assert snap.steps_received == 6000
    assert snap.step.value.step == 2000


def test_alive_and_gone():
    state = LiveState()
    state.on_alive("camera", True)
    state.on_alive("head", True)
    state.on_alive("head", False)
    snap = state.snapshot()
    assert snap.alive == {"camera"} and snap.gone == {"head"}
    text = panels.render_health(snap, ("agent", "camera", "head")).plain
    assert "● camera" in text and "○ head gone" in text and "○ agent not seen" in text


# --- reference curve ----------------------------------------------------------------------------------

ROWS = [("non-social", 0, 1, 100), ("non-social", 1, 1, 300), ("non-social", 0, 2, 50), ("a", 0, 1, 7)]


def test_reference_from_csv(tmp_path):
    lines = ["setting,run,trial,steps,capped"] + [f"{s},{r},{t},{n},False" for s, r, t, n in ROWS]
    lines.append("non-social,1,2,not-a-number,False")  # a bad line is skipped, not fatal
    (tmp_path / "trials.csv").write_text("\n".join(lines) + "\n")
    ref = load_reference(tmp_path)
    assert ref.points == ((1, 200.0), (2, 50.0))
    assert ref.runs == 2
    assert "skipped 1" in ref.note


def test_reference_prefers_parquet(tmp_path):
    table = pa.table(
        {
            "setting": [r[0] for r in ROWS],
            "run": [r[1] for r in ROWS],
            "trial": [r[2] for r in ROWS],
            "steps": [r[3] * 2 for r in ROWS],
        }
    )
    pq.write_table(table, tmp_path / "trials.parquet")
    (tmp_path / "trials.csv").write_text("setting,run,trial,steps\nnon-social,0,1,1\n")
    assert load_reference(tmp_path).points == ((1, 400.0), (2, 100.0))


@pytest.mark.parametrize(
    "files",
    [
        {},
        {"trials.csv": "setting,run\nnon-social,0\n"},  # missing columns
        {"trials.csv": "setting,run,trial,steps\na,0,1,5\n"},  # no non-social rows
        {"trials.parquet": "definitely not parquet"},
    ],
)
def test_bad_reference_gives_a_note_not_an_exception(tmp_path, files):
    for name, content in files.items():
        (tmp_path / name).write_text(content)
    ref = load_reference(tmp_path)
    assert not ref.ok
    assert ref.note.startswith("reference unavailable")


def test_corrupt_parquet_falls_back_to_csv(tmp_path):
    (tmp_path / "trials.parquet").write_bytes(b"PAR1 garbage")
    (tmp_path / "trials.csv").write_text("setting,run,trial,steps\nnon-social,0,1,42\n")
    assert load_reference(tmp_path).points == ((1, 42.0),)


def test_no_reference_configured():
    assert load_reference(None) is None


# --- panels and maze ----------------------------------------------------------------------------------


def test_bars():
    assert panels.bar(0.5, width=10) == "█████·····"
    assert panels.bar(2.0, width=4) == "████"  # clamped
    assert panels.bar(-1.0, -1.0, 1.0, 4) == "██│  "
    assert panels.bar(0.5, -1.0, 1.0, 4) == "  │█ "


def test_face_panel_greys_out_when_stale():
    clock = Clock()
    state = LiveState(clock=clock)
    state.on_expression(
        FaceExpression(
            frame=1,
            capture_time=1.0,
            latency_ms=12.0,
            face_found=True,
            intensities={"neutral": 0.2, "happy": 0.7, "fear": 0.1},
            dominant="happy",
        )
    )
    fresh = panels.render_face(state.snapshot(), clock(), stale_s=3.0)
    assert "happy" in fresh.plain and "0.70" in fresh.plain and "<1s ago" in fresh.plain
    clock.t += 10
    old = panels.render_face(state.snapshot(), clock(), stale_s=3.0)
    assert "10s ago" in old.plain
    assert any(span.style == panels.STALE for span in old.spans)
    assert not any(span.style == panels.STALE for span in fresh.spans if "happy" in fresh.plain[span.start : span.end])


def test_head_panel_survives_odd_values():
    state = LiveState()
    state.on_head(
        HeadState(commanded={"eyes": 0.5}, measured={}, eye_rgb=(300, -5, 10), link="down", faults=["watchdog"])
    )
    text = panels.render_head(state.snapshot(), 0.0, 3.0).plain
    assert "(255,0,10)" in text and "watchdog" in text and "down" in text


def test_arrows_follow_the_heading_convention():
    assert [arrow(h) for h in (0, 4, 8, 12)] == ["→", "↑", "←", "↓"]
    assert arrow(2) == "↗" and arrow(15) == "→"


def test_maze_shows_the_agent_where_it_is():
    maze = load_maze("reference")
    s = step(x=150.0, y=70.0, heading=8)  # the start cell (7, 3), west
    lines = render_maze(maze, s).plain.splitlines()
    column, line = agent_place(s)
    assert lines[line][column] == "←"
    assert "e" in lines[3 * 2] and "F" in "".join(lines)
    assert len(lines) == maze.height * 2 and len(lines[0]) == maze.width * 4
    assert "←" not in render_maze(maze, None).plain


# --- preview ------------------------------------------------------------------------------------------


def test_preview_half_blocks_keep_colours():
    img = np.zeros((40, 40, 3), np.uint8)
    img[:20] = (0, 0, 255)  # BGR red on top, black below
    jpeg = cv2.imencode(".jpg", img)[1].tobytes()
    rgb = decode_jpeg(jpeg)
    assert rgb.shape == (40, 40, 3)
    text = half_blocks(rgb, columns=10, rows=5)
    lines = text.plain.splitlines()
    assert len(lines) == 5 and all(len(line) == 10 for line in lines)
    top_left = text.spans[0].style
    assert top_left.color.triplet.red > 200 and top_left.bgcolor.triplet.red > 200
    bottom_left = text.spans[-1].style
    assert bottom_left.bgcolor.triplet.red < 50


def test_preview_rejects_garbage():
    assert decode_jpeg(b"") is None
    assert decode_jpeg(b"\xff\xd8 not really a jpeg") is None


def test_fit_size_keeps_aspect():
    assert fit_size((480, 640), 40, 100) == (40, 30)
    assert fit_size((480, 640), 400, 10) == (26, 20)


# --- config -------------------------------------------------------------------------------------------


def test_dashboard_config_validation():
    config = load_config(None, ['dashboard.expected_processes=["agent"]', "dashboard.stale_seconds=1.5"])
    assert config.dashboard.expected_processes == ("agent",)
    with pytest.raises(ConfigError, match="dashboard.stale_seconds"):
        load_config(None, ["dashboard.stale_seconds=0"])
    with pytest.raises(ConfigError, match="dashboard.refresh_hz"):
        load_config(None, ["dashboard.refresh_hz=100"])


def test_a_setting_is_described_from_its_fields_including_ones_this_version_does_not_know():
    from rig.dashboard.screens import describe_setting
    from rig.settings import Setting

    fields = {
        "name": "d",
        "magnitude": 2.0,
        "window": [29, 45],
        "learns_social_model": True,
        "channel": "policy",
    }  # e.g. from a newer agent
    setting = Setting.from_dict(fields)
    assert setting.window == (29, 45)
    assert describe_setting(setting, fields) == "d: m = 2, trials 29-45, then learned social model, channel policy"
    assert describe_setting(Setting.from_dict({"name": "non-social"})) == "non-social: no social reward"


# --- one trial number, whole-number trial ticks (issue: "trial 20/200 beside step 76 (trial 21)", "1 2 2 2 3")


def test_the_status_line_names_one_trial_the_newest():
    state = LiveState(clock=Clock())
    state.on_status(
        AgentStatus(session="s1", setting="a", run=0, trial=20, state="running", paced=False, trials_total=200)
    )
    state.on_step(step(trial=21, n=76))
    text = panels.render_status(state.snapshot(), 100.0, 3.0, "a").plain
    assert "trial 21/200" in text and "step 76" in text and "trial 20" not in text and "(trial" not in text
    assert panels.current_trial(state.snapshot()) == 21
    state.on_step(step(trial=5, n=3, session="other"))  # a step of another session: the status's trial stands
    assert panels.current_trial(state.snapshot()) == 20


def test_trial_ticks_are_whole_numbers_each_labelled_once():
    for last in range(2, 260):
        ticks = round_ticks(1, last, whole=True)
        labels = [tick_label(t) for t in ticks]
        assert ticks and all(t == int(t) for t in ticks) and len(set(labels)) == len(labels), (last, labels)


def test_a_replay_says_so_first_and_never_asks_to_react():
    state = LiveState(clock=Clock())
    state.on_status(
        AgentStatus(
            session="s1", setting="a", run=0, trial=22, state="running", paced=True, trials_total=200, replay=True
        )
    )
    state.on_step(step(trial=22, n=7, paced=True))
    narrow = panels.render_status(state.snapshot(), 100.0, 3.0, "a", width=78).plain
    assert narrow.startswith(panels.REPLAY_BADGE) and "react now" not in narrow
    assert "step 7 (paced)" in panels.render_status(state.snapshot(), 100.0, 3.0, "a").plain
