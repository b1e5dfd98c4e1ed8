"""What the bus's envelope check costs per message, and what refusing a hostile payload costs.

    .venv/bin/python bench/bus_guard.py [--number 100000]

Prints, in microseconds per message (best of 5): msgspec's typed decode alone, `rig.messages.decode`
(size, depth and schema checks, then the same decode), for an `agent/step` and a `face/expression`; and
the time to refuse a 2,000-deep payload and one of an unknown major version.
"""

from __future__ import annotations

import argparse
import timeit

import msgspec

from rig import messages
from rig.messages import AgentStep, ExperimentCommand, FaceExpression, MessageError


def per_call_us(fn, number: int) -> float:
    return min(timeit.repeat(fn, number=number, repeat=5)) / number * 1e6


def refuse(payload: bytes, kind) -> None:
    try:
        messages.decode(payload, kind)
    except MessageError:
        return
    raise AssertionError("not refused")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--number", type=int, default=100_000)
    n = parser.parse_args().number
    samples = [
        AgentStep(
            session="20261215T000000.000000Z-a-run0",
            setting="a",
            run=0,
            trial=1,
            step=1,
            x=1.0,
            y=2.0,
            heading=8,
            cell=(0, 0),
            action=0,
            env_reward=0.0,
            social_reward=0.0,
            value=0.0,
            next_value=0.0,
            td_error=0.0,
            preferences=[0.1] * 5,
            in_social_cell=False,
            paced=False,
        ),
        FaceExpression(
            frame=1,
            capture_time=1.0,
            latency_ms=1.0,
            face_found=True,
            dominant="fear",
            intensities={"neutral": 0.2, "happy": 0.3, "fear": 0.5},
            points=[(0.1, 0.2)] * 9,
            point_names=["p"] * 9,
        ),
    ]
    for message in samples:
        payload, kind = messages.encode(message), type(message)
        bare = msgspec.json.Decoder(kind)
        print(
            f"{messages.schema_of(kind):18s} {len(payload):4d} bytes: msgspec decode "
            f"{per_call_us(lambda: bare.decode(payload), n):.2f} us, with the envelope check "
            f"{per_call_us(lambda: messages.decode(payload, kind), n):.2f} us"
        )
    deep = b'{"schema":"cmd.experiment/1","action":"pause","x":' + b"[" * 2000 + b"]" * 2000 + b"}"
    future = b'{"schema":"cmd.experiment/99","action":"pause"}'
    deep_us = per_call_us(lambda: refuse(deep, ExperimentCommand), max(1, n // 100))
    print(f"refusing a 2,000-deep payload ({len(deep)} bytes): {deep_us:.1f} us")
    print(f"refusing cmd.experiment/99: {per_call_us(lambda: refuse(future, ExperimentCommand), n):.2f} us")


if __name__ == "__main__":
    main()
