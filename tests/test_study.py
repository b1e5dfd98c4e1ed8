"""Studies (rig.study): the study file's checks, assignment, consent, withdrawal, and the analysis against
hand-made data with a known effect and with none. Pure library tests; the privacy filters on real buses are
in tests/test_study_privacy.py, a whole simulated study is bench/study_simulated.py."""

import io
import json
import math
from collections import Counter
from itertools import pairwise

import numpy as np
import pytest

from rig.config import build_config
from rig.messages import AgentTrial
from rig.session import Session, SessionInfo
from rig.study import assignment, consent
from rig.study.analysis import analyse, analyse_rows
from rig.study.export import codebook, columns, export
from rig.study.runner import run_config
from rig.study.schema import CONSENT_TEMPLATE, STUDY_KEYS, TEMPLATE, StudyError, load_study
from rig.study.store import StudyStore, StudyStoreError


def write_study(tmp_path, text=None, **replace):
    text = TEMPLATE.format(name="demo", file="demo.toml") if text is None else text
    for old, new in replace.items():
        assert old.replace("_", ".") in text or old in text
        text = text.replace(old, new)
    (tmp_path / "consent.txt").write_text(CONSENT_TEMPLATE)
    path = tmp_path / "demo.toml"
    path.write_text(text)
    return path


def problems_of(path) -> list[str]:
    with pytest.raises(StudyError) as e:
        load_study(path)
    return e.value.problems


# --- the study file --------------------------------------------------------------------------------------


def test_the_template_is_a_valid_study(tmp_path):
    study = load_study(write_study(tmp_path))
    assert (study.name, study.design, study.participants) == ("demo", "within", 12)
    assert [(c.name, c.setting) for c in study.conditions] == [("control", "non-social"), ("social", "a")]
    assert study.window == (20, 30)  # the social condition's critical window
    assert study.data_dir == (tmp_path / "demo-data").resolve()


def test_every_problem_names_its_key_and_what_is_allowed(tmp_path):
    text = TEMPLATE.format(name="demo", file="demo.toml")
    text = text.replace('design = "within"', 'design = "crossover"').replace('setting = "a"', 'setting = "zz"')
    text = text.replace('version = "2026-01"', 'version = ""').replace("break_minutes = 5", "break_mins = 5")
    text += "\n[config.agent]\nseed = 4\npace_seconds = -1\n[config.rig]\nkeep_face_video = true\n"
    found = "\n".join(problems_of(write_study(tmp_path, text)))
    assert "study.design: 'crossover' is not allowed; expected within or between" in found
    assert "conditions[2].setting: 'zz' is not allowed; expected one of non-social, a," in found
    assert "consent.version: missing" in found
    assert "unknown key plan.break_mins; allowed: calibrate, break_minutes" in found
    assert "config.agent.seed: set by the study" in found and "config.rig.keep_face_video: set by the study" in found
    assert "agent.pace_seconds: -1 is not allowed; expected a number in [0, 60]" in found


def test_a_study_needs_two_uniquely_named_conditions_and_a_consent_text(tmp_path):
    text = TEMPLATE.format(name="demo", file="demo.toml").replace('name = "social"', 'name = "control"')
    path = write_study(tmp_path, text)
    (tmp_path / "consent.txt").unlink()
    found = "\n".join(problems_of(path))
    assert "the name 'control' is used twice" in found
    assert "consent.text_file" in found and "does not exist" in found


# --- assignment ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("k", [2, 3, 4, 5])
def test_the_williams_square_balances_first_places_and_carry_over(k):
    rows = assignment.williams_rows(k)
    assert len(rows) == (k if k % 2 == 0 else 2 * k)
    assert all(sorted(row) == list(range(k)) for row in rows)
    for position in range(k):  # each condition in each place equally often
        assert set(Counter(row[position] for row in rows).values()) == {len(rows) // k}
    follows = Counter(pair for row in rows for pair in pairwise(row))  # each ordered pair equally often
    assert len(follows) == k * (k - 1) and len(set(follows.values())) == 1


def test_between_blocks_are_balanced_after_each_block_and_seeded():
    conditions = ("a", "b", "c")
    slots = assignment.schedule("between", conditions, seed=7, slots=12)
    for end in (3, 6, 9, 12):
        assert set(Counter(s[0] for s in slots[:end]).values()) == {end // 3}
    assert slots == assignment.schedule("between", conditions, seed=7, slots=12)
    assert slots != assignment.schedule("between", conditions, seed=8, slots=12)


def study_store(tmp_path, participants=4, design="within"):
    path = write_study(
        tmp_path, **{"participants = 12": f"participants = {participants}", 'design = "within"': f'design = "{design}"'}
    )
    study = load_study(path)
    return study, StudyStore(study)


def test_enrolment_gives_new_ids_and_a_withdrawn_slot_to_the_next_participant(tmp_path):
    study, store = study_store(tmp_path, participants=3)
    a, b, c = (store.enrol() for _ in range(3))
    assert [p.id for p in (a, b, c)] == ["P01", "P02", "P03"]
    assert [p.order for p in (a, b, c)] == [("control", "social"), ("social", "control"), ("control", "social")]
    assert len({p.seed for p in (a, b, c)}) == 3
    with pytest.raises(StudyStoreError, match="has its 3 participants"):
        store.enrol()
    store.withdraw("P02")
    d = store.enrol()
    assert (d.id, d.slot, d.order) == ("P04", 1, ("social", "control"))  # a new id, the freed slot
    assert [p.id for p in store.participants()] == ["P01", "P03", "P04"]


# --- consent ---------------------------------------------------------------------------------------------


def test_consent_is_asked_on_the_terminal_and_asked_again_for_a_new_text_version(tmp_path):
    study, store = study_store(tmp_path)
    p = store.enrol()
    out = io.StringIO()
    record = consent.ask(
        study, p.id, agree=None, face_video=None, stdin=io.StringIO("maybe\nyes\nno\n"), stdout=out, interactive=True
    )
    assert (record.agreed, record.face_video, record.version) == (True, False, "2026-01")
    assert "please answer yes or no" in out.getvalue() and "Consent to take part" in out.getvalue()
    consent.record(store, p.id, record)
    assert consent.load(store, p.id) == record
    newer = load_study(write_study(tmp_path, **{'version = "2026-01"': 'version = "2026-02"'}))
    assert consent.load(StudyStore(newer), p.id) is None
    with pytest.raises(consent.ConsentError, match="give --consent yes"):
        consent.ask(study, p.id, agree=None, face_video=None, stdin=io.StringIO(""), stdout=out, interactive=False)


def test_a_run_config_carries_the_consent_and_the_study_keys_nobody_can_override(tmp_path):
    study, store = study_store(tmp_path)
    p = store.enrol()
    record = consent.ask(
        study, p.id, agree="yes", face_video="no", stdin=io.StringIO(), stdout=io.StringIO(), interactive=False
    )
    base = {"rig": {"session_dir": "/elsewhere", "keep_face_video": True}, "agent": {"seed": 99, "trials": 7}}
    data = run_config(study, store, p, "social", record, base, break_at=123.0)
    cfg = build_config(data)
    assert cfg.rig.keep_face_video is False
    assert cfg.rig.session_dir == str(store.sessions_dir(p.id, "social"))
    assert (cfg.agent.setting, cfg.agent.seed, cfg.agent.trials) == ("a", p.seed, 7)
    assert cfg.camera.calibration_dir == str(store.calibration_dir(p.id)) and cfg.camera.user == p.id
    assert "participant P01" in cfg.dashboard.study_line and "no face video kept" in cfg.dashboard.study_line
    assert cfg.dashboard.study_break_at == 123.0
    assert {k.split(".")[0] for k in STUDY_KEYS} <= set(data)


# --- withdrawal ------------------------------------------------------------------------------------------


def fake_visit(store, p, steps_of):
    """What a visit leaves: consent, calibration, logs and, per condition, a real session directory with
    trial rows, a checkpoint and a recording file."""
    consent.record(store, p.id, consent.ConsentRecord("2026-01", True, True, "now"))
    store.calibration_dir(p.id).mkdir(parents=True)
    (store.calibration_dir(p.id) / f"{p.id}.json").write_text(json.dumps({"user": p.id}))
    for condition in p.order:
        logs = store.logs_dir(p.id, condition)
        logs.mkdir(parents=True)
        (logs / "agent.log").write_text(f"user {p.id} seed {p.seed}\n")
        info = SessionInfo(
            setting="x", base_seed=p.seed, variant="default", maze="reference", trials=3, cap=10, seed=p.seed
        )
        session = Session.create(store.sessions_dir(p.id, condition), info, "[rig]\n")
        for trial in (1, 2, 3):
            session.append_trial(
                AgentTrial(
                    session=session.name,
                    setting="x",
                    run=0,
                    trial=trial,
                    steps=steps_of(condition, trial),
                    capped=False,
                    env_reward=1.0,
                    social_reward=0.0,
                    social_events=0,
                    time=1000.0 + trial,
                ).row()
            )
        session.save_checkpoint({"trial": 3})
        (session.path / "recording-000.mcap").write_bytes(b"face frames of " + p.id.encode())
        session.mark("finished")


def test_withdrawal_leaves_nothing_of_the_participant_on_disk(tmp_path):
    study, store = study_store(tmp_path, participants=2)
    study = load_study(
        write_study(tmp_path, **{"participants = 12": "participants = 2", "# window = [20, 30]": "window = [1, 3]"})
    )
    store = StudyStore(study)
    leaving, staying = store.enrol(), store.enrol()
    for p in (leaving, staying):
        fake_visit(store, p, lambda c, t: 10 * t + (5 if c == "social" else 0))
    export(study, store, store.root / "exports")
    analyse(study, store, store.root / "analysis", figures=False)
    session_names = [s.name for c in leaving.order for s in Session.all_in(store.sessions_dir(leaving.id, c))]
    assert (store.root / "exports" / "demo-trials.parquet").read_bytes().count(leaving.id.encode())

    gone = store.withdraw(leaving.id)

    assert gone["files"] > 10
    markers = [leaving.id, *session_names]
    for path in store.root.rglob("*"):
        assert not any(m in str(path) for m in markers), path
        if path.is_file():
            data = path.read_bytes()
            assert not any(m.encode() in data for m in markers), path
    registry = json.loads((store.root / "registry.json").read_text())["participants"]
    assert registry[0] == {"state": "withdrawn"}
    audit = [json.loads(line) for line in (store.root / "audit.jsonl").read_text().splitlines()]
    assert audit[-1]["event"] == "withdrew" and audit[-1]["files_deleted"] == gone["files"]
    # the other participant is untouched
    assert [s.state for s in store.progress(staying)] == ["finished", "finished"]
    assert (store.calibration_dir(staying.id) / f"{staying.id}.json").exists()
    with pytest.raises(StudyStoreError, match="no active participant"):
        store.withdraw(leaving.id)


# --- analysis --------------------------------------------------------------------------------------------


def hand_made(effect: float, *, people=16, design="within", seed=1):
    """Trial rows with a known condition effect on log steps: participant intercepts sd 0.5, run-level noise
    sd 0.1, trial noise sd 0.3; within: half the participants do control first (AB/BA)."""
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(people):
        pid, u = f"P{i + 1:02d}", rng.normal(0, 0.5)
        conditions = (
            (("control", "social") if i % 2 == 0 else ("social", "control"))
            if design == "within"
            else (("control",) if i % 2 == 0 else ("social",))
        )
        for period, c in enumerate(conditions, 1):
            run = u + rng.normal(0, 0.1) + (effect if c == "social" else 0.0)
            for trial in range(1, 13):
                steps = math.exp(5.0 + run + rng.normal(0, 0.3))
                rows.append({"participant": pid, "condition": c, "period": period, "trial": trial, "steps": steps})
    return rows


DATASETS = 10  # hand-made data sets per check: a 95% CI holds the truth in about 9.5 of them


def fitted(effect, design, seed):
    people = 16 if design == "within" else 24
    return analyse_rows(
        hand_made(effect, design=design, people=people, seed=seed), (1, 12), ("control", "social"), design
    )


@pytest.mark.parametrize("design", ["within", "between"])
def test_the_model_recovers_a_known_effect_within_its_ci(design):
    effect = math.log(0.7)  # 30% fewer steps in the social condition
    results = [fitted(effect, design, seed) for seed in range(DATASETS)]
    models = [r["model"][0] for r in results]
    assert all(m["converged"] for m in models)
    assert sum(m["ci_low"] <= effect <= m["ci_high"] for m in models) >= DATASETS - 2
    assert abs(np.mean([m["coef"] for m in models]) - effect) < 0.1
    if design == "within":  # and it is found (between people, 24 participants have about even odds of it)
        assert sum(m["ci_high"] < 0 for m in models) >= DATASETS - 2
        pairs = [r["paired"][0] for r in results]
        assert sum(p["ci_low"] <= 0.7 <= p["ci_high"] for p in pairs) >= DATASETS - 2
        assert all(p["p_wilcoxon"] < 0.01 for p in pairs)
        assert len(results[0]["per_participant"]) == 16


@pytest.mark.parametrize("design", ["within", "between"])
def test_with_no_effect_the_ci_holds_zero(design):
    models = [fitted(0.0, design, 100 + seed)["model"][0] for seed in range(DATASETS)]
    assert sum(m["ci_low"] < 0 < m["ci_high"] for m in models) >= DATASETS - 2
    assert abs(np.mean([m["coef"] for m in models])) < 0.1


def test_export_has_pseudonymous_rows_no_times_and_a_codebook_from_the_schemas(tmp_path):
    import pyarrow.parquet as pq

    study = load_study(write_study(tmp_path, **{"# window = [20, 30]": "window = [1, 3]"}))
    store = StudyStore(study)
    for _ in range(2):
        fake_visit(store, store.enrol(), lambda c, t: 10 * t)
    data, book, n = export(study, store, tmp_path / "out")
    table = pq.read_table(data)
    assert n == 12 and table.num_rows == 12
    assert table.column_names == columns() and "session" not in columns() and "time" not in columns()
    assert set(table.column("participant").to_pylist()) == {"P01", "P02"}
    assert table.column("seconds").to_pylist()[:3] == [0.0, 1.0, 2.0]
    text = book.read_text()
    for name in columns():
        line = next(line for line in text.splitlines() if line.startswith(f"| {name} |"))
        assert line.split("|")[3].strip(), f"{name} has no meaning in the codebook"
    assert codebook(study) == text


# --- the dashboard's study line --------------------------------------------------------------------------


async def test_the_dashboard_shows_the_study_line_and_a_due_break():
    import time

    from rig.config import DashboardSection
    from rig.dashboard.app import DashboardApp
    from rig.dashboard.export import screen_text
    from rig.dashboard.state import LiveState

    line = "study demo · participant P03 · condition 2/2: social (a) · plan: calibration → control ✓ → [social]"
    for break_at, due in ((time.time() + 3600, False), (time.time() - 1, True)):
        app = DashboardApp(
            link=None,
            state=LiveState(),
            config=DashboardSection(study_line=line, study_break_at=break_at),
            setting="a",
            user="P03",
        )
        async with app.run_test(size=(150, 45)) as pilot:
            await pilot.pause(0.2)
            text = screen_text(app)
        assert "participant P03 · condition 2/2: social" in text
        assert ("BREAK DUE" in text) is due
    plain = DashboardApp(link=None, state=LiveState(), config=DashboardSection(), setting="a", user="x")
    async with plain.run_test(size=(150, 45)):
        assert not plain.screen.query("#study")  # without a study the layout is the one everyone knows


def test_data_without_any_variance_is_reported_not_a_crash():
    rows = [
        {"participant": f"P{i}", "condition": c, "period": k, "trial": t, "steps": 500, "capped": True}
        for i in range(6)
        for k, c in enumerate(("control", "social"), 1)
        for t in range(1, 6)
    ]
    result = analyse_rows(rows, (1, 5), ("control", "social"), "within")
    assert result["capped"] == {"control": [30, 30], "social": [30, 30]}
    assert result["paired"][0]["ratio"] == 1.0 and result["paired"][0]["p_wilcoxon"] is None
    assert result["model"] == [] and "could not be fitted: Singular matrix" in result["model_error"]
