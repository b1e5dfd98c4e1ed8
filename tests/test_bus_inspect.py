"""`earl status` and `earl tail` against a real router."""

import json
import threading

from processes.router import RouterService
from rig.config import build_config
from rig.bus_inspect import expected_processes, status_main, tail_main
from rig.messages import AgentTrial, FeedbackCommand, encode


def trial(n: int) -> AgentTrial:
    return AgentTrial(
        session="s",
        setting="a",
        run=0,
        trial=n,
        steps=50 + n,
        capped=False,
        env_reward=10.0,
        social_reward=0.0,
        social_events=0,
    )


def test_status_lists_live_processes(bus_factory, router, capsys):
    bus_factory("camera")
    bus_factory("agent")
    assert status_main(["--connect", router, "--json"]) == 0
    assert {"camera", "agent"} <= set(json.loads(capsys.readouterr().out)["live"])
    assert status_main(["--connect", router, "--rig-id", "elsewhere", "--timeout", "0.5"]) == 0
    out = capsys.readouterr().out
    assert f"0 of {len(expected_processes())} expected process(es) live" in out
    assert all(f"{name} " in out and "MISSING" in out for name in ("router", "agent", "head"))


def test_status_lists_the_router_service_as_live(port, capsys):
    # The router's own token must carry the session segment `earl status` counts (alive/<name>/<zid>):
    # without it every healthy rig read "router MISSING".
    endpoint = f"tcp/127.0.0.1:{port}"
    service = RouterService(build_config({"router": {"listen": endpoint}}))
    service.start()
    try:
        assert status_main(["--connect", endpoint, "--json"]) == 0
        got = json.loads(capsys.readouterr().out)
        assert got["live"].get("router") == 1 and "router" not in got["missing"], got
    finally:
        service.close()


def test_tail_prints_json_lines_with_history(bus_factory, router, capsys):
    agent = bus_factory("agent")
    pub = agent.publisher("agent/trial", history=20)
    for n in range(1, 4):
        pub.put(encode(trial(n)))
    assert tail_main(["agent/trial", "--connect", router, "--history", "--count", "3", "--timeout", "10"]) == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert sorted(line["message"]["trial"] for line in lines) == [1, 2, 3]
    assert all(line["key"] == "agent/trial" for line in lines)


def test_tail_wildcards_raw_payloads_and_timeout(bus_factory, router, capsys):
    sender = bus_factory("dashboard")
    stop = threading.Event()

    def publish():
        while not stop.wait(0.05):
            sender.publish("cmd/feedback", FeedbackCommand(expression="happy"))
            sender.put_raw("cmd/experiment", b"not json")

    thread = threading.Thread(target=publish, daemon=True)
    thread.start()
    try:
        assert tail_main(["cmd/*", "--connect", router, "--count", "6", "--timeout", "10"]) == 0
    finally:
        stop.set()
        thread.join()
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    keys = {line["key"] for line in lines}
    assert keys <= {"cmd/feedback", "cmd/experiment"}
    assert any(line.get("raw") == "not json" for line in lines) or keys == {"cmd/feedback"}
    assert any(line.get("message", {}).get("expression") == "happy" for line in lines)
    # nothing arrives: it gives up after the timeout and says so
    assert tail_main(["head/state", "--connect", router, "--count", "1", "--timeout", "0.5"]) == 1
    assert "got 0 of 1" in capsys.readouterr().err


def test_tail_accepts_the_prefix_and_warns_on_an_unknown_key(bus_factory, router, capsys):
    agent = bus_factory("agent")
    pub = agent.publisher("agent/trial", history=5)
    pub.put(encode(trial(1)))
    assert (
        tail_main(["earl/rig0/agent/trial", "--connect", router, "--history", "--count", "1", "--timeout", "10"]) == 0
    )
    out = capsys.readouterr()
    assert json.loads(out.out)["key"] == "agent/trial" and out.err == ""
    assert tail_main(["agent/stpe", "--connect", router, "--timeout", "0.2"]) == 0
    assert "no schema knows the key 'agent/stpe'; did you mean agent/step" in capsys.readouterr().err
    for known in ("face/*", "**", "log/camera", "ack/agent", "camera/preview"):
        assert tail_main([known, "--connect", router, "--timeout", "0.1"]) == 0
        assert "no schema knows" not in capsys.readouterr().err, known


def test_status_shows_missing_and_duplicated_processes(bus_factory, router, capsys):
    bus_factory("camera")
    bus_factory("camera")
    bus_factory("agent")
    assert status_main(["--connect", router, "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["live"]["camera"] == 2 and got["live"]["agent"] == 1
    assert got["duplicated"] == ["camera"] and {"router", "emotion", "head"} <= set(got["missing"])
    assert status_main(["--connect", router]) == 0
    text = capsys.readouterr().out
    assert "camera         DUPLICATED: 2 sessions" in text and "head           MISSING" in text


def test_no_router_is_said_without_zenohs_source_path(port, capsys):
    assert status_main(["--connect", f"tcp/127.0.0.1:{port}", "--timeout", "0.5"]) == 1
    err = capsys.readouterr().err
    assert f"cannot reach the rig's router at tcp/127.0.0.1:{port}" in err and "is `earl-router` running" in err
    assert ".rs:" not in err and ".cargo" not in err, err
