"""The firmware emulators on a real pty, driven by the real host link (pyserial), with fault injection.
Every test that can runs against both device cores: device.py (`Emulator`) and the C one (`CEmulator`)."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import serial

from firmware_protocol.codec import (
    FrameSplitter,
    GetStatus,
    Hello,
    HelloReply,
    ResetReason,
    SetPose,
    SetWatchdog,
    Status,
    decode,
    encode,
)
from firmware_protocol.emulator import CEmulator, Emulator, Faults
from rig.head.link import HeadLink, HeadLinkError
from rig.head.random_poses import drive
from tests.head_checks import N_JOINTS, check_no_wrong_pose
from tests.conftest import wait_for


@pytest.fixture
def link_path(tmp_path) -> Path:
    return tmp_path / "head"


@pytest.fixture(params=["python", "c"])
def make_emulator(request):
    """`make_emulator(link, faults)`: an unstarted emulator of the parametrised core."""
    if request.param == "python":
        return Emulator
    binary = request.getfixturevalue("c_head_binary")
    return lambda *args, **kwargs: CEmulator(*args, **kwargs, binary=binary)


def test_clean_link_applies_every_pose_once(link_path, make_emulator):
    with make_emulator(link_path) as emulator, HeadLink(str(link_path), reply_timeout=0.2) as link:
        sent, acked = drive(link, 50)
        assert acked == sent
        assert check_no_wrong_pose(emulator, sent, acked) == sent
        assert link.stats.retries == 0 and link.stats.bad_frames == 0


FAULTY = [(Faults(corrupt=0.01, seed=1), 200), (Faults(drop=0.01, seed=2), 200)]


@pytest.mark.parametrize("faults, count", FAULTY, ids=["corrupt-1%", "drop-1%"])
def test_faulty_link_never_applies_a_wrong_pose(link_path, make_emulator, faults, count):
    with make_emulator(link_path, faults) as emulator, HeadLink(str(link_path), reply_timeout=0.06, tries=3) as link:
        check_faulty_run(emulator, link, faults, count)


def test_faulty_link_with_delays_never_applies_a_wrong_pose(link_path):
    faults = Faults(corrupt=0.005, drop=0.005, delay_ms=20, seed=3)  # delays: the Python emulator only
    with Emulator(link_path, faults) as emulator, HeadLink(str(link_path), reply_timeout=0.06, tries=3) as link:
        check_faulty_run(emulator, link, faults, 80)


def check_faulty_run(emulator, link: HeadLink, faults: Faults, count: int) -> None:
    sent, acked = drive(link, count, seed=faults.seed)
    check_no_wrong_pose(emulator, sent, acked)
    assert emulator.faults_injected() > 0 and link.stats.retries > 0  # the faults happened and were retried
    assert len(acked) >= 0.9 * len(sent)  # at 1 % per byte, three tries lose about 1 % of commands


def test_delayed_replies_are_retried_and_never_double_applied(link_path):
    # Replies held back longer than the host waits: every command times out at least once.
    with (
        Emulator(link_path, Faults(delay_ms=40, seed=5)) as emulator,
        HeadLink(str(link_path), reply_timeout=0.03, tries=4) as link,
    ):
        sent, acked = drive(link, 20)
        applied = check_no_wrong_pose(emulator, sent, acked)
        assert len(applied) == len(set(applied))
        assert link.stats.retries > 0


# pyserial's reader thread dying on the vanished pty would be an error, not a warning
@pytest.mark.filterwarnings("error::pytest.PytestUnhandledThreadExceptionWarning")
def test_unplug_then_replug_is_recovered_by_reopening(link_path, make_emulator):
    emulator = make_emulator(link_path)
    emulator.start()
    link = HeadLink(str(link_path), reply_timeout=0.1)
    link.open()
    link.request(SetPose((100,) * N_JOINTS, 0))
    emulator.stop()  # the cable is pulled
    assert not link_path.exists()
    with pytest.raises(HeadLinkError, match="lost the head|no reply"):
        link.request(GetStatus())
    with pytest.raises(HeadLinkError, match="cannot open"):
        link.open()
    with make_emulator(link_path) as replugged:
        assert link.open().firmware == replugged.firmware_name
        link.request(SetPose((200,) * N_JOINTS, 0))
        assert replugged.applied_poses()[-1].positions == (200,) * N_JOINTS
    link.close()


def test_watchdog_over_the_pty(link_path, make_emulator):
    with make_emulator(link_path) as emulator, HeadLink(str(link_path)) as link:
        link.request(SetWatchdog(200))
        link.request(SetPose((700,) * N_JOINTS, 0))
        # the host stays silent now
        wait_for(lambda: emulator.applied_poses()[-1].source == "watchdog", timeout=15)
        wait_for(lambda: emulator.positions() == (0,) * N_JOINTS, timeout=15)


def test_no_reply_names_the_port_and_the_tries(link_path, make_emulator):
    with make_emulator(link_path, Faults(drop=1.0, seed=0)):
        link = HeadLink(str(link_path), reply_timeout=0.02, tries=3)
        with pytest.raises(HeadLinkError, match=f"no reply on {link_path} after 3 tries; is the head powered"):
            link.open()
        assert not link.is_open


@pytest.mark.parametrize("impl", ["python", "c"])
def test_command_line_emulator_prints_its_pty_links_it_and_cleans_up(tmp_path, impl, request):
    if impl == "c":
        request.getfixturevalue("c_head_binary")  # built before the clock of this test starts
    link = tmp_path / "earl-x-head"
    proc = subprocess.Popen(
        [sys.executable, "-m", "processes.head_emulator", "--link", str(link), "--impl", impl],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/pts/")
        assert os.readlink(link) == path
        with serial.Serial(str(link), 115200, timeout=2) as port:
            port.write(encode(9, Hello()))
            splitter = FrameSplitter()
            packets = []
            deadline = time.monotonic() + 30
            while not packets and time.monotonic() < deadline:
                packets = splitter.feed(port.read(port.in_waiting or 1))
            reply = decode(packets[0])
            assert reply.seq == 9 and isinstance(reply.message, HelloReply)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
        assert not link.exists() and not link.is_symlink()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_command_line_rejects_bad_fault_rates():
    proc = subprocess.run(
        [sys.executable, "-m", "processes.head_emulator", "--corrupt", "2"], capture_output=True, text=True, timeout=30
    )
    assert proc.returncode == 2 and "corrupt must be in [0, 1]" in proc.stderr


def test_a_firmware_reboot_is_met_with_a_new_handshake(link_path, make_emulator):
    with make_emulator(link_path) as emulator, HeadLink(str(link_path)) as link:
        link.request(SetWatchdog(300))
        link.request(SetPose((300,) * N_JOINTS, 0))
        emulator.reset()  # brown-out: the device forgets the handshake, the port stays
        assert not emulator.state()["ready"] and emulator.state()["watchdog_ms"] == 1000
        link.request(SetPose((400,) * N_JOINTS, 0))  # NOT_READY -> Hello -> SetWatchdog -> the pose again
        assert emulator.state()["ready"] and emulator.state()["watchdog_ms"] == 300  # the session is back
        assert emulator.applied_poses()[-1].positions == (400,) * N_JOINTS
        assert link.stats.failed == 0 and link.stats.rehandshakes == 1
        status = link.request(GetStatus())
        assert isinstance(status, Status)
        assert status.boot_count == 2 and status.reset_reason == ResetReason.BROWN_OUT


def test_command_line_rejects_a_bad_watchdog():
    proc = subprocess.run(
        [sys.executable, "-m", "processes.head_emulator", "--watchdog-ms", "5"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert proc.returncode == 2 and "--watchdog-ms must be in [100, 10000]" in proc.stderr


def test_the_protocol_package_stands_alone_without_the_rig():
    """A firmware author takes firmware_protocol/ alone: importing all of it loads nothing of rig/ or processes/."""
    code = (
        "import sys, pkgutil, importlib, firmware_protocol\n"
        "for m in pkgutil.walk_packages(firmware_protocol.__path__, 'firmware_protocol.'):\n"
        "    importlib.import_module(m.name)\n"
        "print(sorted(n for n in sys.modules if n.split('.')[0] in ('rig', 'processes')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr
