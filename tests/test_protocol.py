"""The head's wire protocol (firmware_protocol.codec): vectors, must-fail frames, round trips, fuzz."""

import json
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import firmware_protocol
from firmware_protocol.codec import (
    HOST_TYPES,
    MAX_PACKET,
    Ack,
    DecodeError,
    EncodeError,
    ErrorCode,
    FrameSplitter,
    GetStatus,
    Hello,
    HelloReply,
    Nack,
    Packet,
    SetEyes,
    SetPose,
    SetWatchdog,
    Status,
    decode,
    encode,
)
from firmware_protocol.crc import crc16_ccitt_false, crc16_reference
from firmware_protocol.joints import JOINTS, clamp_milli, from_milli, to_milli, within_limits

# --- CRC: the catalogued check values of CRC-16/CCITT-FALSE -------------------------------------------

CRC_VECTORS = [
    (b"123456789", 0x29B1),  # the standard check value (reveng catalogue)
    (b"", 0xFFFF),  # nothing processed: the init value
    (b"A", 0xB915),
]


@pytest.mark.parametrize("crc16", [crc16_ccitt_false, crc16_reference], ids=["binascii", "table"])
@pytest.mark.parametrize("data, crc", CRC_VECTORS)
def test_crc_known_values(crc16, data, crc):
    assert crc16(data) == crc


@pytest.mark.parametrize("crc16", [crc16_ccitt_false, crc16_reference], ids=["binascii", "table"])
def test_crc_is_incremental(crc16):
    assert crc16(b"56789", crc16(b"1234")) == 0x29B1


@given(st.binary(max_size=80), st.integers(0, 0xFFFF))
def test_binascii_crc_agrees_with_the_spec_table(data, init):
    assert crc16_ccitt_false(data, init) == crc16_reference(data, init)


# --- frames: known-good vectors and must-fail frames, from firmware_protocol/vectors/frames.json -----------
# Ack seq 5 checked by hand: body 80 05 | crc 56 32, no zero inside -> COBS 05 80 05 56 32, then 00.
# GetStatus seq 0: body 04 00 | d1 cb -> COBS splits at the zero: 02 04 | 03 d1 cb, then 00.

FRAMES = json.loads((Path(firmware_protocol.__file__).parent / "vectors" / "frames.json").read_text())
MESSAGES = {m.__name__: m for m in (Ack, GetStatus, Hello, HelloReply, Nack, SetEyes, SetPose, SetWatchdog, Status)}


def _message(name: str, fields: dict):
    return MESSAGES[name](**{k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()})


FRAME_VECTORS = [(v["seq"], _message(v["message"], v["fields"]), v["wire"]) for v in FRAMES["good"]]
MUST_FAIL = [(v["name"], bytes.fromhex(v["packet"]), ErrorCode(v["code"])) for v in FRAMES["bad"]]


def test_the_hand_checked_frames_are_in_the_table():
    assert (5, Ack(), "058005563200") in FRAME_VECTORS and (0, GetStatus(), "020403d1cb00") in FRAME_VECTORS


@pytest.mark.parametrize("seq, message, wire", FRAME_VECTORS)
def test_known_frames_encode(seq, message, wire):
    assert encode(seq, message).hex() == wire


@pytest.mark.parametrize("seq, message, wire", FRAME_VECTORS)
def test_known_frames_decode(seq, message, wire):
    assert decode(bytes.fromhex(wire)[:-1]) == Packet(seq, message)


GOOD_POSE = encode(2, SetPose((1000, -1000, 0, 500, -500, 1), 300))[:-1]


@pytest.mark.parametrize("name, packet, code", MUST_FAIL, ids=[m[0] for m in MUST_FAIL])
def test_must_fail(name, packet, code):
    with pytest.raises(DecodeError) as info:
        decode(packet)
    assert info.value.code == code


def test_a_device_refuses_device_messages_as_unknown_before_checking_their_length():
    ack_with_payload = next(p for n, p, _ in MUST_FAIL if n == "Ack with a payload")
    with pytest.raises(DecodeError) as info:
        decode(ack_with_payload, accept=HOST_TYPES)
    assert info.value.code == ErrorCode.UNKNOWN_TYPE and info.value.seq == 1


def test_crc_error_carries_the_unverified_seq_for_the_nack():
    with pytest.raises(DecodeError) as info:
        decode(GOOD_POSE[:-1] + bytes([GOOD_POSE[-1] ^ 0xFF]))
    assert info.value.seq == 2


ENCODE_FAILS = [
    (256, Ack()),
    (0, SetPose((0,) * 5, 100)),
    (0, SetPose((40000,) * 6, 100)),
    (0, SetPose((0,) * 6, 70000)),
    (0, SetEyes((256, 0, 0))),
    (0, HelloReply(1, 0, 6, "x" * 33)),
    (0, HelloReply(1, 0, 6, "tab\there")),
]


@pytest.mark.parametrize("seq, message", ENCODE_FAILS)
def test_encode_refuses_what_does_not_fit(seq, message):
    with pytest.raises(EncodeError):
        encode(seq, message)


# --- round trips and fuzz ------------------------------------------------------------------------------

u8 = st.integers(0, 255)
i16 = st.integers(-32768, 32767)
rgb = st.tuples(u8, u8, u8)
positions = st.tuples(*[i16] * len(JOINTS))
printable = st.text(st.characters(min_codepoint=0x20, max_codepoint=0x7E), max_size=32)

messages = st.one_of(
    st.builds(Hello, u8, u8),
    st.builds(SetPose, positions, st.integers(0, 65535)),
    st.builds(SetEyes, rgb),
    st.just(GetStatus()),
    st.builds(SetWatchdog, st.integers(0, 65535)),
    st.just(Ack()),
    st.builds(Nack, u8),
    st.builds(HelloReply, u8, u8, u8, printable),
    st.builds(
        Status,
        positions,
        rgb,
        u8,
        st.integers(0, 65535),
        st.integers(0, 65535),
        u8,
        st.integers(0, 65535),
        u8,
        st.integers(0, 2**32 - 1),
    ),
)


@given(u8, messages)
def test_round_trip(seq, message):
    wire = encode(seq, message)
    assert wire.endswith(b"\x00") and b"\x00" not in wire[:-1]
    assert decode(wire[:-1]) == Packet(seq, message)


@given(st.binary(max_size=200))
@settings(max_examples=2000)
def test_fuzz_decoder_raises_only_its_own_error(data):
    try:
        decode(data)
    except DecodeError:
        pass


@given(st.binary(max_size=300))
@settings(max_examples=500)
def test_fuzz_splitter_and_decoder_on_any_stream(data):
    for packet in FrameSplitter().feed(data):
        assert len(packet) <= MAX_PACKET + 1
        try:
            decode(packet)
        except DecodeError:
            pass


@given(st.binary(max_size=100), u8, messages, st.integers(1, 7))
def test_resynchronises_after_garbage(garbage, seq, message, cut):
    """Garbage (any bytes, zeros included), then a frame: the frame is recovered, whole or chunked."""
    wire = garbage + b"\x00" + encode(seq, message)
    splitter = FrameSplitter()
    packets = []
    for start in range(0, len(wire), cut):
        packets += splitter.feed(wire[start : start + cut])
    assert decode(packets[-1]) == Packet(seq, message)


def test_splitter_bounds_memory_and_recovers():
    splitter = FrameSplitter()
    assert splitter.feed(b"\x01" * 10_000) == []
    packets = splitter.feed(b"\x00" + encode(3, Ack()))
    assert len(packets) == 2
    with pytest.raises(DecodeError):
        decode(packets[0])  # the overlong run is refused, not silently truncated into a frame
    assert decode(packets[1]) == Packet(3, Ack())


# --- joint limits on the host side ---------------------------------------------------------------------


def test_host_clamps_into_the_joint_limits():
    wire = to_milli({"eyes": 5.0, "lips": -3.0, "left_ear": 0.25})
    assert within_limits(wire)
    assert from_milli(wire)["eyes"] == 1.0 and from_milli(wire)["lips"] == -1.0
    assert from_milli(wire)["left_ear"] == 0.25
    assert from_milli(wire)["right_ear"] == 0.0  # missing -> neutral
    assert clamp_milli((2000, -2000, 0, 0, 0, 0))[:2] == (1000, -1000)
    assert not within_limits((1001, 0, 0, 0, 0, 0))
