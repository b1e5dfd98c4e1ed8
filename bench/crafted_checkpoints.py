"""Crafted checkpoints against the live agent's resume and `earl reproduce`'s: the table of issue 23.

    .venv/bin/python bench/crafted_checkpoints.py [--only agent|reproduce] [--limit N]

Each crafted file is well hashed (or deliberately not) and replaces the newest checkpoint of a real session
(a real AgentService on an in-process router) or of a real, interrupted `earl reproduce` directory, beside a
good previous file. Then the agent resumes and runs one more trial, or `earl reproduce` runs to the end.
Counted: code run (a marker a pickle would create), tracebacks (any exception out of the resume, the steps
or `main`), fallbacks to the good previous file, clean refusals (agent: session marked `refused`, a new one
started; reproduce: exit 2 with one message), and whether the good previous file is still the good one
afterwards (the agent's: byte for byte; reproduce: its rows equal an uninterrupted run's).
"""

from __future__ import annotations

import argparse
import copy
import io
import logging
import os
import pickle
import shutil
import sys
import tempfile
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from collections.abc import Callable

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rig import checkpoint  # noqa: E402
from rig.session import CHECKPOINT_KIND as SESSION_KIND  # noqa: E402

MARKER_NAME = "code-ran"


@dataclass
class Outcome:
    name: str
    result: str  # fallback, refused, accepted, traceback
    code_ran: bool
    previous_intact: bool
    detail: str = ""


# --- crafting ------------------------------------------------------------------------------------------


class _RunsCode:
    """Unpickling this would create the marker file: nothing may ever unpickle a checkpoint."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def code_payloads(marker: Path, kind: str) -> list[tuple[str, bytes]]:
    """Files that would run code if anything unpickled them, in every format the loader has read."""
    evil = {"format": "earl-checkpoint/1", "kind": kind, "state": _RunsCode(marker)}
    zipped = io.BytesIO()
    torch.save(evil, zipped)
    raw = pickle.dumps(_RunsCode(marker))
    import hashlib

    header = b"earl-checkpoint/1 " + hashlib.sha256(zipped.getvalue()).hexdigest().encode() + b"\n"
    return [
        ("pickle __reduce__ in a torch zip", zipped.getvalue()),
        ("pickle __reduce__ behind a v1 header", header + zipped.getvalue()),
        ("a bare pickle", raw),
    ]


def file_damage(good: bytes) -> list[tuple[str, bytes]]:
    """Torn, altered and malformed files (the hash or the container refuses them)."""
    altered = bytearray(good)
    altered[len(good) // 2] ^= 0xFF
    out = [
        ("empty file", b""),
        ("altered byte (hash mismatch)", bytes(altered)),
        ("bad header", b"not a checkpoint\n" + good),
        ("2^60 header length", _wrap(b"\x00" * 7 + b"\x10" + b"{}")),
        ("100k-deep metadata", _wrap_meta("[" * 100_000 + "]" * 100_000)),
    ]
    for fraction in (0.1, 0.37, 0.5, 0.83, 0.99):
        out.append((f"cut at {fraction:.0%}", good[: int(len(good) * fraction)]))
    return out


def _wrap(body: bytes) -> bytes:
    """A body behind a correct v2 header: only what is inside can refuse it."""
    import hashlib

    return checkpoint.MAGIC + b" " + hashlib.sha256(body).hexdigest().encode() + b"\n" + body


def _wrap_meta(meta: str) -> bytes:
    import json
    import struct

    index = json.dumps({"__metadata__": {"earl": meta}}).encode()
    return _wrap(struct.pack("<Q", len(index)) + index)


def _set(state: dict, path: str, value: Any) -> dict:
    """A deep copy of `state` with the item at `path` (a/b/0/c) replaced, or removed when value is _DROP."""
    state = copy.deepcopy(state)
    *parents, last = path.split("/")
    node = state
    for part in parents:
        node = node[int(part)] if isinstance(node, list) else node[part]
    key = int(last) if isinstance(node, list) else last
    if value is _DROP:
        del node[key]
    else:
        node[key] = value(node[key]) if callable(value) else value
    return state


_DROP = object()


def engine_mutations(prefix: str) -> list[tuple[str, str, Any]]:
    """(name, path, new value) for a BatchedLearner state under `prefix`."""
    e = prefix
    return [
        ("position of shape 1x3", f"{e}/world_position", lambda t: torch.zeros(1, 3, dtype=t.dtype)),
        ("position of shape 5x2", f"{e}/world_position", lambda t: torch.zeros(5, 2, dtype=t.dtype)),
        ("position NaN", f"{e}/world_position", lambda t: torch.full_like(t, float("nan"))),
        ("position outside the maze", f"{e}/world_position", lambda t: torch.full_like(t, 1e6)),
        ("position negative", f"{e}/world_position", lambda t: torch.full_like(t, -50.0)),
        ("position as a list", f"{e}/world_position", lambda t: t.tolist()),
        ("heading of shape 3", f"{e}/world_heading", lambda t: torch.zeros(3, dtype=t.dtype)),
        ("heading an int", f"{e}/world_heading", 3),
        ("heading 99", f"{e}/world_heading", lambda t: torch.full_like(t, 99)),
        ("heading -1", f"{e}/world_heading", lambda t: torch.full_like(t, -1)),
        ("heading float", f"{e}/world_heading", lambda t: t.double()),
        ("w1t transposed", f"{e}/w1t", lambda t: t.transpose(-1, -2).contiguous()),
        ("w1t float64", f"{e}/w1t", lambda t: t.double()),
        ("w1t bfloat16", f"{e}/w1t", lambda t: t.to(torch.bfloat16)),
        ("w1t as a list", f"{e}/w1t", lambda t: t.tolist()),
        ("w1t a string", f"{e}/w1t", "weights"),
        ("w1t NaN", f"{e}/w1t", lambda t: torch.full_like(t, float("nan"))),
        ("w1t +inf", f"{e}/w1t", lambda t: torch.full_like(t, float("inf"))),
        ("w1t missing", f"{e}/w1t", _DROP),
        ("b2 empty", f"{e}/b2", lambda t: t[:0]),
        ("w2 one more unit", f"{e}/w2", lambda t: torch.cat([t, t[..., :1]], dim=-1)),
        ("trial 0", f"{e}/trial", lambda t: torch.zeros_like(t)),
        ("trial 10^9", f"{e}/trial", lambda t: torch.full_like(t, 10**9)),
        ("trial float", f"{e}/trial", lambda t: t.double()),
        ("step_in_trial -1", f"{e}/step_in_trial", lambda t: torch.full_like(t, -1)),
        ("step_in_trial past the cap", f"{e}/step_in_trial", lambda t: torch.full_like(t, 10**6)),
        ("key missing", f"{e}/key", _DROP),
        ("counter of shape 2", f"{e}/counter", lambda t: torch.cat([t, t])),
        ("s NaN", f"{e}/s", lambda t: torch.full_like(t, float("nan"))),
        ("active an int list", f"{e}/active", [1]),
        ("config missing", f"{e}/config", _DROP),
        ("config a string", f"{e}/config", "x"),
        ("config of another cap", f"{e}/config/cap", lambda c: c + 1),
        ("config variant unknown switch", f"{e}/config/variant", lambda v: {**v, "turbo": True}),
        ("config variant a string", f"{e}/config/variant", "default"),
        ("config variant value_trace 2", f"{e}/config/variant", lambda v: {**v, "value_trace": 2.0}),
        ("slot_variant missing", f"{e}/slot_variant", _DROP),
        ("slot_variant empty", f"{e}/slot_variant", []),
        ("slot_variant [5]", f"{e}/slot_variant", [5]),
        ("slot_variant unknown switch", f"{e}/slot_variant/0", lambda v: {**v, "turbo": 1}),
        ("slot_variant compensation 'yes'", f"{e}/slot_variant/0", lambda v: {**v, "compensation": "yes"}),
    ]


def kernel_mutations(prefix: str) -> list[tuple[str, str, Any]]:
    """(name, path, new value) for a CpuRunner state of one run (the live agent's LiveRun) under `prefix`."""
    k = prefix

    def at(column: int, value):
        def change(t):
            t = t.copy()
            t[:, column] = value
            return t

        return change

    return [
        ("fstate of shape 1x3", f"{k}/fstate", lambda t: np.zeros((1, 3), dtype=t.dtype)),
        ("fstate of shape 5x4", f"{k}/fstate", lambda t: np.zeros((5, 4), dtype=t.dtype)),
        ("fstate as a list", f"{k}/fstate", lambda t: t.tolist()),
        ("position NaN", f"{k}/fstate", lambda t: np.full_like(t, np.nan)),
        ("position outside the maze", f"{k}/fstate", at(0, 1e6)),
        ("position negative", f"{k}/fstate", at(1, -50.0)),
        ("istate an int", f"{k}/istate", 3),
        ("istate float", f"{k}/istate", lambda t: t.astype(np.float64)),
        ("heading 99", f"{k}/istate", at(0, 99)),
        ("heading -1", f"{k}/istate", at(0, -1)),
        ("trial 0", f"{k}/istate", at(2, 0)),
        ("trial 10^9", f"{k}/istate", at(2, 10**9)),
        ("step past the cap", f"{k}/istate", at(3, 10**6)),
        ("key negative", f"{k}/istate", at(5, -1)),
        ("w1 transposed", f"{k}/w1", lambda t: np.ascontiguousarray(t.transpose(0, 2, 1))),
        ("w1 float32", f"{k}/w1", lambda t: t.astype(np.float32)),
        ("w1 as a list", f"{k}/w1", lambda t: t.tolist()),
        ("w1 a string", f"{k}/w1", "weights"),
        ("w1 NaN", f"{k}/w1", lambda t: np.full_like(t, np.nan)),
        ("w1 +inf", f"{k}/w1", lambda t: np.full_like(t, np.inf)),
        ("w1 missing", f"{k}/w1", _DROP),
        ("b2 empty", f"{k}/b2", lambda t: t[:0]),
        ("w2 one more unit", f"{k}/w2", lambda t: np.concatenate([t, t[..., :1]], axis=-1)),
        ("params missing", f"{k}/params", _DROP),
        ("credit_a 7", f"{k}/credit_a", lambda t: np.full_like(t, 7)),
        ("engine 'torch'", f"{k}/engine", "torch"),
        ("specs altered", f"{k}/specs", lambda s: [[*s[0][:2], s[0][2] + 1, s[0][3]]]),
        ("config missing", f"{k}/config", _DROP),
        ("config a string", f"{k}/config", "x"),
        ("config of another cap", f"{k}/config/cap", lambda c: c + 1),
        ("config variant unknown switch", f"{k}/config/variant", lambda v: {**v, "turbo": True}),
        ("config variant a string", f"{k}/config/variant", "default"),
    ]


def agent_mutations() -> list[tuple[str, str, Any]]:
    """The live agent's session checkpoint: its LiveRun runs the CPU kernel (the torch engine's LiveRun
    state is `engine_mutations`' ground, for sessions begun before the kernel)."""
    return [
        *kernel_mutations("live/kernel"),
        ("live missing", "live", _DROP),
        ("live an int", "live", 5),
        ("seed a string", "live/seed", "x"),
        ("seed -1", "live/seed", -1),
        ("run None", "live/run", None),
        ("kernel missing", "live/kernel", _DROP),
        ("format unknown", "live/format", "cpu-kernel/99"),
        ("records = 5", "records", 5),
        ("records a string", "records", "x"),
        ("records [1]", "records", [1]),
        ("records missing", "records", _DROP),
        ("record missing fields", "records/0", lambda r: {"trial": r["trial"]}),
        ("record with an extra field", "records/0", lambda r: {**r, "extra": 1}),
        ("record steps a string", "records/0", lambda r: {**r, "steps": "x"}),
        ("record capped 'no'", "records/0", lambda r: {**r, "capped": "no"}),
        ("records numbered from 2", "records", lambda rs: [{**r, "trial": r["trial"] + 1} for r in rs]),
        ("one record too few", "records", lambda rs: rs[:-1]),
        ("manual_events = 'lots'", "manual_events", "lots"),
        ("manual_events -3", "manual_events", -3),
        ("manual_events 1.5", "manual_events", 1.5),
    ]


def crafted(good_state: dict, good_bytes: bytes, kind: str, mutations, marker: Path) -> list[tuple[str, bytes]]:
    files = [(name, checkpoint.encode(kind, _set(good_state, path, value))) for name, path, value in mutations]
    files += [
        ("another kind", checkpoint.encode("BatchRunner", good_state)),
        ("state a list", _wrap_meta(f'{{"kind": "{kind}", "state": [1, 2]}}')),
    ]
    return files + file_damage(good_bytes) + code_payloads(marker, kind)


# --- the live agent --------------------------------------------------------------------------------------


def agent_table(work: Path, limit: int | None = None) -> list[Outcome]:
    from processes.agent import AgentService
    from processes.router import open_router
    from rig.bus import Bus
    from rig.checkpoint_validation import check_session_state
    from rig.config import build_config
    from rig.session import Session
    from tests.conftest import free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router(build_config({"rig": {"rig_id": "crafted"}, "router": {"listen": endpoint}}))
    settings = work / "settings.toml"
    settings.write_text("[non-social]\n\n[early]\nmagnitude = 2.0\nwindow = [2, 3]\n")

    def config(root: Path):
        return build_config(
            {
                "rig": {"rig_id": "crafted", "connect": endpoint, "session_dir": str(root)},
                "agent": {
                    "cap": 60,
                    "trials": 20,
                    "settings_file": str(settings),
                    "setting": "early",
                    "autostart": False,
                    "pace_seconds": 0.0,
                },
            }
        )

    bus = Bus.connect(endpoint, process="agent", rig_id="crafted", log_to_bus=False)
    try:
        template_root = work / "template"
        service = AgentService(config(template_root), bus)
        service.begin(service.setting)
        while len(service.records) < 3:
            service.step()
        service.close()
        template = service.session.path
        good = template / "checkpoint.bin"
        good_bytes, prev_bytes = good.read_bytes(), (template / "checkpoint.prev.bin").read_bytes()
        good_state = checkpoint.load(good, SESSION_KIND)
        prev_trial = len(checkpoint.load(template / "checkpoint.prev.bin", SESSION_KIND)["records"]) + 1
        marker = work / MARKER_NAME
        files = crafted(good_state, good_bytes, SESSION_KIND, agent_mutations(), marker)
        both_bad = [(f"both files: {name}", data) for name, data in files[:8]]
        outcomes = []
        for name, data in (files + both_bad)[:limit]:
            root = work / f"case{len(outcomes)}"
            shutil.copytree(template_root, root)
            session_dir = root / template.name
            (session_dir / "checkpoint.bin").write_bytes(data)
            if name.startswith("both files"):
                (session_dir / "checkpoint.prev.bin").write_bytes(data)
            outcomes.append(
                _agent_case(
                    name,
                    config(root),
                    bus,
                    session_dir,
                    prev_trial,
                    prev_bytes,
                    marker,
                    AgentService,
                    Session,
                    check_session_state,
                )
            )
        return outcomes
    finally:
        bus.close()
        router.close()


def _agent_case(name, cfg, bus, session_dir, prev_trial, prev_bytes, marker, AgentService, Session, check):
    """Resume, run one more trial, close; `previous_intact`: the good previous file was byte for byte in
    place after the resume, and afterwards every checkpoint of the session is a good one (never the crafted
    file); for a refusal, no checkpoint file of the old session changed."""
    before = {p.name: p.read_bytes() for p in session_dir.glob("checkpoint*")}
    crafted_bytes = before["checkpoint.bin"]
    detail = ""
    try:
        service = AgentService(cfg, bus)
        service.begin(service.setting)
        resumed = service.session.path == session_dir
        start_trial = service.live.trial
        prev_after_resume = (session_dir / "checkpoint.prev.bin").read_bytes()
        done = len(service.records)
        while len(service.records) < done + 1 and not service.live.finished:
            service.step()
        service.close()
    except Exception:  # the bench counts every escape as a traceback: nothing may get out
        return Outcome(name, "traceback", marker.exists(), False, traceback.format_exc(limit=3)[-300:])
    if resumed and start_trial == prev_trial:
        result = "fallback"
        maze, setting = service.maze, service.setting
        from rig.agent.live import live_for_session

        def good(path: Path) -> bool:
            try:
                data = path.read_bytes()
                check(
                    checkpoint.decode(data, SESSION_KIND),
                    lambda: live_for_session(cfg, service.session.info, maze, setting),
                )
                return data != crafted_bytes
            except checkpoint.CheckpointError:
                return False

        files = [session_dir / "checkpoint.bin", session_dir / "checkpoint.prev.bin"]
        intact = prev_after_resume == prev_bytes and all(good(f) for f in files)
    elif resumed:
        result, intact = "accepted", False
        detail = f"resumed at trial {start_trial} from the crafted file"
    else:
        marked = [s.state for s in Session.all_in(session_dir.parent) if s.path == session_dir]
        result = "refused" if marked == ["refused"] else f"new session, old marked {marked}"
        intact = {p.name: p.read_bytes() for p in session_dir.glob("checkpoint*")} == before  # nothing rotated
    return Outcome(name, result, marker.exists(), intact, detail)


# --- earl reproduce --------------------------------------------------------------------------------------

TINY = (
    "[non-social]\n[a]\nmagnitude = 0.5\nwindow = [2, 3]\n[c]\nmagnitude = 2.0\nwindow = [2, 4]\n"
    "learns_social_model = true\n"
)


def reproduce_table(work: Path, limit: int | None = None) -> list[Outcome]:
    from rig.experiment.reproduce import CHECKPOINT_KIND, Reproduction, build_parser, main, protocol_from_args

    settings = work / "tiny.toml"
    settings.write_text(TINY)
    outcomes = []
    for engine in ("cpu", "torch"):

        def args(out: Path) -> list[str]:
            return [
                "--out",
                str(out),
                "--runs",
                "3",
                "--social-runs",
                "2",
                "--trials",
                "6",
                "--cap",
                "150",
                "--slots",
                "4",
                "--seed",
                "5",
                "--settings",
                str(settings),
                "--no-progress",
                "--engine",
                engine,
            ]

        reference = work / f"reference-{engine}"
        assert main(args(reference)) == 0
        expected = sorted((reference / "trials.csv").read_text().splitlines())
        template = work / f"template-{engine}"

        def crash(rows: int) -> None:
            if rows >= 12:
                raise KeyboardInterrupt  # an interrupted run: rows and two checkpoints on disk

        protocol, maze, tiny = protocol_from_args(build_parser().parse_args(args(template)))
        try:
            Reproduction(template, protocol, maze, tiny, checkpoint_seconds=0.0001, progress=False, on_rows=crash).run()
        except KeyboardInterrupt:
            pass
        path = template / "checkpoint.pt"
        good_bytes = path.read_bytes()
        good_state = checkpoint.load(path, CHECKPOINT_KIND)
        marker = work / MARKER_NAME
        files = crafted(good_state, good_bytes, CHECKPOINT_KIND, reproduce_mutations(engine), marker)
        both_bad = [(f"both files: {name}", data) for name, data in files[:3]]
        for name, data in (files + both_bad)[:limit]:
            out = work / f"r{len(outcomes)}"
            shutil.copytree(template, out)
            (out / "checkpoint.pt").write_bytes(data)
            if name.startswith("both files"):
                (out / "checkpoint.prev.pt").write_bytes(data)
            before = {p.name: p.read_bytes() for p in out.glob("checkpoint*")}
            outcome = _reproduce_case(f"{engine}: {name}", main, args(out), out, expected, marker)
            if outcome.result == "refused":  # nothing rotated or overwritten
                outcome.previous_intact = {p.name: p.read_bytes() for p in out.glob("checkpoint*")} == before
            outcomes.append(outcome)
    return outcomes


def reproduce_mutations(engine: str) -> list[tuple[str, str, Any]]:
    common = [
        ("csv_bytes = 'x'", "csv_bytes", "x"),
        ("csv_bytes = -1", "csv_bytes", -1),
        ("csv_bytes = 10^15", "csv_bytes", 10**15),
        ("compute_seconds = 'x'", "compute_seconds", "x"),
        ("compute_seconds NaN", "compute_seconds", float("nan")),
        ("sessions = [1]", "sessions", [1]),
        ("sessions -1", "sessions", -1),
        ("finished 'yes'", "finished", "yes"),
        ("runner = 5", "runner", 5),
        ("runner missing", "runner", _DROP),
        ("trials_done = [1]", "runner/trials_done", [1]),
        ("specs altered", "runner/specs", lambda s: s[:-1]),
    ]
    if engine == "cpu":
        return common + [
            ("w1 float16", "runner/w1", lambda t: t.astype(np.float16)),
            ("w1 float32", "runner/w1", lambda t: t.astype(np.float32)),
            ("w1 one run short", "runner/w1", lambda t: t[:-1]),
            ("w1 NaN", "runner/w1", lambda t: np.full_like(t, np.nan)),
            ("fstate a list", "runner/fstate", lambda t: t.tolist()),
            ("params missing", "runner/params", _DROP),
            ("engine 'torch'", "runner/engine", "torch"),
            ("config of another cap", "runner/config/cap", lambda c: c + 1),
        ]
    return common + [
        ("w1t bfloat16", "runner/engine/w1t", lambda t: t.to(torch.bfloat16)),
        ("slot_spec [99]", "runner/slot_spec", lambda s: [99] * len(s)),
        ("slot_spec a string", "runner/slot_spec", "x"),
        ("next_spec -1", "runner/next_spec", -1),
        ("runs_done 10^6", "runner/runs_done", 10**6),
        ("finished_models bad key", "runner/finished_models", {"x": {}}),
        *[(n, "runner/" + p, v) for n, p, v in engine_mutations("engine")[:12]],
    ]


def _reproduce_case(name: str, main: Callable, argv: list[str], out: Path, expected: list[str], marker: Path):
    stderr = io.StringIO()
    handler = logging.StreamHandler(stderr)
    root = logging.getLogger()
    level, root.level = root.level, logging.WARNING
    root.addHandler(handler)
    real_stderr, sys.stderr = sys.stderr, stderr
    try:
        code = main(argv)
    except BaseException:  # counted: a traceback out of `earl reproduce`
        return Outcome(name, "traceback", marker.exists(), False, traceback.format_exc(limit=3)[-300:])
    finally:
        sys.stderr = real_stderr
        root.removeHandler(handler)
        root.setLevel(level)
    text = stderr.getvalue()
    if "Traceback" in text:
        return Outcome(name, "traceback", marker.exists(), False, text[-300:])
    rows = sorted((out / "trials.csv").read_text().splitlines())
    if code == 0 and "previous checkpoint" in text:
        return Outcome(name, "fallback", marker.exists(), rows == expected)
    if code == 2:
        return Outcome(name, "refused", marker.exists(), True, text.strip().splitlines()[-1][:200])
    return Outcome(name, f"exit {code}", marker.exists(), rows == expected, text[-200:])


# --- report ------------------------------------------------------------------------------------------------


def summarise(title: str, outcomes: list[Outcome]) -> str:
    count = lambda r: sum(o.result == r for o in outcomes)  # noqa: E731
    other = [o for o in outcomes if o.result not in ("fallback", "refused")]
    lines = [
        f"{title}: {len(outcomes)} files: code run {sum(o.code_ran for o in outcomes)}, "
        f"tracebacks {count('traceback')}, fallbacks to the good file {count('fallback')}, "
        f"clean refusals {count('refused')}, other {len(other)}, "
        f"good previous file intact {sum(o.previous_intact for o in outcomes)}/{len(outcomes)}"
    ]
    lines += [f"  {o.result:9s} {o.name}: {o.detail}" for o in other + [o for o in outcomes if not o.previous_intact]]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--only", choices=("agent", "reproduce"))
    parser.add_argument("--limit", type=int, default=None, help="at most N files of each table")
    parser.add_argument("--verbose", action="store_true", help="one line per file")
    args = parser.parse_args()
    logging.basicConfig(level=logging.CRITICAL)
    with tempfile.TemporaryDirectory() as tmp:
        for title, table in (("agent", agent_table), ("reproduce", reproduce_table)):
            if args.only in (None, title):
                (Path(tmp) / title).mkdir()
                outcomes = table(Path(tmp) / title, args.limit)
                print(summarise(title, outcomes))
                if args.verbose:
                    for o in outcomes:
                        print(f"  {o.result:9s} intact={o.previous_intact!s:5s} {o.name}")


if __name__ == "__main__":
    main()
