"""The study file (TOML): what a study is, checked as a whole, every problem named with its key.

    [study]        name, design ("within" | "between"), participants (the target N), seed, id_prefix, data_dir
    [[conditions]] name, setting (a setting of rig/settings.toml or agent.settings_file), config (overrides)
    [plan]         calibrate, break_minutes, remind_after_minutes, max_visit_minutes
    [consent]      version, text_file, ask_face_video
    [analysis]     window = [first, last] (trials; default: the critical window of the first social condition)
    [config]       rig config overrides for every run of the study, as config sections ([config.agent] ...)

`TEMPLATE` is what `earl study init` writes. Keys the study sets itself for each run (where the data
goes, whose calibration, which setting and seed, whether face video is kept) may not be overridden.
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rig.config import ConfigError, build_config

DESIGNS = ("within", "between")
NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,39}$")
PREFIX = re.compile(r"^[A-Za-z]{1,8}$")
# set by the study for each run (rig.study.runner.run_overrides): a study file cannot move them
STUDY_KEYS = (
    "rig.session_dir",
    "rig.keep_face_video",
    "camera.calibration_dir",
    "camera.user",
    "agent.setting",
    "agent.seed",
    "dashboard.study_line",
    "dashboard.study_break_at",
)
TABLES = {
    "study": ("name", "design", "participants", "seed", "id_prefix", "data_dir"),
    "conditions": ("name", "setting", "config"),
    "plan": ("calibrate", "break_minutes", "remind_after_minutes", "max_visit_minutes"),
    "consent": ("version", "text_file", "ask_face_video"),
    "analysis": ("window",),
    "config": None,  # checked by rig.config
}


class StudyError(ConfigError):
    """A study file with problems; `problems` lists each (naming the key and what is allowed)."""


@dataclass(frozen=True)
class Condition:
    name: str
    setting: str
    config: dict[str, dict[str, Any]] = field(default_factory=dict)


@dataclass(frozen=True)
class Plan:
    calibrate: bool = True
    break_minutes: float = 5.0  # between conditions
    remind_after_minutes: float = 45.0  # the dashboard reminds of a break this long into a visit's condition
    max_visit_minutes: float = 120.0  # the source paper's experimenter was exhausted after two hours


@dataclass(frozen=True)
class Consent:
    version: str
    text_file: Path
    ask_face_video: bool = True  # false: face video is never kept and the question is not asked


@dataclass(frozen=True)
class Study:
    path: Path  # the study file
    name: str
    design: str
    participants: int
    seed: int
    id_prefix: str
    data_dir: Path
    conditions: tuple[Condition, ...]
    plan: Plan
    consent: Consent
    window: tuple[int, int] | None
    config: dict[str, dict[str, Any]]

    def condition(self, name: str) -> Condition:
        for c in self.conditions:
            if c.name == name:
                return c
        raise KeyError(name)

    @property
    def condition_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.conditions)


def _type_problem(where: str, value: Any, kind: type | tuple, words: str) -> str | None:
    if isinstance(value, bool) and kind is not bool:
        return f"{where}: {value!r} is not allowed; expected {words}"
    return None if isinstance(value, kind) else f"{where}: {value!r} is not allowed; expected {words}"


def load_study(path: str | Path) -> Study:
    """Read and check a study file; StudyError listing every problem."""
    p = Path(path).expanduser()
    try:
        data = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise StudyError(f"study file {p} does not exist (`earl study init {p}` writes one)") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise StudyError(f"study file {p}: {e}") from e
    problems: list[str] = []
    study = _parse(p, data, problems)
    if problems or study is None:  # _parse returns None exactly when it found a problem
        named = [f"study file {p}: {x}" for x in problems]
        raise StudyError("\n".join(named), named)
    return study


def _parse(p: Path, data: dict, problems: list[str]) -> Study | None:
    for table in sorted(set(data) - set(TABLES)):
        problems.append(f"unknown table [{table}]; allowed: {', '.join(TABLES)}")
    for table, keys in TABLES.items():
        values = data.get(table, {} if table != "conditions" else [])
        tables = values if table == "conditions" and isinstance(values, list) else [values]
        for t in tables:
            if not isinstance(t, dict):
                problems.append(
                    f"[{table}] must be a table" + (" ([[conditions]] entries)" if table == "conditions" else "")
                )
            elif keys is not None:
                for key in sorted(set(t) - set(keys)):
                    problems.append(f"unknown key {table}.{key}; allowed: {', '.join(keys)}")
    s = data.get("study", {}) if isinstance(data.get("study"), dict) else {}

    def get(table: dict, key: str, default: Any, kind: type | tuple, words: str, where: str) -> Any:
        value = table.get(key, default)
        problem = _type_problem(where, value, kind, words)
        if problem:
            problems.append(problem)
            return default
        return value

    name = get(s, "name", "", str, "a name of letters, digits, '-' or '_' (at most 40)", "study.name")
    if not NAME.match(name):
        problems.append(
            f"study.name: {name!r} is not allowed; expected a name of letters, digits, '-' or '_', "
            "starting with a letter or digit, at most 40 (it names directories)"
        )
    design = get(s, "design", "within", str, " or ".join(DESIGNS), "study.design")
    if design not in DESIGNS:
        problems.append(f"study.design: {design!r} is not allowed; expected {' or '.join(DESIGNS)}")
    target = get(s, "participants", 0, int, "an integer >= 1 (the target number of participants)", "study.participants")
    if target < 1:
        problems.append(
            f"study.participants: {target!r} is not allowed; expected an integer >= 1 (the target number "
            "of participants)"
        )
    seed = get(s, "seed", 0, int, "an integer >= 0", "study.seed")
    if seed < 0:
        problems.append(f"study.seed: {seed!r} is not allowed; expected an integer >= 0")
    prefix = get(s, "id_prefix", "P", str, "1-8 letters", "study.id_prefix")
    if not PREFIX.match(prefix):
        problems.append(f"study.id_prefix: {prefix!r} is not allowed; expected 1-8 letters")
    data_dir = get(
        s, "data_dir", f"{name}-data", str, "a directory path (relative to the study file)", "study.data_dir"
    )

    config = data.get("config", {})
    if not isinstance(config, dict):
        config = {}
    rig_cfg = _check_config("config", config, problems)
    from rig.settings import load_settings

    try:
        settings = load_settings(rig_cfg.agent.settings_file if rig_cfg is not None else None)
    except ConfigError as e:
        problems.append(f"config.agent.settings_file: {e}")
        settings = {}

    conditions: list[Condition] = []
    raw = data.get("conditions", [])
    if not isinstance(raw, list) or not raw:
        problems.append(
            "[[conditions]]: at least 2 conditions are needed (each a [[conditions]] table with name and setting)"
        )
        raw = []
    for k, c in enumerate(raw, 1):
        if not isinstance(c, dict):
            continue
        where = f"conditions[{k}]"
        cname = get(c, "name", "", str, "a name of letters, digits, '-' or '_'", f"{where}.name")
        if not NAME.match(cname):
            problems.append(
                f"{where}.name: {cname!r} is not allowed; expected a name of letters, digits, '-' or "
                "'_', starting with a letter or digit, at most 40 (it names a directory)"
            )
        setting = get(c, "setting", "", str, "a setting name", f"{where}.setting")
        if settings and setting not in settings:
            problems.append(f"{where}.setting: {setting!r} is not allowed; expected one of {', '.join(settings)}")
        extra = c.get("config", {})
        if not isinstance(extra, dict):
            problems.append(f"{where}.config must be a table of config sections ({where}.config.agent ...)")
            extra = {}
        merged = _merge(config, extra)
        _check_config(f"{where}.config", merged, problems, only=extra)
        conditions.append(Condition(cname, setting, extra))
    names = [c.name for c in conditions]
    for dup in sorted({n for n in names if names.count(n) > 1}):
        problems.append(f"conditions: the name {dup!r} is used twice; each condition needs its own name")
    if raw and len(conditions) < 2:
        problems.append("[[conditions]]: at least 2 conditions are needed to compare")

    pl = data.get("plan", {}) if isinstance(data.get("plan"), dict) else {}
    plan = Plan(
        calibrate=get(pl, "calibrate", True, bool, "true or false", "plan.calibrate"),
        break_minutes=float(
            get(pl, "break_minutes", 5.0, (int, float), "a number of minutes >= 0", "plan.break_minutes")
        ),
        remind_after_minutes=float(
            get(pl, "remind_after_minutes", 45.0, (int, float), "a number of minutes > 0", "plan.remind_after_minutes")
        ),
        max_visit_minutes=float(
            get(pl, "max_visit_minutes", 120.0, (int, float), "a number of minutes > 0", "plan.max_visit_minutes")
        ),
    )
    for key in ("break_minutes", "remind_after_minutes", "max_visit_minutes"):
        value = getattr(plan, key)
        if value < 0 or (value == 0 and key != "break_minutes"):
            problems.append(
                f"plan.{key}: {value!r} is not allowed; expected a number of minutes "
                f"{'>= 0' if key == 'break_minutes' else '> 0'}"
            )

    co = data.get("consent", {}) if isinstance(data.get("consent"), dict) else {}
    version = get(co, "version", "", str, 'the consent text\'s version, e.g. "2026-01"', "consent.version")
    if not version.strip():
        problems.append(
            'consent.version: missing; expected the consent text\'s version, e.g. "2026-01" (it is '
            "recorded with every participant's answers)"
        )
    text_file = get(
        co, "text_file", "consent.txt", str, "a text file path (relative to the study file)", "consent.text_file"
    )
    text_path = (p.parent / text_file).expanduser()
    if not text_path.is_file():
        problems.append(
            f"consent.text_file: {str(text_path)!r} does not exist; expected the consent text shown to each participant"
        )
    consent = Consent(
        version, text_path, get(co, "ask_face_video", True, bool, "true or false", "consent.ask_face_video")
    )

    an = data.get("analysis", {}) if isinstance(data.get("analysis"), dict) else {}
    window = an.get("window")
    if window is not None:
        trials = rig_cfg.agent.trials if rig_cfg is not None else 200
        if not (
            isinstance(window, list)
            and len(window) == 2
            and all(type(t) is int for t in window)
            and 1 <= window[0] <= window[1] <= trials
        ):
            problems.append(
                f"analysis.window: {window!r} is not allowed; expected [first, last] trials with "
                f"1 <= first <= last <= agent.trials ({trials})"
            )
            window = None
        else:
            window = (window[0], window[1])
    else:
        social = [settings[c.setting] for c in conditions if c.setting in settings and settings[c.setting].social]
        window = social[0].window if social else None
        if conditions and not social:
            problems.append(
                "analysis.window: missing; no condition has a critical window to default to, so give "
                "[first, last] trials"
            )
    if problems:
        return None
    return Study(
        path=p,
        name=name,
        design=design,
        participants=target,
        seed=seed,
        id_prefix=prefix,
        data_dir=(p.parent / data_dir).expanduser().resolve(),
        conditions=tuple(conditions),
        plan=plan,
        consent=consent,
        window=window,
        config=config,
    )


def _merge(base: dict, extra: dict) -> dict:
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in base.items()}
    for section, values in extra.items():
        if isinstance(values, dict) and isinstance(out.get(section), dict):
            out[section].update(values)
        else:
            out[section] = values
    return out


def _check_config(where: str, config: dict, problems: list[str], only: dict | None = None):
    """The rig config the overrides make (rig.config's own checks), or None; study-set keys are refused."""
    for section, values in (only if only is not None else config).items():
        if isinstance(values, dict):
            for key in values:
                if f"{section}.{key}" in STUDY_KEYS:
                    problems.append(
                        f"{where}.{section}.{key}: set by the study for each participant and condition; "
                        f"remove it (study-set keys: {', '.join(STUDY_KEYS)})"
                    )
    try:
        return build_config(config, source=where)
    except ConfigError as e:
        if only is None or only:
            problems.extend(f"{where}: {x}" for x in e.problems)
        return None


def flat_overrides(config: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """{section: {key: value}} -> {"section.key": value}."""
    return {f"{section}.{key}": value for section, values in config.items() for key, value in values.items()}


TEMPLATE = """# A study: who does which conditions, in which order, with what consent (docs/study.md).
# `earl study check {file}` checks it; every key is explained in docs/study.md.

[study]
name = "{name}"
design = "within"          # within: every participant does every condition, orders counterbalanced
                           #   (a balanced Latin square); between: one condition each (balanced random blocks)
participants = 12          # the target number of participants
seed = 0                   # assignment (between) and the participants' learner seeds: participant k gets seed + k
id_prefix = "P"            # pseudonymous ids P01, P02, ...: never write a name into the rig
data_dir = "{name}-data"   # everything of every participant goes here (relative to this file)

[[conditions]]
name = "control"
setting = "non-social"     # a setting of rig/settings.toml (or config.agent.settings_file)

[[conditions]]
name = "social"
setting = "a"

[plan]
calibrate = true           # calibrate each participant's expressions before their first condition
break_minutes = 5          # the break between two conditions
remind_after_minutes = 45  # the dashboard reminds of a break this long into a condition
max_visit_minutes = 120    # warned about when a visit's plan would take longer

[consent]
version = "2026-01"        # recorded with each participant's answers
text_file = "consent.txt"  # shown to the participant before anything is recorded
ask_face_video = true      # ask whether the face video may be kept; false: it is never kept

[analysis]
# window = [20, 30]        # trials compared; default: the first social condition's critical window

# Config overrides for every run of the study ([config.<section>], as in earl.toml). For simulated
# participants (virtual participants watching the synthetic face, no wall clock):
# [config.agent]
# pacing = "frame_per_move"
# [config.camera]
# participant_population = "typical"
"""

CONSENT_TEMPLATE = """Consent to take part (replace this text with your ethics board's approved wording).

You will watch a robot learn to find food in a maze, and react with your face as you like. A camera
films your face; the rig reads your expression from it. You may stop at any time without giving a reason,
and ask for everything recorded about you to be deleted.

Your data is stored under a pseudonymous id, never your name. You may choose whether the video of your
face is kept; if not, no camera image is stored or sent off this computer.
"""
