"""Runs device.json against a device implementation. Standard library only, so `make test` in
firmware_protocol/c can run it with a bare python3:

    python3 firmware_protocol/vectors/run.py firmware_protocol/c/build/earl-head-c   # the C core
    python3 -m firmware_protocol.vectors.run --python                               # device.py

Both implementations are driven through the same four calls (boot, send, tick, state), and the
Python tests (tests/test_protocol_device.py) use this module for both.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

VECTORS = Path(__file__).resolve().parent / "device.json"
BOOL_FIELDS = ("ready", "watchdog_tripped", "watchdog_armed", "applied_any")


def load_cases() -> list[dict]:
    return json.loads(VECTORS.read_text())["cases"]


class CDevice:
    """`earl-head-c --stdio`: one process, re-initialised for every case."""

    def __init__(self, binary: str | Path):
        self.proc = subprocess.Popen([str(binary), "--stdio"], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)

    def _call(self, line: str) -> tuple[list[dict], str]:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()
        events: list[dict] = []
        while True:
            answer = self.proc.stdout.readline()
            if not answer:
                raise RuntimeError(f"earl-head-c --stdio exited on {line!r} (status {self.proc.poll()})")
            words = answer.split()
            if words[0] == "end":
                return events, " ".join(words[1:])
            events.append(parse_event(words))

    def boot(self, at_ms: int, watchdog_ms: int, boot_count: int, reset_reason: int, firmware: str) -> None:
        self._call(f"init {at_ms} {watchdog_ms} {boot_count} {reset_reason} {firmware.encode().hex()}")

    def send(self, at_ms: int, data: bytes) -> tuple[bytes, list[dict]]:
        events, reply = self._call(f"rx {at_ms} {data.hex()}")
        return bytes.fromhex(reply), events

    def tick(self, at_ms: int) -> list[dict]:
        return self._call(f"tick {at_ms}")[0]

    def state(self, at_ms: int) -> dict:
        return parse_state(self._call(f"state {at_ms}")[1].split())

    def close(self) -> None:
        if self.proc.stdin:
            self.proc.stdin.close()
        self.proc.wait(timeout=10)


def parse_event(words: list[str]) -> dict:
    """`pose <ms> <seq|-> p0..p5 <duration> <source>` or `eyes <ms> <seq|-> r g b <source>`."""
    seq = None if words[2] == "-" else int(words[2])
    if words[0] == "pose":
        return {
            "kind": "pose",
            "seq": seq,
            "positions": [int(w) for w in words[3:9]],
            "duration_ms": int(words[9]),
            "source": words[10],
        }
    return {"kind": "eyes", "seq": seq, "rgb": [int(w) for w in words[3:6]], "source": words[6]}


def parse_state(words: list[str]) -> dict:
    fields = dict(w.split("=", 1) for w in words[1:])
    state = {}
    for key, value in fields.items():
        if "," in value:
            state[key] = [int(v) for v in value.split(",")]
        elif key in BOOL_FIELDS:
            state[key] = value == "1"
        else:
            state[key] = int(value)
    return state


class PyDevice:
    """firmware_protocol.device.HeadFirmware behind the same four calls."""

    def boot(self, at_ms: int, watchdog_ms: int, boot_count: int, reset_reason: int, firmware: str) -> None:
        from firmware_protocol.device import HeadFirmware

        self.fw = HeadFirmware(firmware, watchdog_ms, at_ms, boot_count, reset_reason)

    def _events_since(self, poses: int, eyes: int) -> list[dict]:
        events = [
            {
                "kind": "pose",
                "seq": p.seq,
                "positions": list(p.positions),
                "duration_ms": p.duration_ms,
                "source": p.source,
            }
            for p in self.fw.applied[poses:]
        ]
        return events + [
            {"kind": "eyes", "seq": e.seq, "rgb": list(e.rgb), "source": e.source} for e in self.fw.eyes[eyes:]
        ]

    def send(self, at_ms: int, data: bytes) -> tuple[bytes, list[dict]]:
        before = len(self.fw.applied), len(self.fw.eyes)
        reply = self.fw.receive(data, at_ms)
        return reply, self._events_since(*before)

    def tick(self, at_ms: int) -> list[dict]:
        before = len(self.fw.applied), len(self.fw.eyes)
        self.fw.tick(at_ms)
        return self._events_since(*before)

    def state(self, at_ms: int) -> dict:
        return self.fw.snapshot(at_ms)

    def close(self) -> None:
        pass


def _same_events(got: list[dict], want: list[dict]) -> bool:
    key = lambda e: json.dumps(e, sort_keys=True)  # noqa: E731 - order between a pose and eyes is free
    return sorted(map(key, got)) == sorted(map(key, want))


def run_case(device, case: dict) -> list[str]:
    """Every way the device differs from the case, as messages (empty: it passed)."""
    boot = case["boot"]
    device.boot(boot["at_ms"], boot["watchdog_ms"], boot["boot_count"], boot["reset_reason"], boot["firmware"])
    failures = []
    for number, step in enumerate(case["steps"], 1):
        where = f"{case['name']}, step {number} at {step['at_ms']} ms ({step.get('note', '')})"
        if "send" in step:
            reply, events = device.send(step["at_ms"], bytes.fromhex(step["send"]))
            if reply.hex() != step["expect"]:
                failures.append(
                    f"{where}: replied {reply.hex() or '(nothing)'}, expected {step['expect'] or '(nothing)'}"
                )
        elif "tick" in step:
            events = device.tick(step["at_ms"])
        else:
            state = device.state(step["at_ms"])
            for key, want in step["state"].items():
                if state.get(key) != want:
                    failures.append(f"{where}: {key} = {state.get(key)}, expected {want}")
            continue
        if not _same_events(events, step["events"]):
            failures.append(f"{where}: applied {events}, expected {step['events']}")
    return failures


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print(__doc__, file=sys.stderr)
        return 2
    device = PyDevice() if argv[0] == "--python" else CDevice(argv[0])
    cases = load_cases()
    failed = 0
    try:
        for case in cases:
            failures = run_case(device, case)
            failed += bool(failures)
            for failure in failures:
                print(f"FAIL {failure}")
    finally:
        device.close()
    print(f"device vectors: {len(cases) - failed} of {len(cases)} cases passed ({argv[0]})")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
