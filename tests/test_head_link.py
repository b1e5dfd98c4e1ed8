"""HeadLink at the port level, without a pty: the firmware model behind `earlhead://` (pyserial's URL
handlers), with the same fault injection as the pty emulator. Retries, resync and reboots are tested
here; tests/test_emulator.py runs the pty and the C core."""

import queue

import pytest
import serial

from firmware_protocol.codec import (
    DELIMITER,
    MAX_PACKET,
    Ack,
    DecodeError,
    ErrorCode,
    GetStatus,
    Packet,
    SetPose,
    SetWatchdog,
    Status,
    encode,
)
from firmware_protocol.emulator import EmulatedHead, Faults
from firmware_protocol.urlhandler.protocol_earlhead import serve
from rig.head.link import HeadLink, HeadLinkError, ReplyPacketizer
from rig.head.random_poses import drive
from tests.head_checks import N_JOINTS, check_no_wrong_pose


def test_clean_link_applies_every_pose_once():
    head = EmulatedHead()
    with HeadLink(serve(head), reply_timeout=0.5) as link:
        sent, acked = drive(link, 50)
    assert acked == sent
    assert check_no_wrong_pose(head, sent, acked) == sent
    assert link.stats.retries == 0 and link.stats.bad_frames == 0


@pytest.mark.parametrize(
    "faults",
    [Faults(corrupt=0.01, seed=11), Faults(drop=0.01, seed=12), Faults(corrupt=0.01, drop=0.01, seed=13)],
    ids=["corrupt", "drop", "both"],
)
def test_faulty_line_is_retried_and_never_applies_a_wrong_pose(faults):
    head = EmulatedHead(faults)
    with HeadLink(serve(head), reply_timeout=0.03, tries=4) as link:
        sent, acked = drive(link, 120, seed=faults.seed)
    applied = check_no_wrong_pose(head, sent, acked)
    assert len(applied) == len(set(applied))  # a retried pose is answered from memory, not applied again
    assert head.faults_injected() > 0 and link.stats.retries > 0
    assert len(acked) >= 0.9 * len(sent)


@pytest.mark.parametrize("noise", [b"\x05\x80\x05", b"\x55" * (4 * MAX_PACKET)], ids=["half-frame", "long-run"])
def test_noise_on_the_line_is_resynchronised_by_the_next_request(noise):
    head = EmulatedHead()
    url = serve(head)
    with HeadLink(url, reply_timeout=0.5) as link, serial.serial_for_url(url) as line:
        line.write(noise)  # no delimiter: the device holds it as the start of a frame
        link.request(SetPose((250,) * N_JOINTS, 0))  # its leading 0x00 ends the noise, refused as BAD_FRAME
        assert head.state()["rx_errors"] == 1
        assert [a.positions for a in head.applied_poses()] == [(250,) * N_JOINTS]  # once, despite the resend
        assert link.stats.retries == 1 and link.stats.failed == 0  # the BAD_FRAME Nack made it resend at once


def test_reply_packetizer_cuts_a_run_without_delimiter():
    replies: queue.Queue = queue.Queue()
    packets = ReplyPacketizer(HeadLink("earlhead://unused"), replies)
    for _ in range(100):
        packets.data_received(b"\x55" * 1000)  # 100 kB of line noise, no delimiter
    packets.data_received(DELIMITER + encode(7, Ack()))
    cut = replies.get_nowait()
    assert isinstance(cut, DecodeError) and cut.code == ErrorCode.BAD_FRAME
    assert replies.get_nowait() == Packet(7, Ack()) and replies.empty()


def test_a_reboot_is_met_with_a_new_handshake_and_the_session_restored():
    head = EmulatedHead()
    with HeadLink(serve(head), reply_timeout=0.5) as link:
        link.request(SetWatchdog(300))
        head.reset()
        link.request(SetPose((400,) * N_JOINTS, 0))  # NOT_READY -> Hello -> SetWatchdog -> the pose again
        assert head.state()["ready"] and head.state()["watchdog_ms"] == 300
        assert link.stats.rehandshakes == 1 and link.stats.failed == 0
        status = link.request(GetStatus())
    assert isinstance(status, Status) and status.boot_count == 2


def test_a_silent_device_names_the_port_and_the_tries():
    url = serve(EmulatedHead(Faults(drop=1.0, seed=0)))
    link = HeadLink(url, reply_timeout=0.02, tries=3)
    with pytest.raises(HeadLinkError, match=f"no reply on {url} after 3 tries"):
        link.open()
    assert not link.is_open


def test_an_unknown_head_url_cannot_be_opened():
    with pytest.raises(HeadLinkError, match="cannot open earlhead://nobody"):
        HeadLink("earlhead://nobody").open()


def test_delays_are_refused_rather_than_ignored():
    with pytest.raises(ValueError, match="not delays"):
        serve(EmulatedHead(Faults(delay_ms=5)))
