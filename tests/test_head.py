"""The head: SerialHead over the emulator's pty, the head service on the loopback bus, the process itself
over a real router."""

import os
import queue
import signal
import subprocess
import sys
import threading
import time

import pytest

from firmware_protocol.emulator import EmulatedHead, Emulator, Faults
from firmware_protocol.urlhandler.protocol_earlhead import serve
from firmware_protocol.joints import NEUTRAL_MILLI, NEUTRAL_RGB, to_milli
from processes.head import HeadService, pose_for_override
from rig.config import ConfigError, build_config
from rig.head.interface import Head, SerialHead
from rig.head.link import HeadLinkError
from rig.head.pad import EMOTIONS, pad_to_pose
from rig.messages import EmotionState, HeadCommand, HeadState
from tests.conftest import wait_for


def emotion(name: str) -> EmotionState:
    p, a, d = EMOTIONS[name]
    return EmotionState(model="test", pleasure=p, arousal=a, dominance=d)


class States:
    """head/state messages as they arrive; `wait(pred)` returns the first one matching."""

    def __init__(self, bus):
        self.queue: queue.Queue = queue.Queue()
        bus.subscribe("head/state", self.queue.put)

    def wait(self, predicate, timeout=10.0, poke=None) -> HeadState:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if poke is not None:
                poke()  # publish until a late-routed subscriber has seen it
            try:
                state = self.queue.get(timeout=0.1)
            except queue.Empty:
                continue
            if predicate(state):
                return state
        raise AssertionError("no matching head/state in time")


class _NoPose:
    positions = None


def last_host_pose(emulator: Emulator):
    """The last pose the host made the emulator apply (a placeholder with no positions before any)."""
    poses = [a for a in emulator.applied_poses() if a.source == "host"]
    return poses[-1] if poses else _NoPose()


# --- SerialHead ------------------------------------------------------------------------------------------


def test_serial_head_satisfies_the_interface_and_moves(tmp_path):
    link = tmp_path / "head"
    with Emulator(link) as emulator:
        head = SerialHead(str(link), watchdog_s=0.5)
        assert isinstance(head, Head)
        assert "earl-head-emu" in head.connect() and head.connected
        assert emulator.firmware.watchdog_ms == 500
        happy = pad_to_pose(*EMOTIONS["happy"])
        head.move(happy.joints, 0.1)
        head.set_eyes(happy.rgb)
        wait_for(lambda: not head.read().moving, timeout=15)
        reading = head.read()
        assert to_milli(reading.joints) == to_milli(happy.joints) and reading.rgb == happy.rgb
        head.move({"eyes": 3.0}, 0)  # out of range: clamped by the host, never refused by the device
        assert last_host_pose(emulator).positions[0] == 1000
        head.close()
        assert last_host_pose(emulator).positions == NEUTRAL_MILLI
        assert emulator.applied_eyes()[-1].rgb == NEUTRAL_RGB
        assert not head.connected


def test_serial_head_on_a_missing_port_raises_a_typed_error(tmp_path):
    head = SerialHead(str(tmp_path / "nothing"))
    with pytest.raises(HeadLinkError, match="cannot open .*nothing"):
        head.connect()
    head.close()  # harmless when never connected


# --- the service on a real bus ------------------------------------------------------------------------

NO_ROUTER = "tcp/127.0.0.1:1"  # the service tests run on the loopback bus: the config's endpoint is unused


def head_config(router: str, port: str, **head):
    values = {"state_hz": 20.0, "reconnect_seconds": 0.1, "move_seconds": 0.05, **head}
    return build_config({"rig": {"connect": router}, "head": {"port": port, **values}})


@pytest.fixture
def service_factory(loop_factory):
    started = []

    def start(config):
        service = HeadService(config, loop_factory("head"))
        service.start()
        stop = threading.Event()
        thread = threading.Thread(target=service.run, args=(stop,), daemon=True)
        thread.start()
        started.append((stop, thread))
        return service, stop, thread

    yield start
    for stop, thread in started:
        stop.set()
        thread.join(timeout=5)


def test_emotion_drives_the_head_and_stop_goes_to_neutral(tmp_path, loop_factory, service_factory):
    link = tmp_path / "head"
    with Emulator(link) as emulator:
        service, stop, thread = service_factory(head_config(NO_ROUTER, str(link)))
        bus = loop_factory("emotion")
        states = States(bus)
        up = states.wait(lambda s: s.link == "up")
        assert "earl-head-emu" in up.firmware
        afraid = pad_to_pose(*EMOTIONS["afraid"])
        state = states.wait(
            lambda s: s.commanded == afraid.joints and s.measured and to_milli(s.measured) == to_milli(afraid.joints),
            poke=lambda: bus.publish("emotion/state", emotion("afraid")),
        )
        assert state.eye_rgb == afraid.rgb and not state.override
        assert last_host_pose(emulator).positions == to_milli(afraid.joints)
        stop.set()
        thread.join(timeout=5)
        assert not thread.is_alive()
        assert last_host_pose(emulator).positions == NEUTRAL_MILLI  # sent by the host in its finally
        assert emulator.applied_poses()[-1].source == "host"
        states.wait(lambda s: s.link == "down")


def test_override_and_release(tmp_path, loop_factory, service_factory):
    link = tmp_path / "head"
    with Emulator(link) as emulator:
        service_factory(head_config(NO_ROUTER, str(link)))
        bus = loop_factory("dashboard")
        states = States(bus)
        happy = pad_to_pose(*EMOTIONS["happy"])
        states.wait(lambda s: s.commanded == happy.joints, poke=lambda: bus.publish("emotion/state", emotion("happy")))
        override = HeadCommand(action="override", pleasure=-0.5, joints={"lips": -1.0, "nose": 1.0})
        state = states.wait(lambda s: s.override, poke=lambda: bus.publish("cmd/head", override))
        assert state.commanded["lips"] == -1.0
        assert state.commanded["eyes"] == pad_to_pose(-0.5, 0, 0).joints["eyes"]
        wait_for(lambda: last_host_pose(emulator).positions[3] == -1000)
        bored = pad_to_pose(*EMOTIONS["bored"])
        for _ in range(3):  # emotions keep coming while overridden; the override holds
            bus.publish("emotion/state", emotion("bored"))
            held = states.wait(lambda s: True)
            assert held.override and held.commanded == state.commanded
        states.wait(lambda s: not s.override, poke=lambda: bus.publish("cmd/head", HeadCommand(action="release")))
        states.wait(lambda s: s.commanded == bored.joints, poke=lambda: bus.publish("emotion/state", emotion("bored")))


def test_waits_for_a_missing_port_and_recovers_from_an_unplug(tmp_path, loop_factory, service_factory):
    link = tmp_path / "head"
    service, _, thread = service_factory(head_config(NO_ROUTER, str(link)))
    bus = loop_factory("emotion")
    states = States(bus)
    states.wait(lambda s: s.link == "down")  # no emulator yet: the process waits, it does not die
    relaxed = pad_to_pose(*EMOTIONS["relaxed"])
    bus.publish("emotion/state", emotion("relaxed"))
    with Emulator(link) as first:
        states.wait(
            lambda s: s.link == "up" and s.commanded == relaxed.joints,
            poke=lambda: bus.publish("emotion/state", emotion("relaxed")),
        )
        wait_for(lambda: last_host_pose(first).positions == to_milli(relaxed.joints))
    unplugged = states.wait(lambda s: s.link == "down")
    assert unplugged.measured == {}  # nothing is known about a head that is not there
    assert thread.is_alive()
    with Emulator(link) as second:  # plugged back in: same host process, no restart
        states.wait(lambda s: s.link == "up")
        # the new device starts neutral; the service sends the current pose again
        wait_for(
            lambda: any(a.source == "host" and a.positions == to_milli(relaxed.joints) for a in second.applied_poses())
        )


def test_a_noisy_cable_is_survived(tmp_path, loop_factory, service_factory):
    link = tmp_path / "head"
    with Emulator(link, Faults(corrupt=0.01, seed=11)) as emulator:
        service, _, _ = service_factory(head_config(NO_ROUTER, str(link), reply_timeout_seconds=0.05))
        bus = loop_factory("emotion")
        states = States(bus)
        for name in ("happy", "angry", "bored"):
            pose = pad_to_pose(*EMOTIONS[name])
            states.wait(
                lambda s: s.link == "up" and s.measured and to_milli(s.measured) == to_milli(pose.joints),
                poke=lambda: bus.publish("emotion/state", emotion(name)),
            )
        sent = {to_milli(pad_to_pose(*EMOTIONS[n]).joints) for n in ("happy", "angry", "bored")}
        assert {a.positions for a in emulator.applied_poses() if a.source == "host"} <= sent | {NEUTRAL_MILLI}
        assert service.connects == 1  # a lost command is retried next cycle, not taken for an unplug


def test_bad_head_config_names_the_key():
    with pytest.raises(ConfigError, match="head.state_hz"):
        build_config({"head": {"state_hz": 1.0, "watchdog_seconds": 1.0}})
    with pytest.raises(ConfigError, match="head.tries"):
        build_config({"head": {"tries": 0}})


# --- the process --------------------------------------------------------------------------------------------


def start_process(router: str, rig_id: str, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "processes.head",
            "--set",
            f"rig.connect={router}",
            "--set",
            f"rig.rig_id={rig_id}",
            "--set",
            "head.port=emulator",
            "--set",
            "head.reconnect_seconds=0.1",
            *extra,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def test_process_sigterm_sends_neutral_and_a_crash_is_caught_by_the_watchdog(router, bus_factory):
    rig_id = f"headtest{os.getpid()}"
    bus = bus_factory("emotion", rig_id=rig_id)
    states = States(bus)
    with Emulator(f"/tmp/earl-{rig_id}-head") as emulator:  # where head.port = "emulator" looks
        angry = to_milli(pad_to_pose(*EMOTIONS["angry"]).joints)
        for ending in ("sigterm", "sigkill"):
            proc = start_process(router, rig_id, "--set", "head.watchdog_seconds=0.4", "--set", "head.state_hz=10")
            try:
                states.wait(lambda s: s.link == "up", timeout=30)

                def angry_applied() -> bool:
                    bus.publish("emotion/state", emotion("angry"))  # until the process's subscriber is routed
                    return last_host_pose(emulator).positions == angry

                wait_for(angry_applied, timeout=15, interval=0.05)
                if ending == "sigterm":
                    proc.send_signal(signal.SIGTERM)
                    assert proc.wait(timeout=15) == 0
                    # the process's own neutral (the watchdog may fire after it exits: its poses are "watchdog")
                    assert last_host_pose(emulator).positions == NEUTRAL_MILLI
                else:
                    proc.kill()  # the host side crashes: nobody sends neutral but the firmware
                    proc.wait(timeout=15)
                    wait_for(lambda: emulator.applied_poses()[-1].source == "watchdog", timeout=15)
                    wait_for(lambda: emulator.positions() == NEUTRAL_MILLI, timeout=15)
            finally:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()


def test_process_refuses_bad_config_with_the_key():
    proc = subprocess.run(
        [sys.executable, "-m", "processes.head", "--set", "head.tries=0"], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 2 and "head.tries" in proc.stderr


def test_serial_head_over_the_in_process_url_runs_the_firmware():
    emulated = EmulatedHead()
    head = SerialHead(serve(emulated), watchdog_s=0.2)
    with pytest.raises(HeadLinkError, match="closed"):
        head.move({"eyes": 1.0}, 0)
    assert "earl-head-emu" in head.connect()
    assert emulated.state()["watchdog_ms"] == 200
    head.move({"eyes": 2.0, "lips": -0.5}, 0)  # clamped on the host side
    wait_for(lambda: not head.read().moving, timeout=15)
    reading = head.read()
    assert reading.joints["eyes"] == 1.0 and reading.joints["lips"] == -0.5
    head.close()
    assert emulated.applied_poses()[-1].positions == NEUTRAL_MILLI and not head.connected


def test_a_stalled_host_resends_the_pose_after_the_watchdog_fired(tmp_path, loop_factory):
    link = tmp_path / "head"
    with Emulator(link) as emulator:
        config = head_config(NO_ROUTER, str(link), watchdog_seconds=0.2, state_hz=10.0)
        service = HeadService(config, loop_factory("head"))
        service.on_emotion(emotion("happy"))
        happy = to_milli(pad_to_pose(*EMOTIONS["happy"]).joints)
        service.step(time.monotonic())  # connects and sends the pose
        assert last_host_pose(emulator).positions == happy
        # the host stalls (no step) for longer than the watchdog: the firmware goes neutral by itself
        wait_for(lambda: emulator.applied_poses()[-1].source == "watchdog", timeout=15)

        def step_until_happy_again() -> bool:
            service.step(time.monotonic())  # reads the WATCHDOG flag, then sends the pose again
            return emulator.applied_poses()[-1].source == "host" and last_host_pose(emulator).positions == happy

        wait_for(step_until_happy_again, timeout=15, interval=0.05)
        service.shutdown()


def test_override_ignores_non_finite_and_unknown_joints():
    pose = pose_for_override(HeadCommand(action="override", joints={"lips": float("nan"), "tail": 1.0, "eyes": 9}))
    assert pose.joints["lips"] == pad_to_pose(0, 0, 0).joints["lips"]
    assert pose.joints["eyes"] == 1.0 and "tail" not in pose.joints


def test_faults_come_from_counters_so_a_lost_status_loses_nothing():
    from firmware_protocol.codec import Status, StatusFlag
    from rig.head.interface import FaultTracker

    def status(rx_errors=0, limit_refused=0, boot_count=1, flags=StatusFlag.READY):
        return Status(NEUTRAL_MILLI, NEUTRAL_RGB, int(flags), rx_errors, limit_refused, 0, boot_count, 1, 0)

    tracker = FaultTracker()
    assert tracker.faults(status()) == []
    assert tracker.faults(status(rx_errors=2)) == ["rx_errors"]
    # the Status that would have said "limit refused" was lost; the next one still shows the count grew
    assert tracker.faults(status(rx_errors=2, limit_refused=1)) == ["limit_refused"]
    assert tracker.faults(status(rx_errors=2, limit_refused=1)) == []
    assert tracker.faults(status(rx_errors=0xFFFF, limit_refused=1)) == ["rx_errors"]
    assert tracker.faults(status(rx_errors=1, limit_refused=1)) == ["rx_errors"]  # the u16 wrapped
    rebooted = tracker.faults(status(rx_errors=1, boot_count=2, flags=StatusFlag.READY | StatusFlag.WATCHDOG))
    assert rebooted == ["watchdog_neutral", "rebooted", "rx_errors"]  # a new boot's counters start from 0
