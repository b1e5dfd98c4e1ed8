"""One rig, one owner: lock files that say which process of which rig runs, and who started it.

Each process of a rig holds an exclusive `flock` on `<session_dir>/.earl-<rig_id>-<name>.lock` for as
long as it runs (the head emulator, which has no config, locks `<its link>.lock`); `earl up` holds
`<rig_id>-up.lock`. The file holds one JSON line: pid, name, rig, endpoint, who started it (`earl up`
with its pid, systemd, or by hand) and when. The kernel drops a lock when its holder dies, even by
`kill -9`, so a stale file is never mistaken for a running process. Together with the router's port and
the liveliness token checked on the bus (rig.service), this is how a second `earl up`, a unit started
beside `earl up`, or a leftover router is refused before it touches anything (docs/config.md, rig.*).
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rig.config import ConfigError, RigConfig

EXIT_ALREADY_RUNNING = 3  # distinct from a bad configuration (2): `earl up` and systemd restart neither


class AlreadyRunning(RuntimeError):
    """This rig already has a process of this name: the message names it and how to stop it."""


UP_NAME = "up"
UP_PID_ENV = "EARL_UP_PID"  # set by `earl up` for its children: who started them


def owners_dir(cfg: RigConfig) -> Path:
    return Path(cfg.rig.session_dir).expanduser().resolve()


def lock_path(cfg: RigConfig | None, name: str) -> Path | None:
    """A hidden file beside the session directories (which are directories: listings skip it)."""
    return owners_dir(cfg) / f".earl-{cfg.rig.rig_id}-{name}.lock" if cfg is not None else None


DIRECTORY_OWNERS = ("agent", "recorder")  # the processes that write session directories


def directory_lock_path(cfg: RigConfig, name: str) -> Path:
    """The lock of the process that writes the session directory (`name`: agent, recorder), whatever the rig
    id: two rigs on one `rig.session_dir` would resume each other's sessions and share their files."""
    return owners_dir(cfg) / f".earl-{name}.lock"


def acquire_directory(cfg: RigConfig, name: str) -> OwnerLock:
    """Take `name`'s session-directory lock; AlreadyRunning when it, or another writer of the directory, is
    held by a process of another rig (one rig per rig.session_dir)."""
    lock = acquire(directory_lock_path(cfg, name), name, cfg)
    for other in DIRECTORY_OWNERS:
        info = holder(directory_lock_path(cfg, other)) if other != name else None
        if info and info.get("rig") not in (None, cfg.rig.rig_id):
            lock.release()
            raise AlreadyRunning(
                f"{owners_dir(cfg)} is the session directory of rig {info['rig']}, whose "
                f"{describe(info, other)}; give each rig its own rig.session_dir "
                f"[lock {directory_lock_path(cfg, other)}]"
            )
    return lock


def started_by() -> str:
    if os.environ.get(UP_PID_ENV):
        return f"earl up (pid {os.environ[UP_PID_ENV]})"
    if os.environ.get("INVOCATION_ID"):
        return "systemd"
    return "hand"


@dataclass
class OwnerLock:
    path: Path
    fd: int | None  # None: the disk was too full to create the file; the bus's liveliness check still holds

    def release(self) -> None:
        if self.fd is None:
            return
        try:
            os.ftruncate(self.fd, 0)  # the file stays (others may have it open); its content goes
        except OSError:
            pass
        os.close(self.fd)


DISK_FULL = (errno.ENOSPC, errno.EDQUOT)


def holder(path: Path) -> dict[str, Any] | None:
    """What holds the lock at `path` now (its JSON line), or None if nobody does."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                return json.loads(os.pread(fd, 4096, 0).decode() or "{}")
            except ValueError:
                return {}
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)


def describe(info: dict[str, Any], name: str, how: bool = True) -> str:
    by = info.get("started_by", "?")
    text = f"{name} (pid {info.get('pid', '?')}, started by {by}, since {info.get('since', '?')})"
    if how:
        text += "; stop it with `earl stop`" + (" (or `systemctl stop earl-rig.target`)" if by == "systemd" else "")
    return text


def describe_running(cfg: RigConfig, name: str, where: str) -> str:
    info = holder(lock_path(cfg, name)) if cfg is not None else None
    what = describe(info, name) if info else f"{name}; stop it with `earl stop`"
    return f"rig {cfg.rig.rig_id} already has a running {what} [{where}, {cfg.rig.connect}]"


def acquire(path: Path, name: str, cfg: RigConfig | None) -> OwnerLock:
    """Take the lock or raise AlreadyRunning naming the holder. A full disk never stops a process here: the
    lock is the flock, not the file's content, and a file that cannot even be created is done without."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except (FileExistsError, NotADirectoryError) as e:  # a regular file where a directory should be
        raise ConfigError(
            f"config key rig.session_dir: {path.parent} cannot be a directory ({e.strerror}: "
            f"{e.filename}); choose a directory path"
        ) from e
    except PermissionError as e:
        raise ConfigError(f"config key rig.session_dir: {path.parent} is not writable ({e.strerror})") from e
    except OSError as e:
        if e.errno not in DISK_FULL:
            raise
        return OwnerLock(path, None)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        try:
            info = json.loads(os.pread(fd, 4096, 0).decode() or "{}")
        except ValueError:
            info = {}
        os.close(fd)
        rig = f"rig {cfg.rig.rig_id}" if cfg is not None else "this rig"
        other = info.get("rig")
        if cfg is not None and other is not None and other != cfg.rig.rig_id:  # the session directory's lock
            raise AlreadyRunning(
                f"{owners_dir(cfg)} is the session directory of rig {other}, whose "
                f"{describe(info, name)}; give each rig its own rig.session_dir "
                f"[lock {path}]"
            ) from None
        raise AlreadyRunning(f"{rig} already has a running {describe(info, name)} [lock {path}]") from None
    info = {
        "pid": os.getpid(),
        "name": name,
        "started_by": started_by(),
        "since": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "cwd": os.getcwd(),
    }
    if cfg is not None:
        info.update(rig=cfg.rig.rig_id, endpoint=cfg.rig.connect)
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
    except OSError as e:  # held all the same; `earl status` then names no pid for it
        if e.errno not in DISK_FULL:
            os.close(fd)
            raise
    return OwnerLock(path, fd)


def running(cfg: RigConfig, names: list[str], extra: dict[str, Path] | None = None) -> dict[str, dict[str, Any]]:
    """name -> holder info for every process of this rig whose lock is held now."""
    paths = {name: lock_path(cfg, name) for name in names}
    paths.update(extra or {})
    found = {}
    for name, path in paths.items():
        info = holder(path) if path is not None else None
        if info is not None:
            found[name] = info
    return found
