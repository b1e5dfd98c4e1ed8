"""Zenoh in one place: opening sessions, key expressions under `earl/<rig_id>/`, typed pub/sub.

Every process holds one `Bus` (a client session to the rig's router). Subscriptions decode each payload
with its key's schema from `rig.messages`; a payload that does not decode is logged (at most once every
few seconds per key, with a count) and dropped, and an exception in a handler is logged the same way, so
nothing on the wire can kill a subscriber. Handlers run on Zenoh's threads: keep them short, hand work
to your own thread or UI loop.

Presence is a liveliness token `earl/<rig_id>/alive/<process>`; history for late joiners is a
`zenoh.ext` advanced publisher with a cache, read by an advanced subscriber asking for history.
"""

from __future__ import annotations

import json
import logging
import os
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh
import zenoh.ext

from rig import messages
from rig.clock import SYSTEM, Clock
from rig.config import ConfigError, RigConfig
from rig.messages import LogRecord, Message, MessageError
from rig.ratelimit import RateLimitedLog, shorten

log = logging.getLogger(__name__)

JSON = zenoh.Encoding.APPLICATION_JSON
JPEG = zenoh.Encoding.IMAGE_JPEG
LOG_INTERVAL_S = 5.0  # rate limit for repeated decode / handler errors on one key
HEARTBEAT_S = 0.5  # a cached publisher announces its last sequence number this often (when it changed),
# so a subscriber that missed the last samples of a burst notices and asks the cache for them
LOG_CHARS = 8000  # a log line on the bus is cut here, well inside messages.MAX_PAYLOAD_BYTES


# Keys (or key prefixes) whose every message must reach every subscriber and the recording: few, and each
# one counts (a finished trial, the run's state, a paced reaction, a calibration, a command and its answer).
# They are published with blocking congestion control and kept in the publisher's cache (docs/recording.md).
KEPT = ("agent/trial", "agent/status", "agent/reaction", "face/calibration", "cmd/", "ack/")
KEPT_HISTORY = 100  # cached samples of a kept key whose publisher does not say how many


def publish_options(suffix: str, history: int | None = None, block: bool | None = None) -> tuple[int, bool]:
    """(history, block) a publisher of `suffix` gets: a kept key always blocks and is cached."""
    kept = suffix.startswith(KEPT)
    if history is None:
        history = KEPT_HISTORY if kept else 0
    return history, kept or bool(block)


class BusError(RuntimeError):
    """The bus could not be opened or was used after close()."""


@dataclass(frozen=True)
class ClientTLS:
    """How a client reaches a `tls/` endpoint: the CA that signed the router's certificate (None: the
    system's web roots), and for mTLS this client's own certificate and private key (PEM files)."""

    ca: str | None = None
    certificate: str | None = None
    private_key: str | None = None

    def __post_init__(self) -> None:
        if (self.certificate is None) != (self.private_key is None):
            raise BusError(
                "a TLS client certificate needs its private key and the other way round "
                "(--tls-cert and --tls-key together)"
            )
        for path in (self.ca, self.certificate, self.private_key):
            if path is not None and not Path(path).expanduser().is_file():
                raise BusError(f"TLS file {path} does not exist")

    def zenoh(self) -> dict[str, Any]:
        conf: dict[str, Any] = {}
        if self.ca is not None:
            conf["root_ca_certificate"] = str(Path(self.ca).expanduser())
        if self.certificate is not None:
            conf.update(
                connect_certificate=str(Path(self.certificate).expanduser()),
                connect_private_key=str(Path(self.private_key).expanduser()),
                enable_mtls=True,
            )
        return conf


def add_tls_arguments(parser) -> None:
    """The TLS flags of every client tool (`earl status`, `earl tail`, `earl dashboard`)."""
    parser.add_argument("--tls-ca", metavar="PEM", help="CA certificate that signed the router's (tls/ endpoints)")
    parser.add_argument(
        "--tls-cert", metavar="PEM", help="this client's certificate, for a router that asks for one (mTLS)"
    )
    parser.add_argument("--tls-key", metavar="PEM", help="the private key of --tls-cert")


def tls_from_arguments(args) -> ClientTLS | None:
    if args.tls_ca is None and args.tls_cert is None and args.tls_key is None:
        return None
    return ClientTLS(ca=args.tls_ca, certificate=args.tls_cert, private_key=args.tls_key)


def client_config(
    endpoint: str,
    *,
    user: str | None = None,
    password: str | None = None,
    timeout_ms: int = 3000,
    tls: ClientTLS | None = None,
) -> zenoh.Config:
    """A client session to one router endpoint; usrpwd credentials and TLS settings when given."""
    # The router's side is processes/router.py's zenoh_config, for the rig and for tests alike.
    conf: dict[str, Any] = {
        "mode": "client",
        "connect": {"endpoints": [endpoint], "timeout_ms": timeout_ms, "exit_on_failure": True},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "timestamping": {"enabled": True},  # advanced publishers need timestamps for their caches
    }
    transport: dict[str, Any] = {}
    if user is not None:
        transport["auth"] = {"usrpwd": {"user": user, "password": password or ""}}
    if tls is not None:
        transport["link"] = {"tls": tls.zenoh()}
    if transport:
        conf["transport"] = transport
    return _to_zenoh(conf)


def read_credentials(path: str | os.PathLike) -> dict[str, str]:
    """A usrpwd file as Zenoh reads it: one `user:password` a line (blank lines and `#` comments skipped).
    The one reader of credentials files: the router's, the rig's and every client tool's (docs/security.md)."""
    try:
        text = Path(path).expanduser().read_text()
    except OSError as e:
        raise ConfigError(f"cannot read credentials file {path}: {e}") from e
    users = {}
    for number, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        user, sep, password = line.partition(":")
        if not sep or not user:
            raise ConfigError(f"credentials file {path}, line {number}: expected user:password")
        users[user] = password
    return users


def login(path: str | os.PathLike | None, user: str | None = None, key: str = "--credentials") -> tuple[str, str]:
    """(user, password) from a credentials file: `user`'s line, or with no `user` the file's first; a
    ConfigError says which file and `key` to fix."""
    if path is None:
        raise ConfigError(f"{key} is not set, so there is no password for user {user!r}")
    try:
        users = read_credentials(path)
    except ConfigError as e:
        raise ConfigError(f"{key}: {e}") from e
    if user is None:
        if not users:
            raise ConfigError(f"{key}: {path} has no user:password line")
        return next(iter(users.items()))
    if user not in users:
        raise ConfigError(f"{key}: {path} has no line for user {user!r}")
    return user, users[user]


def add_login_arguments(parser) -> None:
    """The usrpwd flags of every client tool (`earl status`, `earl tail`, `earl dashboard`), one meaning each."""
    parser.add_argument(
        "--credentials",
        metavar="FILE",
        help="a credentials file (user:password lines, as the router's): --user's line, else the first",
    )
    parser.add_argument("--user", help="usrpwd user (default: the first of --credentials)")
    parser.add_argument("--password", help="--user's password (visible in ps: prefer --credentials)")


def login_from_arguments(
    args, cfg: RigConfig, credentials_file: str | None = None, credentials_key: str = ""
) -> tuple[str | None, str | None]:
    """Who a client tool logs in as: --user with --password; else from --credentials (else from
    `credentials_file`, the config key `credentials_key`); else, towards the rig's own router (no
    --connect), rig.user with its password from rig.credentials_file; else nobody."""
    if args.password is not None:
        if args.user is None:
            raise ConfigError("--password needs --user")
        return args.user, args.password
    credentials, key = (
        (args.credentials, "--credentials") if args.credentials is not None else (credentials_file, credentials_key)
    )
    if credentials is not None:
        return login(credentials, args.user, key=key)
    if args.user is not None:
        raise ConfigError(f"--user {args.user} needs --credentials FILE with its password (or --password)")
    if not args.connect and cfg.rig.user is not None:
        return login(cfg.rig.credentials_file, cfg.rig.user, key="rig.credentials_file")
    return None, None


def _unix_ns(stamp: zenoh.Timestamp | None) -> int | None:
    """A Zenoh timestamp's time in Unix nanoseconds: its NTP64 value (32 bits of seconds since 1970, 32 bits
    of fraction) as Zenoh converts it (`NTP64.as_nanos`), not through datetime's microseconds."""
    if stamp is None:
        return None
    return stamp.get_time_as_ntp64().as_nanos()


_SOURCE_PLACE = re.compile(r"\s+at \S+\.rs:\d+\.?")


def zenoh_reason(error: Exception) -> str:
    """A Zenoh error's text without the Rust source path it ends with (`... Timeout! at /root/.cargo/git/
    checkouts/.../orchestrator.rs:388.`): a user is told what failed, not where in Zenoh."""
    return _SOURCE_PLACE.sub("", str(error)).strip().rstrip(".") or type(error).__name__


def declare_alive_tokens(session: zenoh.Session, rig_id: str, process: str) -> list[Any]:
    """A process's presence: alive/<process> is what `alive()` and `watch_alive()` see; alive/<process>/<session
    id> lets `instances()` (`earl status`) count two processes of one name (Zenoh answers one reply per key,
    not per token). Every announcer, the router's own session included, declares both through here."""
    return [
        session.liveliness().declare_token(f"earl/{rig_id}/alive/{process}{suffix}")
        for suffix in ("", f"/{session.zid()}")
    ]


def _to_zenoh(conf: dict[str, Any]) -> zenoh.Config:
    return zenoh.Config.from_json5(json.dumps(conf))


class _RateLimitedLog(RateLimitedLog):
    """Logs the first problem on a key, then at most one summary line every LOG_INTERVAL_S (rig.ratelimit)."""

    def __init__(self) -> None:
        super().__init__(log, LOG_INTERVAL_S)

    def warn(self, key: str, text: str) -> None:
        self.warning(key, "%s: %s", shorten(key, 120), shorten(text, 300))


class BusLogHandler(logging.Handler):
    """Forwards WARNING and above to `log/<process>` for the dashboard."""

    def __init__(self, bus: Bus) -> None:
        super().__init__(level=logging.WARNING)
        self._bus = bus
        self._local = threading.local()

    def emit(self, record: logging.LogRecord) -> None:
        if getattr(self._local, "busy", False) or self._bus.closed:
            return  # a log line raised while publishing a log line: stop the loop here
        self._local.busy = True
        try:
            self._bus.publish(
                f"log/{self._bus.process}",
                LogRecord(
                    process=self._bus.process,
                    level=record.levelname,
                    message=record.getMessage()[:LOG_CHARS],
                    logger=record.name,
                    time=record.created,
                ),
            )
        except Exception:  # logging must never raise into the caller
            pass
        finally:
            self._local.busy = False


class Bus:
    """One Zenoh session of one process of one rig, with typed publish/subscribe."""

    def __init__(
        self,
        session: zenoh.Session,
        *,
        process: str,
        rig_id: str = "rig0",
        announce: bool = True,
        log_to_bus: bool = True,
        clock: Clock = SYSTEM,
    ) -> None:
        self.session = session
        self.clock = clock  # what the services on this bus read time from (rig.clock)
        self.process = process
        self.rig_id = rig_id
        self.closed = False
        self._errors = _RateLimitedLog()
        self._publishers: dict[str, Any] = {}  # name (key suffix, or suffix#history / #reliable) -> publisher
        self._options: dict[str, tuple[int, bool]] = {}  # name -> (history, block) it was declared with
        self._entities: list[Any] = []
        self._lock = threading.Lock()
        self._tokens: list[Any] = []
        if announce:
            self._declare_tokens()
        self._log_handler = None
        if log_to_bus:
            self._log_handler = BusLogHandler(self)
            logging.getLogger().addHandler(self._log_handler)

    @classmethod
    def connect(
        cls,
        target: str | RigConfig,
        process: str,
        rig_id: str | None = None,
        *,
        user: str | None = None,
        password: str | None = None,
        tls: ClientTLS | None = None,
        announce: bool = True,
        log_to_bus: bool = True,
        timeout: float = 3.0,
    ) -> Bus:
        """Open a client session to the router at `target` (an endpoint or a RigConfig)."""
        if isinstance(target, RigConfig):
            endpoint, rig_id = target.rig.connect, rig_id or target.rig.rig_id
            if user is None and target.rig.user is not None:
                try:
                    user, password = login(target.rig.credentials_file, target.rig.user, key="rig.credentials_file")
                except ConfigError as e:  # what every caller of connect handles (the services retry it)
                    raise BusError(str(e)) from e
        else:
            endpoint = target
        try:
            session = zenoh.open(
                client_config(endpoint, user=user, password=password, timeout_ms=int(timeout * 1000), tls=tls)
            )
        except zenoh.ZError as e:
            hint = " and the TLS certificates" if endpoint.startswith("tls/") else ""
            raise BusError(
                f"cannot reach the rig's router at {endpoint}: {zenoh_reason(e)}; is `earl-router` running "
                f"(or `earl up`), and are the credentials{hint} right?"
            ) from e
        return cls(session, process=process, rig_id=rig_id or "rig0", announce=announce, log_to_bus=log_to_bus)

    # --- keys ---------------------------------------------------------------------------------------

    def key(self, suffix: str) -> str:
        return f"earl/{self.rig_id}/{suffix}"

    def suffix(self, key_expr: Any) -> str:
        key = str(key_expr)
        prefix = f"earl/{self.rig_id}/"
        return key[len(prefix) :] if key.startswith(prefix) else key

    # --- publishing ---------------------------------------------------------------------------------

    def publisher(self, suffix: str, history: int | None = None, *, block: bool | None = None):
        """Declare the publisher of `suffix` (once; `publish` then uses it). `history` > 0 keeps that many
        samples in a cache, numbered so that an advanced subscriber (the recorder) sees a gap and refills it
        from the cache, and a late joiner asking for history gets them. `block=True` waits when the send
        queue is full instead of dropping: late, never dropped. A kept key (`KEPT`) always blocks and is
        cached (KEPT_HISTORY samples unless `history` says). A second declaration of one key with other
        options is a BusError: one key, one publisher."""
        self._check_open()
        history, block = publish_options(suffix, history, block)
        with self._lock:
            return self._declare(suffix, suffix, history, block, destination=None)

    def _declare(self, name: str, suffix: str, history: int, block: bool, destination) -> Any:
        options = (history, block)
        known = self._publishers.get(name)
        if known is not None:
            if self._options[name] != options:
                was_history, was_block = self._options[name]
                raise BusError(
                    f"publisher({suffix!r}, history={history}, block={block}): this bus already "
                    f"declared {suffix} with history={was_history}, block={was_block}; declare each "
                    "key once, with the options it needs"
                )
            return known
        pub = self._new_publisher(suffix, history, block, destination)
        self._publishers[name] = pub
        self._options[name] = options
        return pub

    def _new_publisher(self, suffix: str, history: int, block: bool, destination) -> Any:
        congestion = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        if history > 0:
            pub = zenoh.ext.declare_advanced_publisher(
                self.session,
                self.key(suffix),
                encoding=JSON,
                congestion_control=congestion,
                # the cache's answers (a history fetch, a recovery) block on a full send queue, as kept keys
                # do: dropped, a restarted recorder's refill of a busy stream came back empty under load
                cache=zenoh.ext.CacheConfig(
                    max_samples=history,
                    replies_config=zenoh.ext.RepliesConfig(congestion_control=zenoh.CongestionControl.BLOCK),
                ),
                publisher_detection=True,
                # numbered (and announced) only where subscribers hear it live: a history-only cache's
                # numbers would read as a gap to every subscriber
                **(
                    {
                        "sample_miss_detection": zenoh.ext.MissDetectionConfig(
                            heartbeat=None, sporadic_heartbeat=HEARTBEAT_S
                        )
                    }
                    if destination is None
                    else {"allowed_destination": destination}
                ),
            )
        else:
            pub = self.session.declare_publisher(self.key(suffix), encoding=JSON, congestion_control=congestion)
        return pub

    def history_publisher(self, suffix: str, history: int):
        """Declare a cache for late joiners only (`publish_to_history`): what it holds reaches advanced
        subscribers that ask for history, never a plain subscriber. For samples re-sent after a restart."""
        self._check_open()
        with self._lock:
            return self._declare(f"{suffix}#history", suffix, history, False, destination=zenoh.Locality.SESSION_LOCAL)

    def publish(self, suffix: str, message: Message) -> None:
        """Send `message` on `suffix` with the key's declared publisher (a plain DROP one if none was); a
        message of another type than the key's schema is a TypeError (the bug shows at the sender, not as a
        dropped message at every receiver)."""
        self._check_open()
        expected = messages.kind_for_key(suffix)
        if not isinstance(message, expected):
            raise TypeError(f"publish({suffix!r}): the key carries {expected.__name__}, not {type(message).__name__}")
        pub = self._publishers.get(suffix) or self.publisher(suffix)
        pub.put(messages.encode(message))

    def publish_encoded(self, suffix: str, payload: bytes) -> None:
        """`publish` for a payload already encoded (a replay sends the recorded bytes as they were)."""
        self._check_open()
        pub = self._publishers.get(suffix) or self.publisher(suffix)
        pub.put(payload)

    def publish_to_history(self, suffix: str, message: Message) -> None:
        """Put `message` into the late-joiner cache declared with `history_publisher(suffix, n)`."""
        self._check_open()
        pub = self._publishers.get(f"{suffix}#history")
        if pub is None:
            raise BusError(f"publish_to_history({suffix!r}): declare it first with history_publisher()")
        pub.put(messages.encode(message))

    def publish_reliably(self, suffix: str, message: Message) -> None:
        """One message that must not be dropped on a stream published with DROP (a paced move among
        thousands of steps a second): sent with blocking congestion control, through a second publisher of
        the key with the stream's cache size (so it is numbered and cached like the stream's samples)."""
        self._check_open()
        with self._lock:
            stream = self._options.get(suffix)
            if stream is not None and stream[1]:  # the stream itself blocks: the same publisher keeps order
                pub = self._publishers[suffix]
            else:
                pub = self._declare(f"{suffix}#reliable", suffix, stream[0] if stream else 0, True, destination=None)
        pub.put(messages.encode(message))

    def acknowledge(self, command: str, action: str, *, refused: str | None = None, detail: str = "") -> None:
        """Answer one `cmd/*` message on `ack/<process>`: applied (with what was done) or refused (why)."""
        outcome = "refused" if refused is not None else "applied"
        # one answer per command, never repeated: it waits for a full send queue (behind a flood of
        # agent/step on a loaded machine) rather than being dropped like a stream sample
        self._check_open()
        self.publish(
            f"ack/{self.process}",
            messages.CommandAck(
                process=self.process,
                command=command,
                action=action,
                outcome=outcome,
                detail=refused if refused is not None else detail,
                time=self.clock.time(),
            ),
        )

    def publish_image(self, suffix: str, jpeg: bytes) -> None:
        self._check_open()
        self.session.put(self.key(suffix), jpeg, encoding=JPEG, congestion_control=zenoh.CongestionControl.DROP)

    def put_raw(self, suffix: str, payload: bytes) -> None:
        """Put arbitrary bytes (tests of malformed input; scripts)."""
        self._check_open()
        self.session.put(self.key(suffix), payload)

    # --- subscribing --------------------------------------------------------------------------------

    def subscribe(
        self,
        suffix: str,
        handler: Callable[[Message], None],
        *,
        history: bool = False,
        kind: type[Message] | None = None,
        batched: bool = False,
    ):
        """Call `handler(message)` for every valid message on `suffix` (wildcards allowed with `kind`).

        `history=True` also delivers what advanced publishers cached before we joined. `batched=True`
        (a fast stream, e.g. unpaced `agent/step`, in a process whose other threads keep Python's lock
        busy, e.g. the camera): samples wait in a Zenoh FIFO and one thread of this bus hands over all that
        queued at each turn of the lock, instead of one Zenoh callback per sample each waiting for the lock
        (which let the camera fall seconds behind a 5,000-steps/s agent).
        """
        self._check_open()
        if kind is None and "*" in suffix and not suffix.startswith("log/"):
            raise ValueError(f"subscribe({suffix!r}): a wildcard key needs an explicit kind=")
        fixed_kind = kind

        def on_sample(sample: zenoh.Sample) -> None:
            key = self.suffix(sample.key_expr)
            try:
                decoded = messages.decode(sample.payload.to_bytes(), fixed_kind or messages.kind_for_key(key))
            except (MessageError, KeyError) as e:
                self._errors.warn(key, f"dropped a malformed message: {e}")
                return
            self._dispatch(key, handler, decoded)

        return self._declare_subscriber(suffix, on_sample, history, batched=batched)

    def subscribe_image(self, suffix: str, handler: Callable[[bytes], None]):
        self._check_open()

        def on_sample(sample: zenoh.Sample) -> None:
            self._dispatch(self.suffix(sample.key_expr), handler, sample.payload.to_bytes())

        return self._declare_subscriber(suffix, on_sample, False)

    def subscribe_raw(self, suffix: str, handler: Callable[..., None], *, history: bool = False, stamped: bool = False):
        """Undecoded samples as (key suffix, payload): `earl tail` and tools. `stamped=True` adds a third
        argument, the sample's Zenoh timestamp in Unix nanoseconds (the publisher's, else the router's)."""
        self._check_open()

        def on_sample(sample: zenoh.Sample) -> None:
            key = self.suffix(sample.key_expr)
            if stamped:
                self._dispatch(key, handler, key, sample.payload.to_bytes(), _unix_ns(sample.timestamp))
            else:
                self._dispatch(key, handler, key, sample.payload.to_bytes())

        return self._declare_subscriber(suffix, on_sample, history)

    def receive_all(self, suffix: str, *, capacity: int, on_miss: Callable[[str, int], None]) -> SampleStream:
        """Every sample on `suffix` (wildcards allowed), for a consumer that must lose nothing (the recorder):
        the cached history of every advanced publisher first, then live samples, with gaps refilled from
        the publishers' caches. Samples wait in a Zenoh FIFO of `capacity` (filled on Zenoh's threads
        without Python's lock) until `SampleStream.next()` takes them; `on_miss(source, count)` (a Zenoh
        thread) is told of samples a cache could no longer refill."""
        self._check_open()
        sub = zenoh.ext.declare_advanced_subscriber(
            self.session,
            self.key(suffix),
            zenoh.handlers.FifoChannel(capacity),
            history=zenoh.ext.HistoryConfig(detect_late_publishers=True),
            recovery=zenoh.ext.RecoveryConfig(periodic_queries=None, heartbeat=True),
            subscriber_detection=True,
        )

        def missed(miss) -> None:
            self._dispatch("miss", on_miss, f"{miss.source.zid}/{miss.source.eid}", miss.nb)

        listener = sub.sample_miss_listener(missed)
        with self._lock:
            self._entities += [listener, sub]
        return SampleStream(self, sub)

    def fetch_cached(
        self, suffix: str, handler: Callable[[str, bytes, int | None], None], *, timeout: float = 30.0
    ) -> int:
        """Ask every advanced publisher's cache on `suffix` (wildcards allowed) for all it holds, directly:
        one query on the caches' own keys (zenoh-ext serves a cache on `<key>/@adv/...`), its replies through
        a Zenoh FIFO; `handler(key suffix, payload, Unix ns)` on this thread for each. Returns the count.
        (An advanced subscriber's own history fetch was seen to come back without a busy publisher's whole
        cache: 0 of 20,000 cached steps in 3 of 3 tries here, while this query brought all of them.)"""
        self._check_open()
        replies = self.session.get(
            f"{self.key(suffix)}/@adv/**",
            zenoh.handlers.FifoChannel(FETCH_CAPACITY),
            consolidation=zenoh.ConsolidationMode.NONE,
            accept_replies=zenoh.ReplyKeyExpr.ANY,
            timeout=timeout,
        )
        count = 0
        for reply in replies:
            sample = reply.ok
            if sample is None:
                continue
            count += 1
            key = self.suffix(sample.key_expr)
            self._dispatch(key, handler, key, sample.payload.to_bytes(), _unix_ns(sample.timestamp))
        return count

    def undeclare(self, entity: Any) -> None:
        """End one subscription of this bus before close() (a subscriber that was only needed a while)."""
        with self._lock:
            if entity not in self._entities:
                return
            self._entities.remove(entity)
        try:
            entity.undeclare()
        except zenoh.ZError:
            pass

    def _dispatch(self, key: str, handler: Callable, *args) -> None:
        try:
            handler(*args)
        except Exception as e:  # a handler bug must not kill the subscription
            self._errors.warn(key, f"handler {getattr(handler, '__qualname__', handler)} failed: {e!r}")

    def _declare_subscriber(self, suffix: str, on_sample: Callable, history: bool, *, batched: bool = False):
        if batched and not history:
            sub = self.session.declare_subscriber(self.key(suffix), zenoh.handlers.FifoChannel(BATCHED_CAPACITY))
            threading.Thread(target=_drain, args=(sub.handler, on_sample), name=f"bus:{suffix}", daemon=True).start()
        elif history:
            sub = zenoh.ext.declare_advanced_subscriber(
                self.session, self.key(suffix), on_sample, history=zenoh.ext.HistoryConfig(detect_late_publishers=True)
            )
        else:
            sub = self.session.declare_subscriber(self.key(suffix), on_sample)
        with self._lock:
            self._entities.append(sub)
        return sub

    # --- presence -----------------------------------------------------------------------------------

    def announce(self) -> None:
        """Declare this process's liveliness token (for a Bus connected with announce=False)."""
        self._check_open()
        if not self._tokens:
            self._declare_tokens()

    def _declare_tokens(self) -> None:
        self._tokens = declare_alive_tokens(self.session, self.rig_id, self.process)

    def alive(self, timeout: float = 3.0) -> set[str]:
        """Names of the processes of this rig whose liveliness token is present now.

        A liveliness query sometimes completes at once with no replies at all, even with tokens present
        (seen with zenoh 1.10 clients shortly after other sessions came and went); an empty answer is
        therefore asked again until `timeout`, so an empty set means "none seen for `timeout` seconds".
        A non-empty answer comes at once: a session that has just connected holds its own token at once and
        the others' a moment later, so wait for the name you expect rather than asking once.
        """
        self._check_open()
        deadline = time.monotonic() + timeout
        while True:
            names = set()
            left = max(0.05, deadline - time.monotonic())
            for reply in self.session.liveliness().get(self.key("alive/*"), timeout=left):
                if reply.ok is not None:
                    names.add(str(reply.ok.key_expr).rsplit("/", 1)[-1])
            if names or time.monotonic() >= deadline:
                return names
            time.sleep(0.05)

    def present(self, process: str, timeout: float = 1.0) -> bool:
        """Whether `alive/<process>` is declared now: one query, so a False is quick but can be a miss
        (see alive()); use it for guards that would rather start than hang."""
        self._check_open()
        replies = self.session.liveliness().get(self.key(f"alive/{process}"), timeout=timeout)
        return any(reply.ok is not None for reply in replies)

    def instances(self, timeout: float = 3.0) -> dict[str, int]:
        """How many sessions announce each process name now: 2 means a process is running twice."""
        self._check_open()
        deadline = time.monotonic() + timeout
        while True:
            sessions: dict[str, set[str]] = {}
            left = max(0.05, deadline - time.monotonic())
            for reply in self.session.liveliness().get(self.key("alive/*/*"), timeout=left):
                if reply.ok is not None:
                    name, zid = str(reply.ok.key_expr).rsplit("/", 2)[-2:]
                    sessions.setdefault(name, set()).add(zid)
            if sessions or time.monotonic() >= deadline:
                return {name: len(zids) for name, zids in sessions.items()}
            time.sleep(0.05)

    def watch_alive(self, handler: Callable[[str, bool], None]):
        """`handler(process, alive)` on every arrival and departure, starting with those present."""
        self._check_open()

        def on_sample(sample: zenoh.Sample) -> None:
            name = str(sample.key_expr).rsplit("/", 1)[-1]
            self._dispatch("alive", handler, name, sample.kind == zenoh.SampleKind.PUT)

        sub = self.session.liveliness().declare_subscriber(self.key("alive/*"), on_sample, history=True)
        with self._lock:
            self._entities.append(sub)
        return sub

    # --- lifecycle ----------------------------------------------------------------------------------

    def _check_open(self) -> None:
        if self.closed:
            raise BusError(f"the bus of {self.process!r} is closed")

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        if self._log_handler is not None:
            logging.getLogger().removeHandler(self._log_handler)
        for entity in self._entities:
            try:
                entity.undeclare()
            except zenoh.ZError:
                pass
        for token in self._tokens:
            token.undeclare()
        if self.session is not None:  # None: a LoopbackBus, whose hub is the transport
            self.session.close()

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


BATCHED_CAPACITY = 100_000  # samples a batched subscription holds before Zenoh's thread waits for it
FETCH_CAPACITY = 100_000  # replies a cache fetch holds before Zenoh's thread waits for its consumer


def _drain(channel: Any, on_sample: Callable) -> None:
    """A batched subscription's thread: wait for a sample without Python's lock, then take every sample
    that queued meanwhile while holding it."""
    while True:
        try:
            sample = channel.recv()
        except zenoh.ZError:  # undeclared (Bus.close): the subscription has ended
            return
        while sample is not None:
            on_sample(sample)
            sample = channel.try_recv()


class SampleStream:
    """The samples of `Bus.receive_all`, one at a time, on the consumer's own thread."""

    def __init__(self, bus: Bus, subscriber: Any) -> None:
        self._bus = bus
        self._subscriber = subscriber  # kept: dropping it would undeclare it
        self._channel = subscriber.handler  # received from, not the subscriber: close() may undeclare that

    def next(self) -> tuple[str, bytes, int | None, str | None] | None:
        """(key suffix, payload, Zenoh timestamp in Unix ns, publisher id or None); blocks until one comes
        (without holding Python's lock); None once the bus is closed."""
        try:
            sample = self._channel.recv()
        except Exception:  # the subscriber was undeclared (Bus.close): the stream has ended
            return None
        info = sample.source_info
        source = None if info is None else f"{info.source_id.zid}/{info.source_id.eid}"
        return self._bus.suffix(sample.key_expr), sample.payload.to_bytes(), _unix_ns(sample.timestamp), source
