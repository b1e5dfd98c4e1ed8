"""`earl dashboard` / `earl-dashboard`: the experimenter's terminal UI, a Zenoh client like any process.

Locally it connects to `rig.connect`; from another machine give the router's remote endpoint and
usrpwd credentials, and for a `tls/` endpoint its CA (and this machine's certificate where the router asks
for one): `earl dashboard --connect tls/HOST:7448 --credentials ~/.config/earl/credentials --tls-ca ca.pem`.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys

from rig.bus import Bus, BusError, add_login_arguments, add_tls_arguments, login_from_arguments, tls_from_arguments
from rig.config import ConfigError, add_config_arguments, load_config
from rig.dashboard.app import DashboardApp
from rig.dashboard.link import RigLink
from rig.dashboard.reference import load_reference
from rig.dashboard.state import LiveState, StateLogHandler
from rig.service import watch_parent

log = logging.getLogger("processes.dashboard")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="earl dashboard", description="the experimenter's dashboard")
    add_config_arguments(parser)
    parser.add_argument(
        "--connect", metavar="ENDPOINT", help="router endpoint, e.g. tcp/HOST:7447 (default: rig.connect)"
    )
    add_login_arguments(parser)  # --credentials defaults to dashboard.credentials_file
    add_tls_arguments(parser)
    parser.add_argument("--observer", help="user name offered in the calibration wizard (default: camera.user)")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    # No stderr log handler: Textual draws on the terminal, a log line would tear the screen. Warnings go
    # to the log panel (below); errors before the app starts are printed.
    logging.getLogger().setLevel(logging.WARNING)
    watch_parent(lambda: os.kill(os.getpid(), signal.SIGTERM))  # under `earl up`: end with it
    try:
        config = load_config(args.config, args.set)
        user, password = login_from_arguments(
            args, config, config.dashboard.credentials_file, "dashboard.credentials_file"
        )
    except ConfigError as e:
        print(f"earl dashboard: {e}", file=sys.stderr)
        return 2
    endpoint = args.connect or config.rig.connect
    try:
        bus = Bus.connect(
            endpoint,
            process="dashboard",
            rig_id=config.rig.rig_id,
            user=user,
            password=password,
            tls=tls_from_arguments(args),
            log_to_bus=False,
        )
    except BusError as e:
        print(f"earl dashboard: {e}", file=sys.stderr)
        return 1
    state = LiveState()
    panel_log = StateLogHandler(state)
    logging.getLogger().addHandler(panel_log)
    try:
        link = RigLink(bus, state)
        app = DashboardApp(
            link=link,
            state=state,
            config=config.dashboard,
            setting=config.agent.setting,
            user=args.observer or config.camera.user,
            reference=load_reference(config.dashboard.reference_results),
            handle_signals=True,
        )
        app.run()
        for record in state.snapshot().logs:  # what the panel showed last, for the shell's scrollback
            if record.process == "dashboard":
                print(f"{record.level} {record.logger}: {record.message}", file=sys.stderr)
    finally:
        logging.getLogger().removeHandler(panel_log)
        bus.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
