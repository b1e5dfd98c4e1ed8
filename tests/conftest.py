"""Shared fixtures: a real Zenoh router on a free loopback port (multicast scouting off) and clients."""

import socket
from collections.abc import Callable, Iterator

import pytest

from rig.bus import Bus, open_router


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def port() -> int:
    return free_port()


@pytest.fixture
def router() -> Iterator[str]:
    """A router-mode session in this process; the value is its endpoint, e.g. tcp/127.0.0.1:PORT."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = open_router([endpoint])
    try:
        yield endpoint
    finally:
        session.close()


@pytest.fixture
def bus_factory(router: str) -> Iterator[Callable[..., Bus]]:
    """`bus_factory("camera")` opens a client Bus to the test router; all are closed at teardown."""
    opened: list[Bus] = []

    def connect(process: str, rig_id: str = "rig0", **kwargs) -> Bus:
        bus = Bus.connect(router, process=process, rig_id=rig_id, **kwargs)
        opened.append(bus)
        return bus

    yield connect
    for bus in opened:
        bus.close()
