"""`earl <command>`: one entry point for the rig's tools. Each command lives in its own module with
`main(argv) -> int`; only the chosen one is imported, so `earl status` does not pay for torch."""

from __future__ import annotations

import gc
import importlib
import sys

COMMANDS: dict[str, tuple[str, str]] = {
    # name: (module:function, one-line help)
    "reproduce": ("rig.experiment.reproduce:main", "run the paper's batch protocol and write figures"),
    "gate": ("rig.experiment.gate:main", "check that the live camera path gives the learner what offline runs assume"),
    "plan": ("rig.experiment.plan:main", "plan a study: power against participants N, with virtual participants"),
    "sweep": ("rig.experiment.sweep:main", "run a grid of paired experiments on Ray (local cores or a cluster)"),
    "study": ("rig.study.cli:main", "run a study: participants, consent, conditions, withdrawal, analysis"),
    "up": ("rig.up:main", "start the router and every process (the same commands as the systemd units)"),
    "teach": ("rig.teach.cli:main", "a trained parent agent teaches this rig's agent through its head"),
    "check": ("rig.check:main", "check the whole configuration for every process; print every problem"),
    "stop": ("rig.stop:main", "stop the running rig (started by earl up, by hand or by systemd)"),
    "sessions": ("rig.sessions_cli:main", "list sessions; check or repair one (sessions check|repair DIR)"),
    "status": ("rig.bus_inspect:status_main", "list live processes (Zenoh liveliness)"),
    "tail": ("rig.bus_inspect:tail_main", "print messages on a key as JSON lines"),
    "calibrate": ("rig.recognition.calibrate_cli:main", "calibrate a user's expression prototypes"),
    "recognise": ("rig.recognition.recognise_cli:main", "recognise every frame of a video into a CSV/Parquet table"),
    "dashboard": ("processes.dashboard:main", "open the experimenter's dashboard"),
    "replay": ("rig.recording.cli:replay_main", "publish a session's recording back onto the bus"),
    "export": ("rig.recording.cli:export_main", "write a session's recording as Parquet, one file per key"),
    "recording": ("rig.recording.cli:recording_main", "check a session's recording (recording check SESSION_OR_FILE)"),
}


# Commands whose process has nothing left to clean up but memory once they return: the program freezes the
# garbage collector's objects, so the interpreter's exit does not collect every object that numba, scipy
# and matplotlib made (0.4 s of a 2 s `earl reproduce`). Objects are still freed by reference counting and
# atexit handlers still run; only the __del__ of objects in reference cycles is skipped.
FAST_EXIT = frozenset({"reproduce"})


def usage() -> str:
    lines = ["usage: earl <command> [options]", "", "commands:"]
    lines += [f"  {name:<10} {help_}" for name, (_, help_) in COMMANDS.items()]
    lines += ["", "earl <command> --help shows a command's options."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Run `earl ARGV`; without `argv`, as the program itself (the console script, `python -m rig.cli`),
    from sys.argv and ending with the process."""
    program = argv is None
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(usage())
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"earl: unknown command {name!r}\n\n{usage()}", file=sys.stderr)
        return 2
    module_name, func_name = COMMANDS[name][0].split(":")
    func = getattr(importlib.import_module(module_name), func_name)
    status = int(func(rest) or 0)
    if program and name in FAST_EXIT:
        gc.freeze()
    return status


if __name__ == "__main__":
    sys.exit(main())
