"""An in-process bus for tests of a service's own logic: `LoopbackBus` is a `Bus` whose transport is a
`LoopbackHub` (one per test, standing in for the router) instead of a Zenoh session.

Everything a service calls on a bus behaves as on Zenoh where the service can tell: messages are encoded
and decoded (a malformed one is dropped and logged the same way), key expressions match with Zenoh's own
rules, publishers with history keep a cache that a subscriber asking for history gets first, a
history-only publisher reaches history subscribers only, presence is a token per process, and delivery
happens on a thread of the hub in publication order, never on the publisher's thread (a service that
holds a lock while it publishes must not deadlock here when it would not on Zenoh). What it does not
show (real sockets, ACLs, TLS, congestion, other OS processes) stays with the real-Zenoh tests.

`hub.settle()` waits until everything published so far has been delivered, so a test can assert without
sleeping. `LoopbackHub(clock=ManualClock())` gives every service on the hub a clock the test moves
(rig.clock): pacing and intervals then follow the test, not the machine's load.
"""

from __future__ import annotations

import collections
import dataclasses
import itertools
import queue
import threading
from collections.abc import Callable
from typing import Any

import zenoh

from rig.bus import Bus
from rig.clock import SYSTEM, Clock


@dataclasses.dataclass(frozen=True)
class _Payload:
    data: bytes

    def to_bytes(self) -> bytes:
        return self.data


@dataclasses.dataclass(frozen=True)
class _Sample:
    """What `Bus`'s sample handlers read of a `zenoh.Sample`."""

    key_expr: str
    payload: _Payload
    put: bool = True  # False: a presence token went away
    timestamp: Any = None


@dataclasses.dataclass
class _Subscriber:
    key: zenoh.KeyExpr
    on_sample: Callable[[_Sample], None]
    hub: LoopbackHub
    declared: bool = True

    def undeclare(self) -> None:
        self.hub._remove(self)


@dataclasses.dataclass
class _Token:
    hub: LoopbackHub
    key: str
    declared: bool = True

    def undeclare(self) -> None:
        if self.declared:
            self.declared = False
            self.hub._token_gone(self)


class _Publisher:
    """`put(bytes)` on one key; `history` > 0 keeps that many samples for history subscribers;
    `live=False` reaches history subscribers only (Bus.history_publisher)."""

    def __init__(self, hub: LoopbackHub, key: str, history: int, live: bool = True) -> None:
        self.hub, self.key, self.live = hub, key, live
        self.cache: collections.deque[bytes] = collections.deque(maxlen=history)
        hub._caches.append(self)

    def put(self, payload: bytes) -> None:
        self.hub._put(self.key, bytes(payload), publisher=self)

    def undeclare(self) -> None:
        self.hub._drop_cache(self)


class LoopbackHub:
    """The router of an in-process bus: subscriptions, caches, presence and one delivery thread."""

    def __init__(self, clock: Clock = SYSTEM) -> None:
        self.clock = clock  # every bus of this hub hands it to its service (a test may pass a ManualClock)
        self._lock = threading.Lock()
        self._subscribers: list[_Subscriber] = []
        self._caches: list[_Publisher] = []
        self._tokens: list[_Token] = []
        self._watchers: list[_Subscriber] = []
        self._deliveries: queue.Queue = queue.Queue()
        self._ids = itertools.count()
        self._thread = threading.Thread(target=self._deliver, name="loopback-bus", daemon=True)
        self._thread.start()

    def bus(self, process: str, rig_id: str = "rig0", **kwargs) -> LoopbackBus:
        return LoopbackBus(self, process=process, rig_id=rig_id, **kwargs)

    def settle(self, timeout: float = 30.0) -> None:
        """Return once every sample queued so far has been handed to its subscribers."""
        done = threading.Event()
        self._deliveries.put(done.set)
        if not done.wait(timeout):
            raise TimeoutError(f"the loopback bus did not settle in {timeout:g} s (a handler is stuck?)")

    def close(self) -> None:
        self._deliveries.put(None)
        self._thread.join(timeout=10)

    # --- inside ---------------------------------------------------------------------------------------

    def _deliver(self) -> None:
        while True:
            item = self._deliveries.get()
            if item is None:
                return
            if callable(item):
                item()
                continue
            subscriber, sample = item
            if subscriber.declared:
                subscriber.on_sample(sample)  # Bus's handlers catch what a handler raises

    def _put(self, key: str, payload: bytes, *, publisher: _Publisher | None = None) -> None:
        expr = zenoh.KeyExpr(key)
        with self._lock:
            if publisher is not None and publisher.cache.maxlen:
                publisher.cache.append(payload)
            if publisher is not None and not publisher.live:
                return
            targets = [s for s in self._subscribers if s.key.intersects(expr)]
            for subscriber in targets:  # queued under the lock: one order for every subscriber
                self._deliveries.put((subscriber, _Sample(key, _Payload(payload))))

    def _subscribe(self, key: str, on_sample: Callable, *, history: bool) -> _Subscriber:
        subscriber = _Subscriber(zenoh.KeyExpr(key), on_sample, self)
        with self._lock:
            if history:
                for cached_key, payload in self._cached(subscriber.key):
                    self._deliveries.put((subscriber, _Sample(cached_key, _Payload(payload))))
            self._subscribers.append(subscriber)
        return subscriber

    def _cached(self, expr: zenoh.KeyExpr) -> list[tuple[str, bytes]]:
        """(key, payload) of every cached sample on `expr`, cache by cache, oldest first (lock held)."""
        return [(c.key, payload) for c in self._caches if expr.intersects(zenoh.KeyExpr(c.key)) for payload in c.cache]

    def _remove(self, subscriber: _Subscriber) -> None:
        with self._lock:
            subscriber.declared = False
            for group in (self._subscribers, self._watchers):
                if subscriber in group:
                    group.remove(subscriber)

    def _drop_cache(self, publisher: _Publisher) -> None:
        with self._lock:
            if publisher in self._caches:
                self._caches.remove(publisher)

    def _declare_token(self, key: str) -> _Token:
        token = _Token(self, key)
        with self._lock:
            self._tokens.append(token)
            self._notify(key, True)
        return token

    def _token_gone(self, token: _Token) -> None:
        with self._lock:
            self._tokens.remove(token)
            if not any(t.key == token.key for t in self._tokens):
                self._notify(token.key, False)

    def _notify(self, key: str, put: bool) -> None:
        expr = zenoh.KeyExpr(key)
        for watcher in self._watchers:
            if watcher.key.intersects(expr):
                self._deliveries.put((watcher, _Sample(key, _Payload(b""), put)))

    def _alive_keys(self, pattern: str) -> list[str]:
        expr = zenoh.KeyExpr(pattern)
        with self._lock:
            return sorted({t.key for t in self._tokens if expr.intersects(zenoh.KeyExpr(t.key))})

    def _watch(self, key: str, on_sample: Callable) -> _Subscriber:
        watcher = _Subscriber(zenoh.KeyExpr(key), on_sample, self)
        with self._lock:
            for present in sorted({t.key for t in self._tokens}):
                if watcher.key.intersects(zenoh.KeyExpr(present)):
                    self._deliveries.put((watcher, _Sample(present, _Payload(b""), True)))
            self._watchers.append(watcher)
        return watcher


class LoopbackBus(Bus):
    """A `Bus` on a `LoopbackHub`: the same typed publish/subscribe/acknowledge/presence methods."""

    def __init__(
        self, hub: LoopbackHub, *, process: str, rig_id: str = "rig0", announce: bool = True, log_to_bus: bool = False
    ) -> None:
        self.hub = hub
        self._session_id = f"loop{next(hub._ids)}"
        super().__init__(
            None, process=process, rig_id=rig_id, announce=announce, log_to_bus=log_to_bus, clock=hub.clock
        )

    def _new_publisher(self, suffix: str, history: int, block: bool, destination) -> _Publisher:
        # Bus.publisher / history_publisher keep the options check; a history-only cache is not live
        return _Publisher(self.hub, self.key(suffix), history, live=destination is None)

    def publish_reliably(self, suffix: str, message) -> None:
        self.publish(suffix, message)  # nothing is dropped in process

    def publish_image(self, suffix: str, jpeg: bytes) -> None:
        self.put_raw(suffix, jpeg)

    def put_raw(self, suffix: str, payload: bytes) -> None:
        self._check_open()
        self.hub._put(self.key(suffix), bytes(payload))

    def _declare_subscriber(self, suffix: str, on_sample: Callable, history: bool, *, batched: bool = False):
        sub = self.hub._subscribe(self.key(suffix), on_sample, history=history)
        with self._lock:
            self._entities.append(sub)
        return sub

    def fetch_cached(
        self, suffix: str, handler: Callable[[str, bytes, int | None], None], *, timeout: float = 30.0
    ) -> int:
        self._check_open()
        with self.hub._lock:
            held = self.hub._cached(zenoh.KeyExpr(self.key(suffix)))
        for key, payload in held:  # no Zenoh timestamps in process
            self._dispatch(key, handler, self.suffix(key), payload, None)
        return len(held)

    # --- presence ---------------------------------------------------------------------------------------

    def _declare_tokens(self) -> None:
        self._tokens = [
            self.hub._declare_token(self.key(f"alive/{self.process}{suffix}"))
            for suffix in ("", f"/{self._session_id}")
        ]

    def alive(self, timeout: float = 3.0) -> set[str]:
        self._check_open()
        return {key.rsplit("/", 1)[-1] for key in self.hub._alive_keys(self.key("alive/*"))}

    def present(self, process: str, timeout: float = 1.0) -> bool:
        self._check_open()
        return bool(self.hub._alive_keys(self.key(f"alive/{process}")))

    def instances(self, timeout: float = 3.0) -> dict[str, int]:
        self._check_open()
        counts: collections.Counter[str] = collections.Counter(
            key.rsplit("/", 2)[-2] for key in self.hub._alive_keys(self.key("alive/*/*"))
        )
        return dict(counts)

    def watch_alive(self, handler: Callable[[str, bool], None]):
        self._check_open()

        def on_sample(sample: _Sample) -> None:
            self._dispatch("alive", handler, sample.key_expr.rsplit("/", 1)[-1], sample.put)

        watcher = self.hub._watch(self.key("alive/*"), on_sample)
        with self._lock:
            self._entities.append(watcher)
        return watcher
