"""The one table of the rig's processes and their commands, shared by `earl up` and the systemd units.

`earl up` runs `command(spec, ...)` with the venv's console scripts and the user's `--config`/`--set`;
`systemd/earl-<name>.service` runs `command(spec, ...)` with the installed venv and `/etc/earl/earl.toml`.
`python -m rig.launch --write-units systemd/` regenerates the units from this table, and
tests/test_systemd.py checks that the committed units are exactly what it generates.
"""

from __future__ import annotations

import argparse
import importlib.util
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

SYSTEMD_BIN = "/opt/earl/venv/bin"
SYSTEMD_CONFIG = "/etc/earl/earl.toml"
SYSTEMD_STATE = "/var/lib/earl"
SYSTEMD_RIG_ID = "${EARL_RIG_ID}"  # from Environment= / EnvironmentFile= in each unit


@dataclass(frozen=True)
class ProcessSpec:
    name: str  # process name: liveliness token alive/<name>, unit earl-<name>.service, log file
    script: str  # console script (pyproject [project.scripts])
    entry: str  # module:function behind the script
    args: tuple[str, ...] = ()  # fixed arguments; "{rig_id}" is replaced by the rig's id
    takes_config: bool = True  # accepts --config / --set
    on_bus: bool = True  # holds a liveliness token once up
    foreground: bool = False  # the terminal UI: `earl up` runs it attached to the terminal, no unit
    description: str = ""
    # systemd specifics
    groups: tuple[str, ...] = ()  # SupplementaryGroups (device access)
    shares_tmp: bool = False  # needs the real /tmp (the head emulator's pty link lives there)
    writes_state: bool = False  # writes under the state directory (sessions)

    @property
    def module(self) -> str:
        return self.entry.split(":")[0]

    @property
    def unit(self) -> str:
        return f"earl-{self.name}.service"


PROCESSES: tuple[ProcessSpec, ...] = (
    ProcessSpec("router", "earl-router", "processes.router:main", description="EARL rig Zenoh router"),
    ProcessSpec(
        "head-emulator",
        "earl-head-emulator",
        "processes.head_emulator:main",
        args=("--rig-id", "{rig_id}"),
        takes_config=False,
        on_bus=False,
        shares_tmp=True,
        description="EARL head firmware emulator (pseudo-terminal)",
    ),
    # before the agent, so that the recording holds its run from the first step
    ProcessSpec(
        "recorder",
        "earl-recorder",
        "processes.recorder:main",
        writes_state=True,
        description="EARL session recorder (MCAP, optional Foxglove bridge)",
    ),
    ProcessSpec(
        "agent",
        "earl-agent",
        "processes.agent:main",
        writes_state=True,
        description="EARL live agent (grid world and learner)",
    ),
    ProcessSpec(
        "camera",
        "earl-camera",
        "processes.camera:main",
        groups=("video",),
        writes_state=True,
        description="EARL camera and expression recognition",
    ),
    ProcessSpec("emotion", "earl-emotion", "processes.emotion:main", description="EARL emotion model"),
    # the parent of the teaching loop (docs/teaching.md): `earl up` starts it, instead of the emotion
    # process, only when teacher.checkpoint is set
    ProcessSpec("teacher", "earl-teacher", "processes.teacher:main", description="EARL teacher (a parent agent)"),
    ProcessSpec(
        "head",
        "earl-head",
        "processes.head:main",
        groups=("dialout",),
        shares_tmp=True,
        description="EARL robot head driver",
    ),
    ProcessSpec(
        "dashboard",
        "earl-dashboard",
        "processes.dashboard:main",
        foreground=True,
        description="EARL experimenter's dashboard",
    ),
)

SPECS = {spec.name: spec for spec in PROCESSES}


def installed(spec: ProcessSpec) -> bool:
    """Whether the process's module exists in this checkout (others are still being written)."""
    try:
        return importlib.util.find_spec(spec.module) is not None
    except (ImportError, ValueError):
        return False


def command(spec: ProcessSpec, *, bin_dir: str, rig_id: str, config_args: list[str]) -> list[str]:
    args = [a.replace("{rig_id}", rig_id) for a in spec.args]
    return [f"{bin_dir}/{spec.script}", *args, *(config_args if spec.takes_config else [])]


def local_command(spec: ProcessSpec, *, rig_id: str, config_args: list[str]) -> list[str]:
    """The command `earl up` runs: the console script beside this Python, else on PATH, else via -c."""
    bin_dir = Path(sys.executable).parent
    if (bin_dir / spec.script).exists():
        return command(spec, bin_dir=str(bin_dir), rig_id=rig_id, config_args=config_args)
    found = shutil.which(spec.script)
    if found:
        return command(spec, bin_dir=str(Path(found).parent), rig_id=rig_id, config_args=config_args)
    module, func = spec.entry.split(":")
    full = command(spec, bin_dir="", rig_id=rig_id, config_args=config_args)
    return [sys.executable, "-c", f"import sys; from {module} import {func}; sys.exit({func}())", *full[1:]]


def systemd_command(spec: ProcessSpec) -> list[str]:
    return command(spec, bin_dir=SYSTEMD_BIN, rig_id=SYSTEMD_RIG_ID, config_args=["--config", SYSTEMD_CONFIG])


def unit_text(spec: ProcessSpec) -> str:
    after = ["network-online.target"] if spec.name == "router" else ["earl-router.service"]
    if spec.name == "head":
        after.append("earl-head-emulator.service")
    if spec.on_bus and spec.name not in ("router", "recorder"):
        # systemd stops units in the reverse of this order: the recorder after every process it records
        after.append("earl-recorder.service")
    lines = [
        "# Generated by `python -m rig.launch --write-units systemd/` from rig/launch.py; edit that table.",
        "[Unit]",
        f"Description={spec.description}",
        "PartOf=earl-rig.target",
        f"After={' '.join(after)}",
    ]
    if spec.name == "router":
        lines.append("Wants=network-online.target")
    else:
        lines.append("Wants=earl-router.service")
    lines += [
        "StartLimitIntervalSec=120",
        "StartLimitBurst=10",
        "",
        "[Service]",
        "Type=notify",  # rig.service: READY=1 once connected, checked and serving
        "User=earl",
        "Group=earl",
    ]
    if spec.groups:
        lines.append(f"SupplementaryGroups={' '.join(spec.groups)}")
    lines += [
        "Environment=EARL_RIG_ID=rig0 PYTHONUNBUFFERED=1",
        "EnvironmentFile=-/etc/earl/earl.env",
        f"WorkingDirectory={SYSTEMD_STATE}",
        "StateDirectory=earl",
        f"ExecStart={' '.join(systemd_command(spec))}",
        "Restart=on-failure",
        # a dead recorder comes back at once: what it misses meanwhile must come from the publishers' caches
        f"RestartSec={0 if spec.name == 'recorder' else 2}",
        # exit status 2 = bad configuration, 3 = this rig already runs this process: restarting cannot help
        "RestartPreventExitStatus=2 3",
        "TimeoutStartSec=60",
        "TimeoutStopSec=20",  # each process bounds its own stop at 10 s or less (rig.service)
        "KillSignal=SIGTERM",
        # hardening: nothing here needs privileges, the system tree or other users' files
        "NoNewPrivileges=yes",
        "ProtectSystem=strict",
        "ProtectHome=yes",
        "ProtectKernelTunables=yes",
        "ProtectKernelModules=yes",
        "ProtectControlGroups=yes",
        "RestrictSUIDSGID=yes",
        "LockPersonality=yes",
        "RestrictRealtime=yes",
        "RestrictAddressFamilies=AF_UNIX AF_INET AF_INET6 AF_NETLINK",
        "CapabilityBoundingSet=",
    ]
    if spec.writes_state:
        lines.append(f"ReadWritePaths={SYSTEMD_STATE}")
    if spec.shares_tmp:
        lines += [
            "# the head's pty link /tmp/earl-<rig_id>-head must be visible to both head units",
            "PrivateTmp=no",
            "ReadWritePaths=/tmp",
        ]
    else:
        lines.append("PrivateTmp=yes")
    if not spec.groups:
        lines.append("PrivateDevices=yes")  # camera and head need /dev/video* and /dev/tty*
    lines += ["", "[Install]", "WantedBy=earl-rig.target", ""]
    return "\n".join(lines)


def target_text() -> str:
    units = " ".join(spec.unit for spec in PROCESSES if not spec.foreground)
    return "\n".join(
        [
            "# Generated by `python -m rig.launch --write-units systemd/` from rig/launch.py; edit that table.",
            "[Unit]",
            "Description=EARL lab rig (router, agent, camera, emotion, head)",
            f"Wants={units}",
            "After=network-online.target",
            "",
            "[Install]",
            "WantedBy=multi-user.target",
            "",
        ]
    )


def unit_files() -> dict[str, str]:
    files = {spec.unit: unit_text(spec) for spec in PROCESSES if not spec.foreground}
    files["earl-rig.target"] = target_text()
    return files


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m rig.launch", description="the rig's process table")
    parser.add_argument("--write-units", metavar="DIR", help="write the systemd units into DIR")
    args = parser.parse_args(argv)
    if args.write_units:
        out = Path(args.write_units)
        out.mkdir(parents=True, exist_ok=True)
        for name, text in unit_files().items():
            (out / name).write_text(text)
            print(f"wrote {out / name}")
        return 0
    for spec in PROCESSES:
        state = "ok" if installed(spec) else "missing"
        print(f"{spec.name:<14} {state:<8} {' '.join(systemd_command(spec))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
