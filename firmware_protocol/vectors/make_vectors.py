"""Writes device.json and frames.json: the protocol's test vectors, as data both implementations run.

The expectations below are written from SPEC.md, not taken from either implementation: each reply is a
message built here, each position worked out by hand from the motion rule. Run it after changing a case
(`python -m firmware_protocol.vectors.make_vectors`); tests/test_protocol_device.py fails when the JSON
and this file disagree.
"""

from __future__ import annotations

import json
from pathlib import Path

from cobs import cobs

from firmware_protocol.codec import (
    DELIMITER,
    Ack,
    ErrorCode,
    GetStatus,
    Hello,
    HelloReply,
    Nack,
    ResetReason,
    SetEyes,
    SetPose,
    SetWatchdog,
    Status,
    StatusFlag,
    encode,
)
from firmware_protocol.crc import crc16_ccitt_false

HERE = Path(__file__).resolve().parent
FIRMWARE = "earl-vectors"
NEUTRAL = [0] * 6
DIM = [40, 40, 40]
READY = int(StatusFlag.READY)
E = ErrorCode


def wire(seq, message) -> str:
    return (DELIMITER + encode(seq, message)).hex()


def raw(body: bytes, crc: bool = True) -> str:
    """A hand-made frame (to reach checks a proper encoder never fails), leading delimiter included."""
    if crc:
        body += crc16_ccitt_false(body).to_bytes(2, "big")
    return (DELIMITER + cobs.encode(body) + DELIMITER).hex()


def nack(seq, code) -> str:
    return wire(seq, Nack(int(code)))


def hello_reply(seq) -> str:
    return wire(seq, HelloReply(2, 0, 6, FIRMWARE))


def status(
    seq,
    at_ms,
    positions=NEUTRAL,
    rgb=DIM,
    flags=READY,
    rx_errors=0,
    limit_refused=0,
    last_seq=0,
    boot_count=1,
    reset_reason=ResetReason.POWER_ON,
) -> str:
    return wire(
        seq,
        Status(
            tuple(positions),
            tuple(rgb),
            flags,
            rx_errors,
            limit_refused,
            last_seq,
            boot_count,
            int(reset_reason),
            at_ms,
        ),
    )


def send(at_ms, data: str, expect: str, note: str, events=()) -> dict:
    return {"at_ms": at_ms, "send": data, "expect": expect, "note": note, "events": list(events)}


def tick(at_ms, note: str, events=()) -> dict:
    return {"at_ms": at_ms, "tick": True, "note": note, "events": list(events)}


def state(at_ms, **fields) -> dict:
    return {"at_ms": at_ms, "state": fields}


def pose(seq, positions, duration_ms) -> dict:
    return {"kind": "pose", "seq": seq, "positions": list(positions), "duration_ms": duration_ms, "source": "host"}


def eyes(seq, rgb) -> dict:
    return {"kind": "eyes", "seq": seq, "rgb": list(rgb), "source": "host"}


WATCHDOG = [
    {"kind": "pose", "seq": None, "positions": NEUTRAL, "duration_ms": 500, "source": "watchdog"},
    {"kind": "eyes", "seq": None, "rgb": DIM, "source": "watchdog"},
]
HELLO = send(0, wire(0, Hello(2, 0)), hello_reply(0), "handshake")
P1 = (100, 200, 300, 400, 500, 600)
OVER = (1001, 0, 0, 0, 0, 0)


def case(name, spec, steps, **boot) -> dict:
    return {
        "name": name,
        "spec": spec,
        "boot": {
            "at_ms": 0,
            "watchdog_ms": 1000,
            "boot_count": 1,
            "reset_reason": int(ResetReason.POWER_ON),
            "firmware": FIRMWARE,
            **boot,
        },
        "steps": steps,
    }


CASES = [
    case(
        "handshake makes the device ready",
        "5",
        [
            state(0, ready=False, watchdog_armed=False),
            HELLO,
            state(0, ready=True, watchdog_armed=True, watchdog_ms=1000),
        ],
    ),
    case(
        "everything but Hello before the handshake is NOT_READY",
        "3, 5",
        [
            send(0, wire(1, GetStatus()), nack(1, E.NOT_READY), "a GetStatus is a request too"),
            send(0, wire(2, SetPose(P1, 100)), nack(2, E.NOT_READY), "nothing applied"),
            send(0, wire(3, Hello(1, 0)), nack(3, E.VERSION_MISMATCH), "another major"),
            send(0, wire(4, SetEyes((1, 2, 3))), nack(4, E.NOT_READY), "still not ready"),
            send(0, wire(5, Hello(2, 7)), hello_reply(5), "a newer minor is compatible"),
            send(0, wire(6, SetEyes((1, 2, 3))), wire(6, Ack()), "ready now", [eyes(6, (1, 2, 3))]),
            state(0, ready=True, rx_errors=0),
        ],
    ),
    case(
        "a Hello with another major ends the session",
        "5",
        [
            HELLO,
            send(10, wire(1, Hello(3, 0)), nack(1, E.VERSION_MISMATCH), ""),
            send(20, wire(2, SetEyes((9, 9, 9))), nack(2, E.NOT_READY), "the device left READY"),
            state(20, ready=False, rgb=DIM),
            tick(1001, "still armed from the Hello at 0: nothing it gets now feeds it", WATCHDOG),
        ],
    ),
    case(
        "Status reports boot count, reset reason and uptime",
        "2",
        [
            send(100, wire(0, Hello(2, 0)), hello_reply(0), "booted at 100 ms"),
            send(
                1034,
                wire(1, GetStatus()),
                status(1, 934, boot_count=7, reset_reason=ResetReason.BROWN_OUT),
                "uptime counts from boot",
            ),
        ],
        at_ms=100,
        boot_count=7,
        reset_reason=int(ResetReason.BROWN_OUT),
    ),
    case(
        "last_seq and APPLIED say what was applied",
        "2",
        [
            HELLO,
            send(0, wire(1, GetStatus()), status(1, 0), "APPLIED clear: last_seq 0 means nothing yet"),
            send(5, wire(5, SetEyes((255, 0, 16))), wire(5, Ack()), "", [eyes(5, (255, 0, 16))]),
            send(6, wire(6, SetWatchdog(2000)), wire(6, Ack()), "not an applied pose or colour"),
            send(
                7,
                wire(7, GetStatus()),
                status(7, 7, rgb=(255, 0, 16), flags=READY | StatusFlag.APPLIED, last_seq=5),
                "",
            ),
        ],
    ),
    case(
        "a joint at its speed limit: duration 0 means as fast as allowed",
        "2 (motion)",
        [
            HELLO,
            send(
                0,
                wire(1, SetPose((1000, 0, 0, 0, 0, 0), 0)),
                wire(1, Ack()),
                "eyes: 1000 units at 4000/s = 250 ms",
                [pose(1, (1000, 0, 0, 0, 0, 0), 0)],
            ),
            state(100, positions=[400, 0, 0, 0, 0, 0]),
            send(
                100,
                wire(2, GetStatus()),
                status(
                    2,
                    100,
                    positions=(400, 0, 0, 0, 0, 0),
                    flags=READY | StatusFlag.MOVING | StatusFlag.APPLIED,
                    last_seq=1,
                ),
                "",
            ),
            state(249, positions=[996, 0, 0, 0, 0, 0]),
            state(250, positions=[1000, 0, 0, 0, 0, 0]),
        ],
    ),
    case(
        "joints arrive together, at the pace of the slowest",
        "2 (motion)",
        [
            HELLO,
            send(
                0,
                wire(1, SetPose((1000, 1000, 0, 0, 0, -300), 0)),
                wire(1, Ack()),
                "ears need ceil(1000 * 1000 / 3000) = 334 ms, so every joint takes 334 ms",
                [pose(1, (1000, 1000, 0, 0, 0, -300), 0)],
            ),
            state(167, positions=[500, 500, 0, 0, 0, -150]),
            state(100, positions=[299, 299, 0, 0, 0, -89]),
            state(334, positions=[1000, 1000, 0, 0, 0, -300]),
        ],
    ),
    case(
        "a slow move takes its duration; integer steps truncate toward zero",
        "2 (motion)",
        [
            HELLO,
            send(
                0,
                wire(1, SetPose((-1000, 0, 0, 0, 0, 0), 300)),
                wire(1, Ack()),
                "needs 250 ms, asked 300",
                [pose(1, (-1000, 0, 0, 0, 0, 0), 300)],
            ),
            state(100, positions=[-333, 0, 0, 0, 0, 0]),
            send(
                150,
                wire(2, SetPose((1000, 0, 0, 0, 0, 0), 1000)),
                wire(2, Ack()),
                "from where it is now (-500): 1500 units need 375 ms, asked 1000",
                [pose(2, (1000, 0, 0, 0, 0, 0), 1000)],
            ),
            state(400, positions=[-125, 0, 0, 0, 0, 0]),
            state(1150, positions=[1000, 0, 0, 0, 0, 0]),
        ],
    ),
    case(
        "a pose outside the limits is refused whole and counted until reboot",
        "4, 7",
        [
            HELLO,
            send(10, wire(1, SetPose(OVER, 100)), nack(1, E.JOINT_LIMIT), "nothing applied"),
            send(20, wire(2, SetPose((0, -1001, 0, 0, 0, 0), 100)), nack(2, E.JOINT_LIMIT), ""),
            send(30, wire(3, GetStatus()), status(3, 30, limit_refused=2), "a counter, not a flag cleared by Status"),
            send(40, wire(4, GetStatus()), status(4, 40, limit_refused=2), "so a lost Status loses nothing"),
            state(40, rx_errors=0, limit_refused=2, positions=NEUTRAL),
        ],
    ),
    case(
        "BAD_VALUE comes before JOINT_LIMIT",
        "4 (precedence)",
        [
            HELLO,
            send(0, wire(1, SetPose(OVER, 10_001)), nack(1, E.BAD_VALUE), "both wrong: duration first"),
            send(0, wire(2, SetPose(P1, 10_000)), wire(2, Ack()), "10000 ms is allowed", [pose(2, P1, 10_000)]),
            state(0, limit_refused=0),
        ],
    ),
    case(
        "SetWatchdog range",
        "2, 6",
        [
            HELLO,
            send(0, wire(1, SetWatchdog(99)), nack(1, E.BAD_VALUE), ""),
            send(0, wire(2, SetWatchdog(10_001)), nack(2, E.BAD_VALUE), ""),
            state(0, watchdog_ms=1000),
            send(0, wire(3, SetWatchdog(100)), wire(3, Ack()), ""),
            state(0, watchdog_ms=100),
            tick(100, "exactly the period: not yet"),
            tick(101, "more than the period: neutral", WATCHDOG),
        ],
    ),
    case(
        "refused frames do not feed the watchdog",
        "6",
        [
            HELLO,
            send(0, wire(1, SetPose(P1, 0)), wire(1, Ack()), "", [pose(1, P1, 0)]),
            *[
                send(t, wire(2 + i, SetPose(OVER, 0)), nack(2 + i, E.JOINT_LIMIT), "a host stuck on a bad pose")
                for i, t in enumerate(range(50, 1001, 50))
            ],
            send(
                1050,
                wire(30, SetPose(OVER, 0)),
                nack(30, E.JOINT_LIMIT),
                "1050 ms since the last accepted frame: the watchdog fires first",
                WATCHDOG,
            ),
            state(1050, watchdog_tripped=True, watchdog_armed=False, rgb=DIM),
        ],
    ),
    case(
        "bad frames do not feed the watchdog",
        "6",
        [
            HELLO,
            send(500, "00" + "05" + "676172626167" + "00", nack(0, E.BAD_FRAME), "garbage (invalid COBS)"),
            send(1000, raw(b"\x04\x07\x00\x00", crc=False), nack(7, E.BAD_CRC), "a GetStatus with a wrong CRC"),
            tick(1001, "", WATCHDOG),
            state(1001, rx_errors=2),
        ],
    ),
    case(
        "keep-alives feed it; it fires once per silence",
        "6",
        [
            HELLO,
            send(900, wire(1, GetStatus()), status(1, 900), "GetStatus is the keep-alive"),
            tick(1900, ""),
            tick(1901, "", WATCHDOG),
            tick(5000, "already fired: nothing more"),
            send(5000, wire(2, GetStatus()), status(2, 5000, flags=READY | StatusFlag.WATCHDOG), "re-arms it"),
            tick(6001, "a new silence", WATCHDOG),
        ],
    ),
    case(
        "WATCHDOG: cleared by an applied pose only; eyes stay dim",
        "6",
        [
            HELLO,
            send(0, wire(1, SetEyes((255, 0, 0))), wire(1, Ack()), "", [eyes(1, (255, 0, 0))]),
            tick(1001, "", WATCHDOG),
            send(1100, wire(2, SetPose(OVER, 0)), nack(2, E.JOINT_LIMIT), "a refused pose does not clear it"),
            state(1100, watchdog_tripped=True),
            send(1200, wire(3, SetPose(P1, 0)), wire(3, Ack()), "", [pose(3, P1, 0)]),
            state(1200, watchdog_tripped=False, rgb=DIM, watchdog_armed=True),
        ],
    ),
    case(
        "an accepted Hello restores the boot watchdog period",
        "5, 6",
        [
            HELLO,
            send(0, wire(1, SetWatchdog(5000)), wire(1, Ack()), ""),
            state(0, watchdog_ms=5000),
            send(10, wire(2, Hello(2, 0)), hello_reply(2), ""),
            state(10, watchdog_ms=1000),
        ],
    ),
    case(
        "duplicates: answered again, applied once, whatever came between",
        "3",
        [
            HELLO,
            send(
                0, wire(7, SetPose(P1, 100)), wire(7, Ack()), "lips need 134 ms: the move takes 134", [pose(7, P1, 100)]
            ),
            send(50, wire(7, SetPose(P1, 100)), wire(7, Ack()), "the host's retry after a lost Ack"),
            send(
                60,
                wire(8, GetStatus()),
                status(
                    8,
                    60,
                    positions=(44, 89, 134, 179, 223, 268),
                    flags=READY | StatusFlag.MOVING | StatusFlag.APPLIED,
                    last_seq=7,
                ),
                "a GetStatus does not end the duplicate memory",
            ),
            send(70, wire(7, SetPose(P1, 100)), wire(7, Ack()), "still a duplicate"),
            send(
                80,
                wire(7, SetPose((0, 0, 0, 0, 0, 1), 100)),
                wire(7, Ack()),
                "same seq, other content: new",
                [pose(7, (0, 0, 0, 0, 0, 1), 100)],
            ),
            send(90, wire(9, Hello(2, 0)), hello_reply(9), "a Hello ends it"),
            send(
                100,
                wire(7, SetPose((0, 0, 0, 0, 0, 1), 100)),
                wire(7, Ack()),
                "applied again after the Hello",
                [pose(7, (0, 0, 0, 0, 0, 1), 100)],
            ),
        ],
    ),
    case(
        "a duplicate is a keep-alive; the watchdog ends the duplicate memory",
        "3, 6",
        [
            HELLO,
            send(0, wire(3, SetPose(P1, 0)), wire(3, Ack()), "", [pose(3, P1, 0)]),
            send(900, wire(3, SetPose(P1, 0)), wire(3, Ack()), "a retry feeds the watchdog"),
            tick(1900, ""),
            tick(1901, "", WATCHDOG),
            send(
                2000, wire(3, SetPose(P1, 0)), wire(3, Ack()), "same frame again: moves the head back", [pose(3, P1, 0)]
            ),
        ],
    ),
    case(
        "a duplicate of a refused command is refused again, counted once",
        "3",
        [
            HELLO,
            send(0, wire(4, SetPose(OVER, 0)), nack(4, E.JOINT_LIMIT), ""),
            send(10, wire(4, SetPose(OVER, 0)), nack(4, E.JOINT_LIMIT), "the remembered reply"),
            state(10, limit_refused=1),
        ],
    ),
    case(
        "Nack seq: 0 for BAD_FRAME, the received byte for the rest",
        "4",
        [
            HELLO,
            send(0, "000402370100", nack(0, E.BAD_FRAME), "a 3-byte body whose seq byte arrived: still 0"),
            send(0, "00058000", nack(0, E.BAD_FRAME), "a COBS code past the end"),
            send(0, "00" + "01" * 70 + "00", nack(0, E.BAD_FRAME), "70 bytes without a delimiter: overflow"),
            send(
                0,
                raw(b"\x02\x21" + bytes(14) + b"\x12\x34", crc=False),
                nack(0x21, E.BAD_CRC),
                "CRC wrong: the unverified seq byte",
            ),
            send(40, raw(b"\x42\x09"), nack(9, E.UNKNOWN_TYPE), "CRC right, type unknown"),
            send(80, raw(b"\x80\x0a"), nack(10, E.UNKNOWN_TYPE), "an Ack sent to the device"),
            send(120, raw(b"\x83\x0b" + bytes(28)), nack(11, E.UNKNOWN_TYPE), "a Status sent to the device"),
            send(160, raw(b"\x82\x0c\x02\x00\x06abc"), nack(12, E.UNKNOWN_TYPE), "a HelloReply sent to the device"),
            send(200, raw(b"\x03\x0d\x01\x02"), nack(13, E.BAD_LENGTH), "SetEyes with 2 bytes"),
            send(240, raw(b"\x05\x0e\x00\x01\x02"), nack(14, E.BAD_LENGTH), "SetWatchdog with 3 bytes"),
            state(240, rx_errors=10, limit_refused=0, ready=True),
        ],
    ),
    case(
        "empty packets are ignored",
        "1",
        [
            HELLO,
            send(0, "0000000000", "", "a run of delimiters"),
            state(0, rx_errors=0),
        ],
    ),
    case(
        "bad-frame Nacks are rate limited; replies to valid frames are not",
        "4 (rate limit)",
        [
            HELLO,
            send(0, "0100" * 10, nack(0, E.BAD_FRAME) * 4, "ten bad packets at once: four Nacks"),
            send(0, wire(1, GetStatus()), status(1, 0, rx_errors=10), "a valid request is still answered"),
            send(0, wire(2, SetPose(OVER, 0)), nack(2, E.JOINT_LIMIT), "so is a refused one"),
            send(10, "0100", nack(0, E.BAD_FRAME), "10 ms later: one more"),
            send(15, "0100", "", "none left"),
            send(25, "01000100", nack(0, E.BAD_FRAME), "one refilled at 20 ms"),
            send(100, "0100" * 6, nack(0, E.BAD_FRAME) * 4, "refilled to four, no more"),
            state(100, rx_errors=20),
        ],
    ),
    case(
        "frames in one chunk, a frame across chunks",
        "1",
        [
            HELLO,
            send(
                0,
                wire(1, GetStatus()) + wire(2, SetEyes((1, 1, 1))),
                status(1, 0) + wire(2, Ack()),
                "two at once",
                [eyes(2, (1, 1, 1))],
            ),
            send(5, wire(3, SetEyes((2, 2, 2)))[:10], "", "first half"),
            send(6, wire(3, SetEyes((2, 2, 2)))[10:], wire(3, Ack()), "second half", [eyes(3, (2, 2, 2))]),
        ],
    ),
]


def frame_vectors() -> dict:
    """Known-good frames (encode and decode) and frames that must be refused, with their Nack codes."""
    good = [
        (5, Ack()),
        (0, GetStatus()),
        (1, Hello(2, 0)),
        (2, SetPose((1000, -1000, 0, 500, -500, 1), 300)),
        (3, SetEyes((255, 0, 16))),
        (4, SetWatchdog(1000)),
        (9, Nack(ErrorCode.BAD_CRC)),
        (7, HelloReply(2, 0, 6, "emu")),
        (8, Status((0, 10, -10, 0, 0, 0), (40, 40, 40), 5, 3, 1, 2, 300, 2, 123456)),
    ]
    pose_frame = encode(2, SetPose((1000, -1000, 0, 500, -500, 1), 300))[:-1]

    def framed(body: bytes) -> bytes:
        return cobs.encode(body + crc16_ccitt_false(body).to_bytes(2, "big"))

    bad = [
        ("empty", b"", E.BAD_FRAME),
        ("COBS length code past the end", bytes.fromhex("0580"), E.BAD_FRAME),
        ("decodes to nothing", b"\x01", E.BAD_FRAME),
        ("shorter than type+seq+crc", bytes.fromhex("04800556"), E.BAD_FRAME),
        ("one payload bit flipped", pose_frame[:5] + bytes([pose_frame[5] ^ 1]) + pose_frame[6:], E.BAD_CRC),
        ("crc byte changed", pose_frame[:-1] + bytes([pose_frame[-1] ^ 0xFF]), E.BAD_CRC),
        ("last byte dropped: COBS block cut short", pose_frame[:-1], E.BAD_FRAME),
        ("a data byte dropped", pose_frame[:5] + pose_frame[6:], E.BAD_CRC),
        ("a COBS code byte dropped", pose_frame[:8] + pose_frame[9:], E.BAD_FRAME),
        ("unknown type 0x42", framed(b"\x42\x01"), E.UNKNOWN_TYPE),
        ("SetPose with 3 payload bytes", framed(b"\x02\x01\x00\x01\x02"), E.BAD_LENGTH),
        ("Ack with a payload", framed(b"\x80\x01\x07"), E.BAD_LENGTH),
        ("Status one byte short", framed(b"\x83\x01" + bytes(27)), E.BAD_LENGTH),
        ("HelloReply name not printable", framed(b"\x82\x01\x02\x00\x06\x07abc"), E.BAD_VALUE),
        ("longer than MAX_PACKET", b"\x01" * 66, E.BAD_FRAME),
        ("frame over MAX_FRAME", framed(b"\x82\x01" + b"a" * 70), E.BAD_FRAME),
    ]
    return {
        "about": "wire = COBS(body) 0x00 (the leading 0x00 a sender adds is not included); body = type seq "
        "payload crc16. `fields` name the message and its fields as in SPEC.md section 2.",
        "good": [
            {"seq": seq, "message": type(m).__name__, "fields": _fields(m), "wire": encode(seq, m).hex()}
            for seq, m in good
        ],
        "bad": [
            {"name": name, "packet": packet.hex(), "code": int(code), "code_name": code.name}
            for name, packet, code in bad
        ],
    }


def _fields(message) -> dict:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in vars(message).items()}


def device_vectors() -> dict:
    return {
        "protocol": "2.0",
        "about": "Device behaviour (SPEC.md sections 3-7). Each case boots a device, then runs its steps in "
        "order: `send` hex bytes arriving at `at_ms` -> exactly `expect` hex bytes back and exactly "
        "`events` applied; `tick` runs the timers at `at_ms` -> exactly `events`; `state` checks the "
        "listed fields at `at_ms`.",
        "cases": CASES,
    }


def render(data: dict) -> str:
    return json.dumps(data, indent=1) + "\n"


def main() -> None:
    (HERE / "device.json").write_text(render(device_vectors()))
    (HERE / "frames.json").write_text(render(frame_vectors()))


if __name__ == "__main__":
    main()
