"""`earl-router`: the rig's Zenoh router; every other process connects to it as a client.

The router listens on loopback (`router.listen`) for the rig's own processes. An optional
`router.remote_listen` endpoint (`tls/` with a certificate, optionally mTLS; or plain `tcp/`) serves
analysis machines. With a remote endpoint, or `router.require_credentials`, the router asks every client
to log in (Zenoh usrpwd applies to all listeners, it cannot be set per endpoint) and `access_control`
binds each kind of user to where it comes from: `router.local_users` get full access only through the
loopback interface over the loopback endpoint's protocol; `router.readonly_users` (over the TLS endpoint
only, when it is TLS; with `router.readonly_common_names`, only with those certificates) may only
subscribe, query history and watch liveliness: their puts, deletes, queryables and liveliness tokens
are dropped at the router. Everything else is denied. High-rate streams to remote links are
downsampled per session (`router.remote_max_rate_hz`). With `rig.keep_face_video = false` (a study
participant without consent to keep face video) remote links get no `camera/preview` at all.
docs/security.md has the threat model.

The effective Zenoh configuration is plain JSON (valid JSON5): `--print-config` / `--write-config PATH`
emit it so that `zenohd -c PATH` can stand in for this process (docs/security.md).
"""

from __future__ import annotations

import argparse
import json
import logging
import socket
import sys
import threading
from pathlib import Path
from typing import Any

import zenoh

from rig.bus import Bus, BusError, declare_alive_tokens, read_credentials, zenoh_reason
from rig.config import ConfigError, RigConfig
from rig.messages import IMAGE_KEYS
from rig.owner import AlreadyRunning, describe_running, lock_path
from rig.service import Context, ServiceDefinition, run_service

log = logging.getLogger("earl.router")

# Zenoh's access-control message kinds (1.x). Read-only subjects may send the first group towards the
# router and receive the second group from it.
READ_INGRESS = ["declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query"]
READ_EGRESS = ["put", "delete", "reply", "declare_queryable", "liveliness_token", "declare_subscriber"]
ALL_MESSAGES = sorted(set(READ_INGRESS) | set(READ_EGRESS) | {"put"})


def rig_key_exprs(rig_id: str) -> list[str]:
    # `**` does not match verbatim `@` chunks, and zenoh.ext advanced pub/sub keeps its caches and
    # publisher tokens under `<key>/@adv/...`: without the second pattern late joiners get no history.
    return [f"earl/{rig_id}/**", f"earl/{rig_id}/**/@adv/**"]


# Streams published at up to the agent's step rate; remote sessions get at most remote_max_rate_hz of each.
DOWNSAMPLED_KEYS = ["agent/step", "face/expression", "emotion/state", "head/state", "camera/preview"]


def protocol(endpoint: str) -> str:
    return endpoint.split("/", 1)[0]


def requires_login(cfg: RigConfig) -> bool:
    return cfg.router.remote_listen is not None or cfg.router.require_credentials


def remote_links(cfg: RigConfig) -> dict[str, list[str]]:
    """A Zenoh filter selecting the links of remote clients: the TLS protocol when the remote endpoint is
    TLS, else (plain tcp, as the loopback endpoint) every interface of this machine but the loopback ones."""
    remote = cfg.router.remote_listen
    if remote is not None and protocol(remote) != protocol(cfg.router.listen):
        return {"link_protocols": [protocol(remote)]}
    interfaces = sorted(name for _, name in socket.if_nameindex() if name not in cfg.router.loopback_interfaces)
    return {"interfaces": interfaces}


def access_control(cfg: RigConfig) -> dict[str, Any]:
    router = cfg.router
    keys = rig_key_exprs(cfg.rig.rig_id)
    # Local users only through a loopback interface over the loopback endpoint's protocol: their password
    # is worth nothing from another machine, nor over the TLS endpoint.
    local = {
        "id": "local-users",
        "usernames": list(router.local_users),
        "interfaces": list(router.loopback_interfaces),
        "link_protocols": [protocol(router.listen)],
    }
    subjects, policies = [local], [{"id": "rig-processes", "rules": ["rig-full"], "subjects": ["local-users"]}]
    if router.remote_listen is not None:
        readonly: dict[str, Any] = {"id": "readonly-users", "usernames": list(router.readonly_users)}
        if protocol(router.remote_listen) != protocol(router.listen):
            readonly["link_protocols"] = [protocol(router.remote_listen)]  # never over the loopback endpoint
        if router.readonly_common_names:
            readonly["cert_common_names"] = list(router.readonly_common_names)
        subjects.append(readonly)
        policies.append(
            {"id": "analysis", "rules": ["read-only-ingress", "read-only-egress"], "subjects": ["readonly-users"]}
        )
    rules = [
        {
            "id": "rig-full",
            "messages": ALL_MESSAGES,
            "flows": ["ingress", "egress"],
            "permission": "allow",
            "key_exprs": keys,
        },
        {
            "id": "read-only-ingress",
            "messages": READ_INGRESS,
            "flows": ["ingress"],
            "permission": "allow",
            "key_exprs": keys,
        },
        {
            "id": "read-only-egress",
            "messages": READ_EGRESS,
            "flows": ["egress"],
            "permission": "allow",
            "key_exprs": keys,
        },
    ]
    if router.remote_listen is not None and not cfg.rig.keep_face_video:
        # no consent to keep face video: no camera frame leaves the machine (a deny outranks the allow)
        rules.append(
            {
                "id": "no-face-video",
                "messages": ["put", "reply"],
                "flows": ["egress"],
                "permission": "deny",
                "key_exprs": [f"earl/{cfg.rig.rig_id}/{key}{tail}" for key in IMAGE_KEYS for tail in ("", "/@adv/**")],
            }
        )
        policies.append({"id": "no-face-video-remote", "rules": ["no-face-video"], "subjects": ["readonly-users"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def downsampling(cfg: RigConfig) -> list[dict[str, Any]]:
    """Per-session caps on what remote links receive of the high-rate streams (none without a remote endpoint)."""
    hz = cfg.router.remote_max_rate_hz
    if cfg.router.remote_listen is None or hz <= 0:
        return []
    links = remote_links(cfg)
    if not any(links.values()):  # plain tcp on a machine with no other interface: nothing is remote
        return []
    rules = [{"key_expr": f"earl/{cfg.rig.rig_id}/{key}", "freq": float(hz)} for key in DOWNSAMPLED_KEYS]
    return [{"id": "remote-streams", **links, "messages": ["put"], "flows": ["egress"], "rules": rules}]


def tls_config(cfg: RigConfig) -> dict[str, Any]:
    router = cfg.router
    tls: dict[str, Any] = {
        "listen_certificate": _absolute(router.tls_certificate),
        "listen_private_key": _absolute(router.tls_private_key),
    }
    if router.tls_client_ca is not None:
        tls.update(root_ca_certificate=_absolute(router.tls_client_ca), enable_mtls=True)
    return tls


def _absolute(path: str) -> str:
    return str(Path(path).expanduser().resolve())


def zenoh_config(cfg: RigConfig) -> dict[str, Any]:
    """The router's whole Zenoh configuration as a JSON-able dict (what `--print-config` prints)."""
    router = cfg.router
    listen = [router.listen] + ([router.remote_listen] if router.remote_listen else [])
    conf: dict[str, Any] = {
        "mode": "router",
        "listen": {"endpoints": listen},
        "connect": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": True}},
        "timestamping": {"enabled": True},  # advanced publishers need timestamps for their caches
    }
    transport: dict[str, Any] = {}
    if requires_login(cfg):
        transport["auth"] = {"usrpwd": {"dictionary_file": _absolute(router.credentials_file)}}
        conf["access_control"] = access_control(cfg)
    if router.remote_listen is not None and protocol(router.remote_listen) == "tls":
        transport["link"] = {"tls": tls_config(cfg)}
    if transport:
        conf["transport"] = transport
    limits = downsampling(cfg)
    if limits:
        conf["downsampling"] = limits
    return conf


def check_credentials(cfg: RigConfig) -> None:
    """Fail at start, naming the key, if the usrpwd file cannot serve the configured users."""
    router = cfg.router
    if router.remote_listen is not None and protocol(router.remote_listen) == "tls":
        for key in ("tls_certificate", "tls_private_key", "tls_client_ca"):
            path = getattr(router, key)
            if path is not None and not Path(path).expanduser().is_file():
                raise ConfigError(f"config key router.{key}: {path} is not a readable file")
    if not requires_login(cfg):
        return
    try:
        users = read_credentials(router.credentials_file)
    except ConfigError as e:
        raise ConfigError(f"config key router.credentials_file: cannot use {router.credentials_file}: {e}") from e
    if not any(user in users for user in router.local_users):
        raise ConfigError(
            f"config key router.local_users: none of {router.local_users} has a line in "
            f"{router.credentials_file}, so the rig's own processes could not log in"
        )


def open_router(cfg: RigConfig) -> zenoh.Session:
    """A router-mode session with the rig's configuration: what `earl-router` runs, and what tests open in
    their own process (`build_config({"router": {"listen": ...}})`), so both route the same way."""
    conf = zenoh_config(cfg)
    try:
        return zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
    except zenoh.ZError as e:
        raise BusError(
            f"cannot open the router on {conf['listen']['endpoints']}: {zenoh_reason(e)}; "
            "is another router already listening there?"
        ) from e


class RouterService:
    """Holds the router session and its liveliness tokens until stopped."""

    def __init__(self, cfg: RigConfig) -> None:
        self.cfg = cfg
        self.session: zenoh.Session | None = None
        self._tokens: list = []
        self._stopped = threading.Event()

    def start(self) -> None:
        check_credentials(self.cfg)
        self.session = open_router(self.cfg)
        # The router's own session counts as a local, fully trusted face: its token needs no login.
        self._tokens = declare_alive_tokens(self.session, self.cfg.rig.rig_id, "router")
        log.info(
            "router for rig %s listening on %s",
            self.cfg.rig.rig_id,
            ", ".join(filter(None, [self.cfg.router.listen, self.cfg.router.remote_listen])),
        )
        if self.cfg.router.remote_listen:
            log.info(
                "remote endpoint %s: usrpwd login required; read-only users %s",
                self.cfg.router.remote_listen,
                ", ".join(self.cfg.router.readonly_users),
            )
        elif self.cfg.router.require_credentials:
            log.info(
                "usrpwd login required on the loopback endpoint for users %s", ", ".join(self.cfg.router.local_users)
            )

    def wait(self) -> None:
        self._stopped.wait()

    def stop(self) -> None:
        self._stopped.set()

    def close(self) -> None:
        for token in self._tokens:
            token.undeclare()
        self._tokens = []
        if self.session is not None:
            self.session.close()
            self.session = None


def check(cfg: RigConfig) -> list[str]:
    problems = []
    if cfg.router.remote_listen and not cfg.router.readonly_users:
        problems.append(
            "config key router.readonly_users: [] is not allowed when router.remote_listen is set; "
            "expected at least one user name (the analysis machines' login)"
        )
    try:
        check_credentials(cfg)
    except ConfigError as e:
        problems.append(str(e))
    return problems


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--print-config", action="store_true", help="print the Zenoh config (JSON5) and exit")
    parser.add_argument("--write-config", metavar="PATH", help="write the Zenoh config (JSON5) to PATH and exit")


class RouterRun:
    def __init__(self, ctx: Context) -> None:
        cfg, args = ctx.cfg, ctx.args
        self.service = None
        if args.print_config or args.write_config:
            text = json.dumps(zenoh_config(cfg), indent=2) + "\n"
            if args.write_config:
                Path(args.write_config).write_text(text)
                print(f"wrote {args.write_config}; run it with: zenohd -c {args.write_config}", file=sys.stderr)
            else:
                sys.stdout.write(text)
            return
        self.service = RouterService(cfg)
        try:
            self.service.start()
        except BusError as e:
            if port_answers(cfg):
                raise AlreadyRunning(describe_running(cfg, "router", "its port is taken")) from e
            raise

    def run(self, stop: threading.Event) -> None:
        if self.service is not None:
            stop.wait()

    def close(self) -> None:
        if self.service is not None:
            self.service.close()
            log.info("router stopped")


def port_answers(cfg: RigConfig) -> bool:
    """Whether a Zenoh router already answers on router.listen (then we are a second one)."""
    try:
        with Bus.connect(
            cfg.router.listen, process="probe", rig_id=cfg.rig.rig_id, announce=False, log_to_bus=False, timeout=1.0
        ):
            return True
    except BusError:
        return False


def lock(args: argparse.Namespace, cfg: RigConfig):
    return None if args.print_config or args.write_config else lock_path(cfg, "router")


SERVICE = ServiceDefinition(
    name="router",
    description=__doc__.split("\n")[0],
    build=RouterRun,
    check=check,
    add_arguments=add_arguments,
    on_bus=False,
    stop_bound_s=5.0,
    lock=lock,
)


def main(argv: list[str] | None = None) -> int:
    return run_service(SERVICE, argv)


if __name__ == "__main__":
    sys.exit(main())
