"""The firmware's state machine, both implementations (firmware_protocol/device.py and the C core in
firmware_protocol/c) on the same data: the vectors of firmware_protocol/vectors/device.json, then the
two fed the same random streams, which must give the same bytes back."""

import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_protocol.codec import (
    ALL_TYPES,
    ErrorCode,
    GetStatus,
    Hello,
    ResetReason,
    SetEyes,
    SetPose,
    SetWatchdog,
    StatusFlag,
    decode,
    encode,
)
from firmware_protocol.device import DEFAULT_WATCHDOG_MS, HeadFirmware
from firmware_protocol.emulator import EmulatedHead
from firmware_protocol.joints import JOINTS
from firmware_protocol.vectors import make_vectors
from firmware_protocol.vectors.run import VECTORS, CDevice, PyDevice, load_cases, run_case

CASES = load_cases()


@pytest.fixture(params=["python", "c"])
def device(request):
    impl = PyDevice() if request.param == "python" else CDevice(request.getfixturevalue("c_head_binary"))
    yield impl
    impl.close()


def test_the_vectors_are_what_make_vectors_writes():
    assert VECTORS.read_text() == make_vectors.render(make_vectors.device_vectors()), (
        "device.json is stale: python -m firmware_protocol.vectors.make_vectors"
    )
    frames = VECTORS.with_name("frames.json")
    assert frames.read_text() == make_vectors.render(make_vectors.frame_vectors())


def test_every_case_passes(device):
    failures = [f for case in CASES for f in run_case(device, case)]
    assert failures == []


def test_a_wrong_expectation_is_caught(device):
    """The runner itself can fail: a case whose expected reply is off by one byte."""
    case = dict(CASES[0], steps=[dict(CASES[0]["steps"][1])])
    case["steps"][0]["expect"] = case["steps"][0]["expect"][:-4] + "ff00"
    assert len(run_case(device, case)) == 1


def random_stream(rng: random.Random, chunks: int) -> list[tuple[int, bytes]]:
    """Valid requests, mutated requests, garbage and delimiters, at random times: (at_ms, bytes)."""
    requests = [
        Hello(),
        GetStatus(),
        SetEyes((1, 2, 3)),
        SetWatchdog(100),
        SetWatchdog(5),
        SetPose((0, 0, 0, 0, 0, 0), 0),
        SetPose((1001, 0, 0, 0, 0, 0), 0),
        SetPose((500, -500, 0, 0, 0, 0), 20_000),
    ]
    stream, now = [], 0
    for _ in range(chunks):
        now += rng.choice((0, 1, 3, 10, 40, 300))
        frame = bytearray(b"\x00" + encode(rng.randrange(4), rng.choice(requests)))
        if rng.random() < 0.3:
            frame[rng.randrange(len(frame))] ^= 1 << rng.randrange(8)
        if rng.random() < 0.2:
            frame = bytearray(rng.randbytes(rng.randrange(90)))
        if rng.random() < 0.2:
            frame = frame[: rng.randrange(len(frame) + 1)]
        pose = tuple(rng.randint(-1000, 1000) for _ in JOINTS)
        if rng.random() < 0.2:
            frame = bytearray(b"\x00" + encode(rng.randrange(256), SetPose(pose, rng.randrange(600))))
        stream.append((now, bytes(frame)))
    return stream


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_python_and_c_answer_the_same_random_stream_byte_for_byte(c_head_binary, seed):
    python, c = PyDevice(), CDevice(c_head_binary)
    try:
        for impl in (python, c):
            impl.boot(0, 1000, 1, 1, "same")
        for at_ms, data in random_stream(random.Random(seed), 1500):
            got_py, events_py = python.send(at_ms, data)
            got_c, events_c = c.send(at_ms, data)
            assert got_py == got_c, f"at {at_ms} ms, after {data.hex()}"
            assert sorted(map(str, events_py)) == sorted(map(str, events_c))
        assert python.state(at_ms) == c.state(at_ms)
    finally:
        c.close()


@given(st.lists(st.binary(max_size=80), max_size=20))
@settings(max_examples=300)
def test_random_bytes_never_crash_the_firmware_or_move_it_out_of_limits(chunks):
    fw = HeadFirmware()
    fw.receive(encode(0, Hello()), 0)
    for i, chunk in enumerate(chunks):
        fw.receive(chunk, 10 * i)
    for applied in fw.applied:
        assert all(j.low <= p <= j.high for p, j in zip(applied.positions, JOINTS))


# --- SPEC.md section 0: every change from 1.0 that the body makes, and the facts it states -------------


def section_0() -> str:
    text = (VECTORS.parents[1] / "SPEC.md").read_text()
    return " ".join(text.split("## 0.")[1].split("## 1.")[0].split())


@pytest.mark.parametrize(
    "change",
    [
        "move_ms = max(D, need[0..5])",
        "BAD_FRAME always carries seq 0",
        "BAD_VALUE before JOINT_LIMIT",
        "An accepted Hello restores the boot watchdog period on the device",
        "The watchdog firing forgets the remembered command",
        "a refused one no longer clears it",
        "are one clock",
        "reports `boot_count` 1 and `reset_reason` POWER_ON",
    ],
)
def test_spec_section_0_names_each_change_from_1_0(change):
    assert change in section_0()


def replies(firmware: HeadFirmware, now: int, *messages) -> list:
    out = []
    for seq, message in enumerate(messages, start=1):
        data = firmware.receive(b"\x00" + encode(seq, message) + b"\x00", now)
        out += [decode(p, ALL_TYPES).message for p in data.split(b"\x00") if p]
    return out


def test_what_section_0_states_holds_on_the_device_model():
    firmware = HeadFirmware(now_ms=5_000)
    replies(firmware, 5_000, Hello(), SetWatchdog(3000))
    assert firmware.watchdog_ms == 3000
    replies(firmware, 5_010, Hello())
    assert firmware.watchdog_ms == DEFAULT_WATCHDOG_MS  # an accepted Hello restores the boot period
    (both_bad,) = replies(firmware, 5_020, SetPose((1001, 0, 0, 0, 0, 0), 20_000))
    assert both_bad.code == ErrorCode.BAD_VALUE  # BAD_VALUE before JOINT_LIMIT
    replies(firmware, 6_000, SetPose((500, 0, 0, 0, 0, 0), 1000))  # a move of 1000 ms from uptime 1000
    (moving,) = replies(firmware, 6_999, GetStatus())
    (arrived,) = replies(firmware, 7_000, GetStatus())
    assert moving.uptime_ms == 1_999 and moving.flags & StatusFlag.MOVING  # one clock: uptime and motion
    assert arrived.uptime_ms == 2_000 and not arrived.flags & StatusFlag.MOVING


def test_a_started_emulator_is_boot_1_power_on_and_a_reset_inside_it_is_detectable():
    head = EmulatedHead()
    assert (head.firmware.boot_count, head.firmware.reset_reason) == (1, ResetReason.POWER_ON)
    head.reset()
    assert (head.firmware.boot_count, head.firmware.reset_reason) == (2, ResetReason.BROWN_OUT)
    assert EmulatedHead().firmware.boot_count == 1  # a new emulator is a new device, not a reboot
