"""`earl study`: run a study with participants (docs/study.md).

earl study init FILE               write a study file (and its consent text) to edit
earl study check FILE              check it; every problem names its key and what is allowed
earl study next FILE               enrol the next participant: their pseudonymous id and conditions in order
earl study run FILE ID             consent (before anything is recorded), calibration, their next condition
                                   on the rig (--all: every remaining one); run again to resume
earl study status FILE             participants, conditions, completion
earl study withdraw FILE ID        delete everything of a participant; an audit line without personal data
earl study analyse FILE            paired comparison, mixed-effects model, figures, report
earl study export FILE             one Parquet dataset (pseudonymous, no images) and its codebook
"""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from rig.config import ConfigError


def _study(path: str):
    from rig.study.schema import load_study
    from rig.study.store import StudyStore

    study = load_study(path)
    return study, StudyStore(study)


def cmd_init(args) -> int:
    from rig.study.schema import CONSENT_TEMPLATE, TEMPLATE

    path = Path(args.file)
    if path.exists() and not args.force:
        print(f"earl study init: {path} exists; --force overwrites it", file=sys.stderr)
        return 2
    name = "".join(c if c.isalnum() or c in "-_" else "-" for c in path.stem)[:40] or "study"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(TEMPLATE.format(name=name, file=path))
    consent = path.parent / "consent.txt"
    if not consent.exists():
        consent.write_text(CONSENT_TEMPLATE)
    print(f"wrote {path} and {consent}; edit them, then `earl study check {path}`")
    return 0


def cmd_check(args) -> int:
    from rig.study import assignment

    study, store = _study(args.file)
    unit = assignment.complete_unit(study.design, len(study.conditions))
    print(
        f"study {study.name}: {study.design} design, {len(study.conditions)} conditions "
        f"({', '.join(f'{c.name}={c.setting}' for c in study.conditions)}), {study.participants} participants, "
        f"analysis window trials {study.window[0]}-{study.window[1]}; data in {study.data_dir}"
    )
    if study.participants % unit:
        print(
            f"warning: study.participants ({study.participants}) is not a multiple of {unit} "
            f"({'rows of the balanced Latin square' if study.design == 'within' else 'conditions per block'}): "
            "the last orders will not be balanced"
        )
    if study.design == "within":
        for k, row in enumerate(assignment.schedule(study.design, study.condition_names, study.seed, unit)):
            print(f"  order {k + 1}: {' -> '.join(row)}")
    print("ok")
    return 0


def cmd_next(args) -> int:
    study, store = _study(args.file)
    p = store.enrol()
    print(
        f"{p.id}: {' -> '.join(p.order)}  (slot {p.slot}; write the id, never a name, on the participant's "
        f"sheet; then `earl study run {args.file} {p.id}`)"
    )
    return 0


def cmd_run(args) -> int:
    from rig.study.consent import ConsentError
    from rig.study.runner import Visit

    study, store = _study(args.file)
    visit = Visit(
        study,
        store,
        args.id,
        config=args.config,
        headless=args.headless,
        only=args.only,
        sets=args.set,
        stall_seconds=args.stall_seconds,
        say=lambda line: print(f"earl study: {line}", flush=True),
    )

    def stop(*_):
        visit.stopping.set()

    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, stop)
    try:
        return visit.run(agree=args.consent, face_video=args.face_video, all_conditions=args.all)
    except ConsentError as e:
        print(f"earl study run: {e}", file=sys.stderr)
        return 2


def cmd_status(args) -> int:
    study, store = _study(args.file)
    people = store.participants()
    done = 0
    print(
        f"study {study.name}: {len(people)} of {study.participants} participants active, "
        f"{store.withdrawn_count()} withdrawn"
    )
    print(f"{'id':<6} {'slot':>4}  {'order':<30} progress")
    for p in people:
        states = store.progress(p)
        from rig.study import consent

        record = consent.load(store, p.id)
        complete = all(s.state == "finished" for s in states)
        done += complete
        progress = ", ".join(f"{s.condition} {s.state}" + (f" ({s.trials} trials)" if s.trials else "") for s in states)
        video = "no consent yet" if record is None else ("video kept" if record.face_video else "no video")
        print(
            f"{p.id:<6} {p.slot:>4}  {' -> '.join(p.order):<30} {progress}; {video}"
            + ("  COMPLETE" if complete else "")
        )
    print(f"{done} complete")
    return 0


def cmd_withdraw(args) -> int:
    study, store = _study(args.file)
    if not args.yes:
        if not sys.stdin.isatty():
            print(
                "earl study withdraw: deleting is final: give --yes (or run it on a terminal to be asked)",
                file=sys.stderr,
            )
            return 2
        answer = input(f"delete every file of {args.id}, and every analysis and export of {study.name}? [yes/no] ")
        if answer.strip().lower() not in ("y", "yes"):
            print("nothing deleted")
            return 1
    gone = store.withdraw(args.id)
    print(
        f"{args.id} withdrawn: {gone['files']} files ({gone['bytes']} bytes) deleted, with every analysis and "
        "export (rerun them); the audit log records the withdrawal without the id"
    )
    return 0


def cmd_analyse(args) -> int:
    from rig.study.analysis import analyse

    study, store = _study(args.file)
    out = Path(args.out) if args.out else store.root / "analysis"
    try:
        result = analyse(study, store, out, figures=not args.no_figures)
    except ValueError as e:
        print(f"earl study analyse: {e}", file=sys.stderr)
        return 1
    print((out / "report.md").read_text())
    print(f"written: {out / 'report.md'}, {out / 'summary.json'}" + (", figures" if result.get("figures") else ""))
    return 0


def cmd_export(args) -> int:
    from rig.study.export import export

    study, store = _study(args.file)
    data, book, n = export(study, store, Path(args.out) if args.out else store.root / "exports")
    print(f"wrote {data} ({n} rows) and {book}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="earl study",
        description=__doc__.split("\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="\n".join(__doc__.split("\n")[2:]),
    )
    sub = parser.add_subparsers(dest="command", required=True)

    def command(name, func, help_):
        p = sub.add_parser(name, help=help_)
        p.add_argument("file", help="the study file (TOML)")
        p.set_defaults(func=func)
        return p

    p = command("init", cmd_init, "write a study file to edit")
    p.add_argument("--force", action="store_true", help="overwrite an existing file")
    command("check", cmd_check, "check a study file")
    command("next", cmd_next, "enrol the next participant")
    p = command("run", cmd_run, "run a participant's calibration and next condition")
    p.add_argument("id", help="the participant's pseudonymous id (from `earl study next`)")
    p.add_argument("--consent", choices=("yes", "no"), help="their answer to taking part (else asked)")
    p.add_argument("--face-video", choices=("yes", "no"), help="whether their face video may be kept (else asked)")
    p.add_argument("--all", action="store_true", help="run every remaining condition (breaks are announced only)")
    p.add_argument("--headless", action="store_true", help="no dashboard (simulated participants, scripts)")
    p.add_argument("--only", metavar="NAMES", help="earl up --only: the processes to run (the router always)")
    p.add_argument("--config", metavar="FILE", help="your rig config under the study's (default as earl up)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="a further rig config override (ports, rig id)",
    )
    p.add_argument(
        "--stall-seconds",
        type=float,
        default=0.0,
        metavar="S",
        help="stop the rig when no trial finishes for S seconds (0: never; for scripted runs)",
    )
    command("status", cmd_status, "participants, conditions, completion")
    p = command("withdraw", cmd_withdraw, "delete everything of a participant")
    p.add_argument("id", help="the participant's pseudonymous id")
    p.add_argument("--yes", action="store_true", help="do not ask (deleting is final)")
    p = command("analyse", cmd_analyse, "analyse the finished participants")
    p.add_argument("--out", metavar="DIR", help="where the report and figures go (default <data_dir>/analysis)")
    p.add_argument("--no-figures", action="store_true", help="only the report and summary.json")
    p = command("export", cmd_export, "write the sharing dataset and its codebook")
    p.add_argument("--out", metavar="DIR", help="default <data_dir>/exports")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from rig.study.store import StudyStoreError

    try:
        return args.func(args)
    except ConfigError as e:
        for problem in e.problems:
            print(f"earl study {args.command}: {problem}", file=sys.stderr)
        return 2
    except StudyStoreError as e:
        print(f"earl study {args.command}: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
