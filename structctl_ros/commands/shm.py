"""``structctl shm clean [--dir DIR]``: remove the Fast DDS shared-memory files of dead processes.

A node that was killed (SIGKILL, a crash, the fault drills of ``structctl selftest``)
leaves its shared-memory segment and ports in ``/dev/shm``, in RAM. Files whose owner is
alive are never touched (:func:`structctl_ros.nodes.dds_shm.remove_zombie_shm`).
"""
from __future__ import annotations

import argparse
from pathlib import Path

from ..nodes.dds_shm import SHM_DIR, remove_zombie_shm

__all__ = ["add_parser", "run"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``shm`` subcommand."""
    p = subparsers.add_parser("shm", help="remove the Fast DDS shared-memory files of dead processes",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("action", choices=["clean"], help="clean: remove the files of dead processes")
    p.add_argument("--dir", type=Path, default=SHM_DIR, help=f"shared-memory directory (default {SHM_DIR})")
    return p


def run(args) -> int:
    removed = remove_zombie_shm(args.dir)
    print(f"removed {removed} file(s) of dead processes from {args.dir}")
    return 0
