"""Stale Fast DDS shared-memory files left by killed processes.

A Fast DDS participant keeps a shared-memory segment (``fastdds_<16 hex>``) and opens
listening ports (``fastdds_port<N>`` with ``sem.fastdds_port<N>_mutex``) under
``/dev/shm``; each is guarded by a lock file (``..._el`` or ``..._sl``) that its owner holds
with ``flock`` while it lives. A SIGKILLed process never removes them (the fault drills
kill dozens of processes per run), and they stay in RAM-backed tmpfs, ~0.5 MB each.

:func:`remove_zombie_shm` removes every such file whose lock nobody holds, the same rule as
Fast DDS's own ``fastdds shm clean`` (whose command-line tool needs ``psutil`` for an
unrelated sub-command).
"""
from __future__ import annotations

import fcntl
import os
import re
from pathlib import Path

__all__ = ["remove_zombie_shm"]

SHM_DIR = Path("/dev/shm")
_SEGMENT_LOCK = re.compile(r"^fastdds_[0-9a-z]{16}_(el|sl)$")
_PORT_LOCK = re.compile(r"^fastdds_port\d{1,5}_(el|sl)$")


def _locked(path: Path) -> bool:
    """True when a live process holds ``path``'s flock (or it cannot be opened)."""
    try:
        with open(path, "ab") as fd:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return False
    except OSError:
        return True


def _remove(*paths: Path) -> int:
    gone = 0
    for path in paths:
        try:
            os.remove(path)
            gone += 1
        except FileNotFoundError:
            pass
    return gone


def remove_zombie_shm(shm_dir: Path = SHM_DIR) -> int:
    """Remove the Fast DDS segments and ports of dead processes from ``shm_dir``.

    Returns the number of files removed. Files whose lock is held are left alone.
    """
    shm_dir = Path(shm_dir)
    try:
        names = sorted(os.listdir(shm_dir))
    except FileNotFoundError:
        return 0
    removed = 0
    for name in names:
        lock = shm_dir / name
        if _SEGMENT_LOCK.match(name) and not _locked(lock):
            removed += _remove(lock, shm_dir / name[:-3])
        elif _PORT_LOCK.match(name) and not _locked(lock):
            port = name[:-3]
            removed += _remove(lock, shm_dir / port, shm_dir / f"sem.{port}_mutex")
    return removed
