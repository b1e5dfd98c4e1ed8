"""earl-router: its written Zenoh config works on its own (as `zenohd -c FILE` would read it)."""

import json
import subprocess
import sys

import pytest
import zenoh

from processes.router import RouterService, zenoh_config
from rig.bus import Bus
from rig.config import ConfigError, build_config
from tests.conftest import free_port, wait_for


def run_router(*args, timeout=60):
    return subprocess.run(
        [sys.executable, "-m", "processes.router", *args], capture_output=True, text=True, timeout=timeout
    )


def test_print_config_is_the_effective_config():
    port = free_port()
    out = run_router("--print-config", "--set", f"router.listen=tcp/127.0.0.1:{port}")
    assert out.returncode == 0, out.stderr
    conf = json.loads(out.stdout)
    assert conf["mode"] == "router" and conf["listen"]["endpoints"] == [f"tcp/127.0.0.1:{port}"]
    assert "access_control" not in conf and "transport" not in conf  # loopback only: nothing to guard


def test_written_config_opens_a_working_router(tmp_path):
    """The file from --write-config, loaded the way zenohd loads `-c FILE`, is a working secured router."""
    credentials = tmp_path / "users.txt"
    credentials.write_text("rig:pw1\nanalyst:pw2\n")
    local, remote = f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    path = tmp_path / "zenohd.json5"
    out = run_router(
        "--write-config",
        str(path),
        "--set",
        f"router.listen={local}",
        "--set",
        f"router.remote_listen={remote}",
        "--set",
        f"router.credentials_file={credentials}",
    )
    assert out.returncode == 0, out.stderr
    conf = json.loads(path.read_text())
    assert conf["transport"]["auth"]["usrpwd"]["dictionary_file"] == str(credentials.resolve())
    assert conf["access_control"]["default_permission"] == "deny"
    session = zenoh.open(zenoh.Config.from_file(str(path)))
    try:
        with (
            Bus.connect(local, process="agent", user="rig", password="pw1", log_to_bus=False) as agent,
            Bus.connect(remote, process="analysis", user="analyst", password="pw2", log_to_bus=False) as analyst,
        ):
            # the analyst sees the rig's processes (alive() answers with the tokens it has seen so far, its
            # own at once: the agent's reaches a new session a moment later) ...
            wait_for(lambda: "agent" in analyst.alive(), 30, "the agent's token to reach the analyst")
            assert "analysis" not in agent.alive()  # ... but cannot announce itself to it
    finally:
        session.close()


def test_router_process_announces_itself_and_stops_on_sigterm(spawn):
    port = free_port()
    proc = spawn.start(
        "router",
        ["-m", "processes.router", "--set", f"router.listen=tcp/127.0.0.1:{port}", "--set", "rig.rig_id=routertest"],
    )
    bus = None
    for _ in range(100):
        try:
            bus = Bus.connect(
                f"tcp/127.0.0.1:{port}", process="probe", rig_id="routertest", log_to_bus=False, timeout=0.5
            )
            break
        except Exception:
            assert proc.poll() is None, proc.log_path.read_text()
    assert bus is not None
    try:
        # the token is declared just after the listener opens: allow a moment
        wait_for(lambda: "router" in bus.alive(timeout=0.5), 30, "the router's liveliness token")
    finally:
        bus.close()
    proc.terminate()
    assert proc.wait(timeout=20) == 0


@pytest.mark.parametrize(
    "section, message",
    [
        ({"remote_listen": "tcp/0.0.0.0:7448"}, "router.credentials_file"),
        ({"listen": "tcp/0.0.0.0:7447"}, "router.listen"),
        ({"readonly_users": ["rig"], "local_users": ["rig"]}, "router.readonly_users"),
    ],
)
def test_bad_router_config_names_the_key(section, message):
    with pytest.raises(ConfigError, match=message):
        build_config({"router": section})


def test_credentials_without_a_local_user_are_refused(tmp_path):
    credentials = tmp_path / "users.txt"
    credentials.write_text("analyst:pw\n")
    cfg = build_config(
        {
            "router": {
                "listen": f"tcp/127.0.0.1:{free_port()}",
                "remote_listen": f"tcp/127.0.0.1:{free_port()}",
                "credentials_file": str(credentials),
            }
        }
    )
    with pytest.raises(ConfigError, match="router.local_users"):
        RouterService(cfg).start()
    assert zenoh_config(cfg)["access_control"]["subjects"][0]["usernames"] == ["rig"]
