"""The firmware's state machine (firmware_protocol.device), driven with explicit times: no sleeping."""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_protocol.codec import (
    Ack, ErrorCode, FrameSplitter, GetStatus, Hello, HelloReply, Nack, SetEyes, SetPose, SetWatchdog,
    Status, StatusFlag, decode, encode,
)
from firmware_protocol.device import WATCHDOG_RETURN_MS, HeadFirmware
from firmware_protocol.joints import JOINTS, NEUTRAL_MILLI, NEUTRAL_RGB

POSE = (1000, -500, 500, 800, -800, 200)


class Host:
    """Talks to a HeadFirmware in memory, one frame at a time."""

    def __init__(self, firmware: HeadFirmware):
        self.fw = firmware
        self.splitter = FrameSplitter()

    def send(self, seq, message, now):
        replies = [decode(p) for p in self.splitter.feed(self.fw.receive(encode(seq, message), now))]
        assert len(replies) == 1
        assert replies[0].seq == seq
        return replies[0].message


@pytest.fixture
def host():
    h = Host(HeadFirmware(watchdog_ms=1000))
    assert isinstance(h.send(0, Hello(), 0.0), HelloReply)
    return h


def test_commands_before_the_handshake_are_refused():
    h = Host(HeadFirmware())
    assert h.send(1, SetPose(POSE, 100), 0.0) == Nack(ErrorCode.NOT_READY)
    assert h.fw.applied == []
    assert h.send(2, Hello(2, 0), 0.0) == Nack(ErrorCode.VERSION_MISMATCH)
    assert h.send(3, SetPose(POSE, 100), 0.0) == Nack(ErrorCode.NOT_READY)
    reply = h.send(4, Hello(1, 7), 0.0)  # a newer minor version is compatible
    assert reply == HelloReply(1, 0, len(JOINTS), h.fw.firmware)
    assert h.send(5, SetPose(POSE, 100), 0.0) == Ack()


def test_limits_are_enforced_on_the_device(host):
    over = (1001,) + POSE[1:]
    assert host.send(1, SetPose(over, 100), 0.0) == Nack(ErrorCode.JOINT_LIMIT)
    assert host.send(2, SetPose((0, -1001, 0, 0, 0, 0), 100), 0.0) == Nack(ErrorCode.JOINT_LIMIT)
    assert host.fw.applied == []
    status = host.send(3, GetStatus(), 0.1)
    assert status.positions == NEUTRAL_MILLI
    assert status.flags & StatusFlag.LIMIT_REFUSED
    assert not host.send(4, GetStatus(), 0.2).flags & StatusFlag.LIMIT_REFUSED  # reported once


def test_bad_values_are_refused(host):
    assert host.send(1, SetPose(POSE, 10_001), 0.0) == Nack(ErrorCode.BAD_VALUE)
    assert host.send(2, SetWatchdog(50), 0.0) == Nack(ErrorCode.BAD_VALUE)
    assert host.send(3, SetWatchdog(20_000), 0.0) == Nack(ErrorCode.BAD_VALUE)
    assert host.fw.watchdog_ms == 1000


def test_a_retry_is_answered_but_not_applied_twice(host):
    first = host.send(7, SetPose(POSE, 100), 0.0)
    again = host.send(7, SetPose(POSE, 100), 0.05)  # the host did not see the ACK and retries
    assert first == again == Ack()
    assert [a.seq for a in host.fw.applied] == [7]
    assert host.send(8, SetPose(POSE, 100), 0.1) == Ack()  # a new seq is a new command
    assert [a.seq for a in host.fw.applied] == [7, 8]


def test_servos_slew_at_most_at_their_speed(host):
    eyes = JOINTS[0]
    target = (1000, 0, 0, 0, 0, 0)
    assert host.send(1, SetPose(target, 0), 0.0) == Ack()  # "as fast as you can"
    assert host.fw.positions(0.1)[0] == round(eyes.max_speed * 0.1)
    assert host.fw.positions(1000 / eyes.max_speed + 0.001)[0] == 1000
    assert host.send(2, SetPose(NEUTRAL_MILLI, 1000), 1.0) == Ack()  # slower than the limit: takes 1 s
    assert host.fw.positions(1.5)[0] == 500
    status = host.send(3, GetStatus(), 1.5)
    assert status.flags & StatusFlag.MOVING and status.positions[0] == 500
    assert not host.send(4, GetStatus(), 2.01).flags & StatusFlag.MOVING


def test_watchdog_returns_to_neutral_when_the_host_goes_quiet(host):
    assert host.send(1, SetPose(POSE, 0), 0.0) == Ack()
    assert host.send(2, SetEyes((255, 0, 0)), 0.0) == Ack()
    for t in (0.5, 1.0, 1.5):  # keep-alives: valid frames feed the watchdog
        host.fw.tick(t)
        assert host.send(10, GetStatus(), t).flags & StatusFlag.WATCHDOG == 0
    host.fw.tick(2.4)
    assert host.fw.applied[-1].source == "host"
    host.fw.tick(2.6)  # 1.1 s of silence
    assert host.fw.applied[-1].source == "watchdog"
    assert host.fw.applied[-1].positions == NEUTRAL_MILLI
    status = host.send(11, GetStatus(), 2.6 + WATCHDOG_RETURN_MS / 1000 + 0.01)
    assert status.positions == NEUTRAL_MILLI and status.rgb == NEUTRAL_RGB
    assert status.flags & StatusFlag.WATCHDOG
    assert host.send(12, SetPose(POSE, 0), 3.5) == Ack()
    assert not host.send(13, GetStatus(), 3.6).flags & StatusFlag.WATCHDOG


def test_corrupt_frames_do_not_feed_the_watchdog(host):
    frame = bytearray(encode(1, GetStatus()))
    frame[2] ^= 0x40
    for t in (0.3, 0.6, 0.9, 1.2):
        replies = [decode(p) for p in host.splitter.feed(host.fw.receive(bytes(frame), t))]
        assert replies and isinstance(replies[0].message, Nack)
    assert host.fw.applied and host.fw.applied[-1].source == "watchdog"
    assert host.fw.rx_errors == 4


def test_host_can_change_the_watchdog(host):
    assert host.send(1, SetWatchdog(200), 0.0) == Ack()
    host.fw.tick(0.15)
    assert host.fw.applied == []
    host.fw.tick(0.25)
    assert host.fw.applied[-1].source == "watchdog"


def test_status_reports_the_last_applied_seq_and_errors(host):
    host.send(41, SetPose(POSE, 0), 0.0)
    host.fw.receive(b"\x05garbage\x00", 0.1)
    status = host.send(42, GetStatus(), 1.0)
    assert isinstance(status, Status)
    assert status.positions == POSE and status.last_seq == 41
    assert status.rx_errors == 1 and status.flags & StatusFlag.RX_ERRORS
    assert status.uptime_ms == 1000


@given(st.lists(st.binary(max_size=80), max_size=20))
@settings(max_examples=300)
def test_random_bytes_never_crash_the_firmware_or_move_it_out_of_limits(chunks):
    fw = HeadFirmware()
    fw.receive(encode(0, Hello()), 0.0)
    for i, chunk in enumerate(chunks):
        fw.receive(chunk, 0.01 * i)
    for applied in fw.applied:
        assert all(j.low <= p <= j.high for p, j in zip(applied.positions, JOINTS))
