"""`earl status` (which processes are live) and `earl tail KEY` (messages on a key as JSON lines).

Both are plain Zenoh clients: they declare no liveliness token and send nothing, so they also work as a
read-only user on a rig's remote endpoint (`--connect tls/HOST:7448 --user analyst --credentials FILE`, with
`--tls-ca`, and `--tls-cert`/`--tls-key` where the router asks for client certificates).
`earl status` lists the processes `earl up` starts, each live, MISSING or DUPLICATED (two sessions announce
the same name), and any other live ones. `earl tail` prints one JSON object a line:
`{"key": "agent/step", "message": {...}}`; images are shown as
`{"key": "camera/preview", "jpeg_bytes": N}`, undecodable payloads as `{"key": ..., "raw": "..."}`.
"""

from __future__ import annotations

import argparse
import difflib
import json
import queue
import sys
import time

from rig import messages
from rig.bus import Bus, BusError, add_login_arguments, add_tls_arguments, login_from_arguments, tls_from_arguments
from rig.config import ConfigError, add_config_arguments, load_config
from rig.launch import PROCESSES


def add_connection_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser)
    parser.add_argument("--connect", metavar="ENDPOINT", help="router endpoint (default: rig.connect)")
    parser.add_argument("--rig-id", help="rig id (default: rig.rig_id)")
    add_login_arguments(parser)
    add_tls_arguments(parser)


def _open(args: argparse.Namespace, process: str) -> Bus:
    cfg = load_config(args.config, args.set)
    endpoint = args.connect or cfg.rig.connect
    rig_id = args.rig_id or cfg.rig.rig_id
    user, password = login_from_arguments(args, cfg)
    return Bus.connect(
        endpoint,
        process=process,
        rig_id=rig_id,
        user=user,
        password=password,
        tls=tls_from_arguments(args),
        announce=False,
        log_to_bus=False,
    )


def expected_processes() -> list[str]:
    """What `earl up` and the systemd units start on the bus (the dashboard is optional: it comes and goes)."""
    return [spec.name for spec in PROCESSES if spec.on_bus and not spec.foreground]


def status_main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="earl status", description="the rig's processes: live, missing, running twice"
    )
    add_connection_arguments(parser)
    parser.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for answers at most (default 3)")
    parser.add_argument(
        "--json", action="store_true", help='print {"live": {name: sessions}, "missing": [...], "duplicated": [...]}'
    )
    args = parser.parse_args(argv)
    try:
        with _open(args, "status") as bus:
            live = bus.instances(timeout=args.timeout)
            rig_id = bus.rig_id
    except (BusError, ConfigError) as e:
        print(f"earl status: {e}", file=sys.stderr)
        return 1
    expected = expected_processes()
    missing = [name for name in expected if name not in live]
    duplicated = sorted(name for name, n in live.items() if n > 1)
    if args.json:
        print(
            json.dumps(
                {"live": dict(sorted(live.items())), "expected": expected, "missing": missing, "duplicated": duplicated}
            )
        )
        return 0
    print(
        f"rig {rig_id}: {sum(1 for n in expected if n in live)} of {len(expected)} expected process(es) live"
        + (f", {len(duplicated)} running more than once" if duplicated else "")
    )
    for name in expected + sorted(set(live) - set(expected)):
        n = live.get(name, 0)
        if n == 0:
            mark = "MISSING"
        elif n > 1:
            mark = f"DUPLICATED: {n} sessions announce it (two copies fight over the bus; stop one)"
        else:
            mark = "live" if name in expected else "live (not started by earl up)"
        print(f"  {name:<14} {mark}")
    return 0


def render(key: str, payload: bytes) -> str:
    if key in messages.IMAGE_KEYS:
        return json.dumps({"key": key, "jpeg_bytes": len(payload)})
    try:
        return json.dumps({"key": key, "message": json.loads(payload)})
    except (ValueError, UnicodeDecodeError, RecursionError):  # RecursionError: absurdly nested JSON
        return json.dumps({"key": key, "raw": payload.decode("utf-8", "replace")})


KNOWN_PATTERNS = (*messages.KEYS, *messages.IMAGE_KEYS, *(f"{p}*" for p in messages.PREFIX_KEYS))


def _chunks_match(pattern: list[str], key: list[str]) -> bool:
    """Zenoh key-expression matching: `*` is one chunk, `**` any number of chunks (also none)."""
    if not pattern:
        return not key
    if pattern[0] == "**":
        return any(_chunks_match(pattern[1:], key[i:]) for i in range(len(key) + 1))
    if not key:
        return False
    return (pattern[0] == "*" or key[0] == "*" or pattern[0] == key[0]) and _chunks_match(pattern[1:], key[1:])


def tail_key(key: str, rig_id: str) -> tuple[str, str, str | None]:
    """(key after earl/<rig_id>/, rig id, a warning or None) for what the user typed.

    `earl/rig0/agent/step` and `agent/step` are the same key; a key that no schema knows gets a warning
    (with the nearest known keys), since it would otherwise print nothing and look like a silent rig."""
    parts = key.strip("/").split("/")
    if len(parts) > 2 and parts[0] == "earl":
        rig_id, parts = parts[1], parts[2:]
    suffix = "/".join(parts)
    if any(_chunks_match(parts, known.split("/")) for known in KNOWN_PATTERNS):
        return suffix, rig_id, None
    near = difflib.get_close_matches(suffix, KNOWN_PATTERNS, n=3, cutoff=0.6)
    hint = f"; did you mean {' or '.join(near)}?" if near else ""
    return (
        suffix,
        rig_id,
        (f"no schema knows the key {suffix!r}{hint} (known: {', '.join(KNOWN_PATTERNS)}); listening anyway"),
    )


def tail_main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="earl tail", description="print messages on a key as JSON lines")
    parser.add_argument("key", help="key with or without earl/<rig_id>/, wildcards allowed: agent/step, face/*, **")
    add_connection_arguments(parser)
    parser.add_argument("--count", type=int, default=0, help="exit after N messages (default: never)")
    parser.add_argument("--timeout", type=float, default=0.0, help="exit after S seconds (default: never)")
    parser.add_argument("--history", action="store_true", help="also print what publishers cached (agent/trial)")
    args = parser.parse_args(argv)
    got: queue.Queue[str] = queue.Queue()
    try:
        key, rig_id, warning = tail_key(args.key, args.rig_id or load_config(args.config, args.set).rig.rig_id)
        if warning:
            print(f"earl tail: {warning}", file=sys.stderr)
        args.rig_id = rig_id
        bus = _open(args, "tail")
    except (BusError, ConfigError) as e:
        print(f"earl tail: {e}", file=sys.stderr)
        return 1
    deadline = time.monotonic() + args.timeout if args.timeout > 0 else None
    printed = 0
    try:
        bus.subscribe_raw(key, lambda key, payload: got.put(render(key, payload)), history=args.history)
        while args.count <= 0 or printed < args.count:
            wait = None if deadline is None else deadline - time.monotonic()
            if wait is not None and wait <= 0:
                break
            try:
                line = got.get(timeout=0.5 if wait is None else min(wait, 0.5))
            except queue.Empty:
                continue
            print(line, flush=True)
            printed += 1
    except KeyboardInterrupt:
        pass
    except BrokenPipeError:  # `earl tail ... | head`
        return 0
    finally:
        bus.close()
    if args.count > 0 and printed < args.count:
        print(f"earl tail: got {printed} of {args.count} messages before the timeout", file=sys.stderr)
        return 1
    return 0
