"""TLS and mTLS on the remote endpoint, access bound to where a client comes from, login on loopback.

Certificates are made here (tests/certs.py). Everything runs on loopback: the "remote" endpoint is a
`tls/127.0.0.1` listener, told apart from the loopback `tcp/` one by its link protocol.
"""

import json
import queue
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import pytest

from processes.router import RouterService, zenoh_config
from rig.bus import Bus, BusError, ClientTLS
from rig.config import ConfigError, build_config
from rig.messages import AgentTrial, encode
from tests.certs import CertificateAuthority
from tests.conftest import free_port, wait_for

ROOT = Path(__file__).resolve().parents[1]
RIG = "tls"
STEP = b'{"schema":"agent.step/1"}'  # content does not matter to the router
WARM_UP_STEP, WARM_UP_TRIAL = b'{"warm-up":"step"}', b'{"warm-up":"trial"}'


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    directory = tmp_path_factory.mktemp("pki")
    ca, other = CertificateAuthority(directory, "rig"), CertificateAuthority(directory, "other")
    analyst = ca.issue("analyst-laptop", server=False)
    intruder = other.issue("intruder", server=False)
    return SimpleNamespace(
        ca=ca,
        other=other,
        server=ca.issue("localhost", server=True),
        analyst=ClientTLS(ca=str(ca.path), certificate=str(analyst.certificate), private_key=str(analyst.private_key)),
        intruder=ClientTLS(
            ca=str(ca.path), certificate=str(intruder.certificate), private_key=str(intruder.private_key)
        ),
        files=analyst,
    )


@pytest.fixture
def rig(tmp_path, pki):
    """`rig(**router_keys)` starts a router with a loopback tcp endpoint and a TLS (mTLS) remote one."""
    routers, buses = [], []
    credentials = tmp_path / "users.txt"
    credentials.write_text("rig:local-secret\nanalyst:read-secret\n")

    def start(remote=True, **router):
        local = f"tcp/127.0.0.1:{free_port()}"
        section = {"listen": local, "credentials_file": str(credentials), **router}
        if remote:
            section.update(
                remote_listen=f"tls/127.0.0.1:{free_port()}",
                tls_certificate=str(pki.server.certificate),
                tls_private_key=str(pki.server.private_key),
                tls_client_ca=str(pki.ca.path),
            )
        cfg = build_config(
            {
                "rig": {"rig_id": RIG, "connect": local, "user": "rig", "credentials_file": str(credentials)},
                "router": section,
            }
        )
        service = RouterService(cfg)
        service.start()
        routers.append(service)

        def connect(endpoint, user, password, tls=None, process="client", **kwargs):
            bus = Bus.connect(
                endpoint, process=process, rig_id=RIG, user=user, password=password, tls=tls, log_to_bus=False, **kwargs
            )
            buses.append(bus)
            return bus

        return SimpleNamespace(
            cfg=cfg, local=local, remote=section.get("remote_listen"), connect=connect, credentials=credentials
        )

    try:
        yield start
    finally:
        for bus in buses:
            bus.close()
        for service in routers:
            service.close()


def delivered(sender: Bus, receiver: Bus, key: str, timeout: float) -> bool:
    """Whether anything `sender` puts on `key` reaches `receiver` within `timeout` seconds."""
    got: queue.Queue = queue.Queue()
    receiver.subscribe_raw(key, lambda k, payload: got.put(payload))
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        sender.put_raw(key, STEP)
        try:
            got.get(timeout=0.1)
            return True
        except queue.Empty:
            pass
    return False


def test_a_local_users_password_over_the_remote_endpoint_gets_nothing(rig, pki):
    r = rig()
    agent = r.connect(r.local, "rig", "local-secret", process="agent")
    analyst = r.connect(r.remote, "analyst", "read-secret", tls=pki.analyst)
    assert delivered(agent, analyst, "agent/step", timeout=10)  # the routes are up: the control
    # the rig's own password, with a valid client certificate, over the remote endpoint: no control ...
    impostor = r.connect(r.remote, "rig", "local-secret", tls=pki.analyst, process="dashboard")
    assert not delivered(impostor, agent, "cmd/experiment", timeout=1)
    assert not delivered(impostor, agent, "cmd/head", timeout=1)
    # ... and no data either; nor may read-only users read through the loopback endpoint
    assert not delivered(agent, impostor, "agent/step", timeout=1)
    local_analyst = r.connect(r.local, "analyst", "read-secret")
    assert not delivered(agent, local_analyst, "agent/step", timeout=1)
    assert delivered(r.connect(r.local, "rig", "local-secret"), agent, "cmd/experiment", timeout=10)


def test_a_tls_client_with_a_certificate_from_another_ca_is_refused(rig, pki):
    r = rig()
    with pytest.raises(BusError, match="TLS certificates"):
        r.connect(r.remote, "analyst", "read-secret", tls=pki.intruder, timeout=1.0)
    with pytest.raises(BusError, match="cannot reach"):  # mTLS: no client certificate at all
        r.connect(r.remote, "analyst", "read-secret", tls=ClientTLS(ca=str(pki.ca.path)), timeout=1.0)
    with pytest.raises(BusError, match="cannot reach"):  # a router whose certificate the client cannot verify
        r.connect(
            r.remote,
            "analyst",
            "read-secret",
            timeout=1.0,
            tls=ClientTLS(
                ca=str(pki.other.path), certificate=pki.analyst.certificate, private_key=pki.analyst.private_key
            ),
        )
    with pytest.raises(BusError, match="cannot reach"):  # the right certificate, the wrong password
        r.connect(r.remote, "analyst", "wrong", tls=pki.analyst, timeout=1.0)
    r.connect(r.remote, "analyst", "read-secret", tls=pki.analyst)


def test_readonly_common_names_pin_the_analysts_certificate(rig, pki):
    r = rig(readonly_common_names=["someone-else"])
    agent = r.connect(r.local, "rig", "local-secret", process="agent")
    analyst = r.connect(r.remote, "analyst", "read-secret", tls=pki.analyst)  # CN analyst-laptop
    control = rig(readonly_common_names=["analyst-laptop"])
    assert delivered(
        control.connect(control.local, "rig", "local-secret"),
        control.connect(control.remote, "analyst", "read-secret", tls=pki.analyst),
        "agent/step",
        timeout=10,
    )
    assert not delivered(agent, analyst, "agent/step", timeout=1)


def test_remote_streams_are_capped_per_session(rig, pki):
    r = rig(remote_max_rate_hz=5.0)
    agent = r.connect(r.local, "rig", "local-secret", process="agent")
    local_view = r.connect(r.local, "rig", "local-secret", process="dashboard")
    analyst = r.connect(r.remote, "analyst", "read-secret", tls=pki.analyst)
    assert delivered(agent, analyst, "agent/step", timeout=10) and delivered(agent, local_view, "agent/step", 10)
    local_got, remote_got = [], []  # raw payloads, appended on Zenoh's threads
    local_view.subscribe_raw("agent/step", lambda k, p: local_got.append(p))
    analyst.subscribe_raw("agent/step", lambda k, p: remote_got.append(p))
    analyst.subscribe_raw("agent/trial", lambda k, p: remote_got.append(p))

    def routed() -> bool:  # a warm-up message reached each new subscription (not counted below)
        agent.put_raw("agent/step", WARM_UP_STEP)
        agent.put_raw("agent/trial", WARM_UP_TRIAL)
        return WARM_UP_STEP in local_got and WARM_UP_STEP in remote_got and WARM_UP_TRIAL in remote_got

    wait_for(routed, 30, "the new subscriptions to be routed", interval=0.05)
    started = time.monotonic()
    for _ in range(200):
        agent.put_raw("agent/step", STEP)
    elapsed = time.monotonic() - started
    trial = encode(
        AgentTrial(
            session="s",
            setting="a",
            run=0,
            trial=1,
            steps=1,
            capped=False,
            env_reward=1.0,
            social_reward=0.0,
            social_events=0,
        )
    )
    agent.put_raw("agent/trial", trial)  # trials are not capped: this marks the end
    received = wait_for(lambda: trial in remote_got and list(remote_got), 10, "the closing trial")
    steps_remote = sum(p == STEP for p in received)
    wait_for(
        lambda: local_got.count(STEP) >= 150,
        10,  # the local view gets (nearly) all of them ...
        lambda: f"150 of the 200 steps on the local view (got {local_got.count(STEP)})",
    )
    assert steps_remote <= 2 + 5.0 * elapsed + 1  # ... the remote session at most 5 a second


def test_loopback_login_without_a_remote_endpoint(rig):
    r = rig(remote=False, require_credentials=True)
    assert "downsampling" not in zenoh_config(r.cfg) and "access_control" in zenoh_config(r.cfg)
    with pytest.raises(BusError, match="cannot reach"):
        r.connect(r.local, None, None, timeout=1.0)
    with pytest.raises(BusError, match="cannot reach"):
        r.connect(r.local, "rig", "wrong", timeout=1.0)
    agent = r.connect(r.local, "rig", "local-secret", process="agent")
    dashboard = r.connect(r.local, "rig", "local-secret", process="dashboard")
    assert delivered(dashboard, agent, "cmd/experiment", timeout=10)
    analyst = r.connect(r.local, "analyst", "read-secret")  # no remote endpoint: read-only users get nothing
    assert not delivered(agent, analyst, "agent/step", timeout=1)


def earl(*args, timeout=60):
    return subprocess.run(
        [sys.executable, "-m", "rig.cli", *args], capture_output=True, text=True, timeout=timeout, cwd=ROOT
    )


def test_client_tools_connect_over_mtls(rig, pki, tmp_path):
    r = rig()
    agent = r.connect(r.local, "rig", "local-secret", process="agent")
    trials = agent.publisher("agent/trial", history=10)
    for n in (1, 2):
        trials.put(
            encode(
                AgentTrial(
                    session="s",
                    setting="a",
                    run=0,
                    trial=n,
                    steps=10 * n,
                    capped=False,
                    env_reward=1.0,
                    social_reward=0.0,
                    social_events=0,
                )
            )
        )
    tls = [
        "--tls-ca",
        str(pki.ca.path),
        "--tls-cert",
        str(pki.files.certificate),
        "--tls-key",
        str(pki.files.private_key),
    ]
    login = ["--connect", r.remote, "--rig-id", RIG, "--user", "analyst", "--credentials", str(r.credentials)]
    status = earl("status", *login, *tls, "--json")
    assert status.returncode == 0 and "agent" in json.loads(status.stdout)["live"], status.stderr
    tail = earl("tail", "agent/trial", "--history", *login, *tls, "--count", "2", "--timeout", "30")
    assert tail.returncode == 0 and tail.stdout.count('"agent.trial/1"') == 2, tail.stderr
    example = subprocess.run(
        [
            sys.executable,
            str(ROOT / "examples" / "remote_learning_curve.py"),
            *login,
            *tls,
            "--count",
            "2",
            "--timeout",
            "30",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert example.returncode == 0 and len(example.stdout.splitlines()) == 3, example.stderr
    # the dashboard takes the same flags: a certificate of another CA is refused before the UI starts
    (tmp_path / "creds").write_text("analyst:read-secret\n")
    dashboard = earl(
        "dashboard",
        "--connect",
        r.remote,
        "--credentials",
        str(tmp_path / "creds"),
        "--set",
        f"rig.rig_id={RIG}",
        "--tls-ca",
        str(pki.ca.path),
        "--tls-cert",
        pki.intruder.certificate,
        "--tls-key",
        pki.intruder.private_key,
    )
    assert dashboard.returncode == 1 and "TLS certificates" in dashboard.stderr
    with pytest.raises(BusError, match="private key"):  # what every tool says for --tls-cert without --tls-key
        ClientTLS(certificate=pki.intruder.certificate)


@pytest.mark.parametrize(
    "router, key",
    [
        ({"remote_listen": "tls/0.0.0.0:7448", "credentials_file": "u"}, "router.tls_certificate"),
        (
            {"remote_listen": "tls/0.0.0.0:7448", "credentials_file": "u", "tls_certificate": "c"},
            "router.tls_private_key",
        ),
        ({"remote_listen": "tcp/0.0.0.0:7448", "credentials_file": "u", "tls_client_ca": "ca"}, "router.tls_client_ca"),
        ({"readonly_common_names": ["x"]}, "router.readonly_common_names"),
        ({"require_credentials": True}, "router.credentials_file"),
        ({"loopback_interfaces": []}, "router.loopback_interfaces"),
    ],
)
def test_tls_and_login_settings_are_checked(router, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        build_config({"router": router})


def test_tls_files_are_checked_at_start(tmp_path):
    credentials = tmp_path / "users.txt"
    credentials.write_text("rig:pw\n")
    cfg = build_config(
        {
            "router": {
                "remote_listen": f"tls/127.0.0.1:{free_port()}",
                "credentials_file": str(credentials),
                "tls_certificate": str(tmp_path / "missing.pem"),
                "tls_private_key": str(tmp_path / "missing.key"),
            }
        }
    )
    with pytest.raises(ConfigError, match="router.tls_certificate"):
        RouterService(cfg).start()


def test_local_users_are_bound_to_the_loopback_interface_in_the_written_config(tmp_path):
    """With a plain tcp remote endpoint the two endpoints differ only by interface: local users must come in
    through loopback (a test on one machine cannot reach the router through another interface)."""
    cfg = build_config(
        {
            "rig": {"rig_id": RIG},
            "router": {"remote_listen": "tcp/0.0.0.0:7448", "credentials_file": str(tmp_path / "u.txt")},
        }
    )
    subjects = {s["id"]: s for s in zenoh_config(cfg)["access_control"]["subjects"]}
    assert subjects["local-users"]["interfaces"] == ["lo"] and subjects["local-users"]["link_protocols"] == ["tcp"]
    assert "interfaces" not in subjects["readonly-users"]
    limits = zenoh_config(cfg).get("downsampling", [])
    assert all("lo" not in rule.get("interfaces", []) for rule in limits)  # local links are never capped
