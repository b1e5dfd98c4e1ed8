"""The dashboard's screenshot (docs/dashboard.svg) from the live rig, not from test data.

    .venv/bin/python bench/dashboard_screenshot.py --out docs/dashboard.svg [--setting a] [--size 150x45]

Starts `earl up --headless` on a free loopback port with its own rig id and session directory (router,
synthetic face filmed by the camera process, emotion model, emulated head, a run of `--setting`), connects
the real dashboard app to it, waits until the agent is paced in the social cell during the critical window
with every panel filled, and saves Textual's SVG of that screen. Stops the rig (SIGINT, as Ctrl-C) after.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rig.bus import Bus, BusError
from rig.config import DashboardSection
from rig.dashboard.app import DashboardApp
from rig.dashboard.link import RigLink
from rig.dashboard.state import LiveState

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def connect(endpoint: str, rig_id: str, up: subprocess.Popen, timeout: float) -> Bus:
    deadline = time.monotonic() + timeout
    while True:
        if up.poll() is not None:
            raise SystemExit(f"earl up exited with {up.returncode}")
        try:
            return Bus.connect(endpoint, process="dashboard", rig_id=rig_id, log_to_bus=False)
        except BusError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.5)


def ready(app: DashboardApp) -> bool:
    """A paced step inside the window, and every panel has something to show."""
    snap = app.state.snapshot()
    step = snap.step.value if snap.step else None
    return (
        step is not None
        and step.paced
        and len(snap.curve) >= 12
        and snap.expression is not None
        and snap.preview is not None
        and snap.emotion is not None
        and snap.head is not None
        and {"agent", "camera", "emotion", "head"} <= snap.alive
    )


async def shoot(bus: Bus, out: Path, size: tuple[int, int], timeout: float) -> None:
    state = LiveState()
    app = DashboardApp(link=RigLink(bus, state), state=state, config=DashboardSection(), setting="a", user="default")
    async with app.run_test(size=size) as pilot:
        deadline = time.monotonic() + timeout
        while not ready(app):
            if time.monotonic() > deadline:
                raise SystemExit("the rig never showed a paced step with every panel filled")
            await pilot.pause(0.1)
        await pilot.pause(0.3)  # the last redraw lands
        app.save_screenshot(filename=out.name, path=str(out.parent))
    print(f"wrote {out} ({size[0]}x{size[1]}, trial {state.snapshot().status.value.trial})")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "dashboard.svg")
    parser.add_argument("--setting", default="a")
    parser.add_argument("--size", default="150x45", help="columns x lines (default 150x45)")
    parser.add_argument("--timeout", type=float, default=600.0, help="seconds to wait for the moment")
    args = parser.parse_args(argv)
    width, height = (int(v) for v in args.size.split("x"))
    port, rig_id = free_port(), f"shot{os.getpid()}"
    endpoint = f"tcp/127.0.0.1:{port}"
    with tempfile.TemporaryDirectory() as tmp:
        overrides = [
            f"rig.rig_id={rig_id}",
            f"rig.connect={endpoint}",
            f"router.listen={endpoint}",
            f"rig.session_dir={tmp}/sessions",
            f"agent.setting={args.setting}",
        ]
        up = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "rig.cli",
                "up",
                "--headless",
                "--log-dir",
                f"{tmp}/logs",
                *(a for o in overrides for a in ("--set", o)),
            ],
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )
        try:
            bus = connect(endpoint, rig_id, up, timeout=60)
            try:
                asyncio.run(shoot(bus, args.out.resolve(), (width, height), args.timeout))
            finally:
                bus.close()
        finally:
            up.send_signal(signal.SIGINT)
            try:
                up.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(up.pid, signal.SIGKILL)
    return 0


if __name__ == "__main__":
    sys.exit(main())
