"""The bus refuses unknown schemas and major versions, oversized and over-deep payloads, before decoding."""

import logging
import queue
import time

import pytest

from rig import messages
from rig.messages import MAX_DEPTH, MAX_PAYLOAD_BYTES, ExperimentCommand, LogRecord, MessageError

DEEP = b'{"schema":"cmd.experiment/1","action":"pause","extra":' + b"[" * 2000 + b"]" * 2000 + b"}"
FUTURE = b'{"schema":"cmd.experiment/99","action":"pause"}'


def test_unknown_schema_major_and_oversized_or_deep_payloads_are_refused():
    with pytest.raises(MessageError, match="unknown schema 'cmd.experiment/99'"):
        messages.decode(FUTURE, ExperimentCommand)
    with pytest.raises(MessageError, match="unknown schema 'cmd.head/1'"):
        messages.decode(b'{"schema":"cmd.head/1","action":"pause"}', ExperimentCommand)
    with pytest.raises(MessageError, match="schema string"):
        messages.decode(b'{"action":"pause"}', ExperimentCommand)
    with pytest.raises(MessageError, match=f"deeper than the limit of {MAX_DEPTH}"):
        messages.decode(DEEP, ExperimentCommand)
    huge = b'{"schema":"cmd.experiment/1","action":"pause","pad":"' + b"x" * MAX_PAYLOAD_BYTES + b'"}'
    with pytest.raises(MessageError, match="more than the limit"):
        messages.decode(huge, ExperimentCommand)
    # brackets inside strings are text, not nesting; a minor version is the same major
    text = "[" * 500 + '\\"{' * 100
    record = messages.decode(messages.encode(LogRecord(process="p", level="INFO", message=text)), LogRecord)
    assert record.message == text
    assert messages.decode(b'{"schema":"cmd.experiment/1.2","action":"pause"}', ExperimentCommand).action == "pause"


def test_a_flood_of_refused_messages_reaches_no_handler_and_logs_a_few_lines(bus_factory, caplog, capfd):
    sender, agent = bus_factory("scripts"), bus_factory("agent")
    got: queue.Queue = queue.Queue()
    agent.subscribe("cmd/experiment", got.put)
    start = messages.encode(ExperimentCommand(action="start"))
    deadline = time.monotonic() + 10
    while True:  # until the route is up
        sender.put_raw("cmd/experiment", start)
        try:
            got.get(timeout=0.1)
            break
        except queue.Empty:
            assert time.monotonic() < deadline, "the route never came up"
    while not got.empty():
        got.get_nowait()
    with caplog.at_level(logging.WARNING):
        for _ in range(200):
            sender.put_raw("cmd/experiment", DEEP)
            sender.put_raw("cmd/experiment", FUTURE)
        # a flood may be thinned by congestion control: repeat the marker until it is through
        received = []
        while not any(m.action == "resume" for m in received):
            sender.publish("cmd/experiment", ExperimentCommand(action="resume"))
            try:
                received.append(got.get(timeout=0.2))
            except queue.Empty:
                assert time.monotonic() < deadline + 20, "the marker never arrived"
    while not got.empty():
        received.append(got.get_nowait())
    assert {m.action for m in received} == {"resume"}  # neither the deep nor the v99 "pause" got through
    dropped = [r for r in caplog.records if "dropped" in r.getMessage()]
    assert 1 <= len(dropped) <= 2  # rate limited, not one line per message
    assert not [r for r in caplog.records if r.levelno >= logging.ERROR]
    assert "RecursionError" not in capfd.readouterr().err
