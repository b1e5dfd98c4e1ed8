"""A short garbage flood (bench/garbage_flood.py is the 60 s one) from a local client on every key, against
real router, agent, emotion and recorder processes: all stay up, none logs a traceback, and each log grows
by at most LOG_BOUND_BYTES (one line per kind every 5 s, echoed values cut: rig.ratelimit).

Before: the agent logged 4.4 MB and the emotion process 3.4 MB in a minute of garbage (a refused command
echoed its whole 60 KB setting name; every spoofed step was a "new run"), and the recorder died."""

import uuid

from bench.garbage_flood import flood
from rig.bus import Bus
from tests.conftest import free_port, rig_overrides, start_router, wait_for

SECONDS = 12
LOG_BOUND_BYTES = 40_000  # per process over the flood; the 60 s bench measures far less (docs/bus.md)


def test_every_process_survives_a_garbage_flood_and_its_log_stays_small(spawn, tmp_path):
    rig_id, port, sessions = f"f{uuid.uuid4().hex[:8]}", free_port(), tmp_path / "sessions"
    start_router(spawn, rig_id, port, sessions)
    shared = [*rig_overrides(rig_id, port, sessions), "--set", "agent.cap=200", "--set", "agent.trials=2000"]
    procs = {name: spawn.start(name, ["-m", f"processes.{name}", *shared]) for name in ("recorder", "agent", "emotion")}
    bus = Bus.connect(f"tcp/127.0.0.1:{port}", process="flood", rig_id=rig_id, log_to_bus=False)
    try:
        wait_for(lambda: {"recorder", "agent", "emotion"} <= bus.alive(timeout=0.5), 120, "the rig")
        wait_for(lambda: any(sessions.glob("*/recording-*.mcap")), 60, "the recording")
        before = {name: proc.log_path.stat().st_size for name, proc in procs.items()}
        sent = flood(bus, SECONDS, rate=300)
        grown = {name: proc.log_path.stat().st_size - before[name] for name, proc in procs.items()}
    finally:
        bus.close()
    assert sent > SECONDS * 50
    for name, proc in procs.items():
        text = proc.log_path.read_text(errors="replace")
        assert proc.poll() is None, text[-3000:]
        assert "Traceback" not in text
        assert grown[name] <= LOG_BOUND_BYTES, (name, grown[name], text[-3000:])
    assert sorted(p.name for p in sessions.iterdir() if p.is_dir()) == [
        p.parent.name for p in sessions.glob("*/session.json")
    ]  # no directory for a made-up session
