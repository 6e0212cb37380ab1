"""``structctl``: the command-line entry point.

Each subcommand lives in :mod:`structctl_ros.commands.<name>` and exposes
``add_parser(subparsers) -> argparse.ArgumentParser`` and ``run(args) -> int``.
A :class:`~structctl_ros.core.errors.StructCtlError` is printed as one clear line
(exit code 2), never as a traceback.
"""
from __future__ import annotations

import argparse
import importlib
import sys
from typing import Sequence

from structctl_ros.core.errors import StructCtlError

SUBCOMMANDS = ("model", "design", "run", "bag", "selftest", "shm")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="structctl",
        description="Active control of flexible structures: model, design, run, record.",
    )
    subparsers = parser.add_subparsers(dest="command", required=True)
    for name in SUBCOMMANDS:
        try:
            module = importlib.import_module(f"structctl_ros.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"structctl_ros.commands.{name}":
                raise
            continue
        sub = module.add_parser(subparsers)
        sub.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except StructCtlError as exc:
        print(f"structctl: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
