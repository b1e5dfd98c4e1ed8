"""The learning curve of a rig's live run, from another machine. Needs only `pip install eclipse-zenoh`.

Connects as a Zenoh client to the rig's router (its remote endpoint, with a read-only user's usrpwd
credentials), asks the agent's history cache for every finished trial of the current run, then follows
new trials as they finish. Prints one line a trial (steps, and the moving average of 6 trials that
`earl reproduce` and the dashboard draw); `--plot FILE.png` also draws the curve (needs matplotlib).

    python remote_learning_curve.py --connect tls/rig-host:7448 --credentials analyst.txt \
        --tls-ca rig-ca.pem [--tls-cert me.pem --tls-key me.key]

Key and schema (docs/bus.md): `earl/<rig_id>/agent/trial`, JSON objects with schema "agent.trial/1" and the
fields session, setting, run, trial, steps, capped, env_reward, social_reward, social_events.
"""

from __future__ import annotations

import argparse
import json
import queue
import sys
import time

import zenoh
import zenoh.ext

WIDTH = 6  # trials in the moving average (the paper's smoothing)


def client_config(
    endpoint: str,
    user: str | None,
    password: str | None,
    tls_ca: str | None = None,
    tls_cert: str | None = None,
    tls_key: str | None = None,
) -> zenoh.Config:
    conf = {
        "mode": "client",
        "connect": {"endpoints": [endpoint], "timeout_ms": 5000, "exit_on_failure": True},
        "scouting": {"multicast": {"enabled": False}},
    }
    transport = {}
    if user:
        transport["auth"] = {"usrpwd": {"user": user, "password": password or ""}}
    tls = {}
    if tls_ca:  # the CA that signed the router's certificate (else the system's web roots)
        tls["root_ca_certificate"] = tls_ca
    if tls_cert:  # mTLS: this machine's certificate, signed by the CA the router trusts
        tls.update(connect_certificate=tls_cert, connect_private_key=tls_key, enable_mtls=True)
    if tls:
        transport["link"] = {"tls": tls}
    if transport:
        conf["transport"] = transport
    return zenoh.Config.from_json5(json.dumps(conf))


def login(path: str, user: str | None) -> tuple[str, str]:
    """(user, password) from a credentials file (`user:password` lines, `#` comments), as the rig's own tools
    read it (rig.bus.login, docs/security.md): `user`'s line, else the first."""
    with open(path) as f:
        lines = [line.strip() for line in f if line.strip() and not line.strip().startswith("#")]
    users = dict(line.partition(":")[::2] for line in lines if ":" in line)
    if not users or (user is not None and user not in users):
        sys.exit(f"{path} has no user:password line" + (f" for {user!r}" if user else ""))
    return (user, users[user]) if user is not None else next(iter(users.items()))


def moving_average(steps: dict[int, float], trial: int, width: int = WIDTH) -> float:
    """The smoothing of docs/experiments.md, restated so that this script needs only zenoh (the library's is
    `rig.experiment.analysis.moving_average`, and a test holds the two equal): centred, the mean over trials
    trial-3 .. trial+2 of those that have arrived. At the newest trial that is trial-3 .. trial, as at the
    right edge of the dashboard's curve; it fills in as later trials come."""
    near = [steps[t] for t in range(trial - width // 2, trial + width - width // 2) if t in steps]
    return sum(near) / len(near)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--connect", default="tcp/127.0.0.1:7447", help="the rig router's endpoint")
    parser.add_argument("--rig-id", default="rig0")
    parser.add_argument("--credentials", metavar="FILE", help="user:password lines: --user's line, else the first")
    parser.add_argument("--user", help="usrpwd user, a read-only analyst (default: the first of --credentials)")
    parser.add_argument("--password", help="--user's password (visible in ps: prefer --credentials)")
    parser.add_argument("--password-file", help=argparse.SUPPRESS)  # before --credentials; now refused
    parser.add_argument("--tls-ca", help="CA certificate (PEM) that signed the router's, for a tls/ endpoint")
    parser.add_argument("--tls-cert", help="this machine's certificate (PEM), if the router asks for one (mTLS)")
    parser.add_argument("--tls-key", help="the private key (PEM) of --tls-cert")
    parser.add_argument("--count", type=int, default=0, help="stop after this many trials (default: follow)")
    parser.add_argument("--timeout", type=float, default=0.0, help="stop after this many seconds (default: never)")
    parser.add_argument("--plot", metavar="PNG", help="also save the curve as an image (needs matplotlib)")
    args = parser.parse_args(argv)
    if args.password_file:
        parser.error(
            "--password-file is gone: give --credentials FILE with user:password lines, as the rig's "
            "own tools take (a file holding just the password becomes 'analyst:PASSWORD')"
        )
    user, password = args.user, args.password
    if args.credentials:
        user, password = login(args.credentials, args.user)
    try:
        session = zenoh.open(client_config(args.connect, user, password, args.tls_ca, args.tls_cert, args.tls_key))
    except zenoh.ZError as e:
        print(f"cannot connect to {args.connect}: {e} (right endpoint and credentials?)", file=sys.stderr)
        return 1
    trials: queue.Queue = queue.Queue()

    def on_trial(sample: zenoh.Sample) -> None:
        try:
            message = json.loads(sample.payload.to_bytes())
        except (ValueError, RecursionError):
            return
        if isinstance(message, dict) and str(message.get("schema", "")).split("/")[0] == "agent.trial":
            trials.put(message)

    key = f"earl/{args.rig_id}/agent/trial"
    subscriber = zenoh.ext.declare_advanced_subscriber(
        session, key, on_trial, history=zenoh.ext.HistoryConfig(detect_late_publishers=True)
    )
    deadline = time.monotonic() + args.timeout if args.timeout > 0 else None
    runs: dict[str, dict[int, int]] = {}  # session -> trial -> steps (the cache may repeat or reorder)
    current = None
    printed = 0
    print("session\ttrial\tsteps\tmean6", flush=True)
    try:
        while args.count <= 0 or printed < args.count:
            wait = 0.5 if deadline is None else min(0.5, deadline - time.monotonic())
            if wait <= 0:
                break
            try:
                t = trials.get(timeout=wait)
            except queue.Empty:
                continue
            curve = runs.setdefault(t["session"], {})
            if t["trial"] in curve:
                continue
            curve[t["trial"]] = t["steps"]
            current = t["session"]
            print(f"{t['session']}\t{t['trial']}\t{t['steps']}\t{moving_average(curve, t['trial']):.1f}", flush=True)
            printed += 1
    except KeyboardInterrupt:
        pass
    finally:
        subscriber.undeclare()
        session.close()
    if args.plot and current is not None:
        import matplotlib  # optional: only for --plot

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        curve = runs[current]
        xs = sorted(curve)
        ys = [curve[n] for n in xs]
        smooth = [moving_average(curve, n) for n in xs]
        fig, ax = plt.subplots(figsize=(7, 4))
        ax.plot(xs, ys, alpha=0.3, label="steps")
        ax.plot(xs, smooth, label=f"moving average ({WIDTH})")
        ax.set_xlabel("trial")
        ax.set_ylabel("steps to food")
        ax.set_title(current)
        ax.legend()
        fig.savefig(args.plot, dpi=100)
        print(f"saved {args.plot}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
