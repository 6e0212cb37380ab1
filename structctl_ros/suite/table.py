"""The results table of a study: one CSV row per run, appended atomically as runs finish.

``results.csv`` is both the table and the study's resume point. While a study runs, each
finished run is appended as one line by a single ``write(2)`` on an ``O_APPEND`` descriptor
followed by ``fsync``, so a killed run leaves whole rows only (a torn last line, possible
only on a crash of the machine, is cut off when the file is opened again). When the study
ends the file is rewritten in canonical order (designs, records, scales as in the study)
through a temporary file and ``os.replace``, with ``results.parquet`` beside it when
``pyarrow`` is installed. Floats are written with ``repr`` (shortest round trip), so a
table read back equals the one written bit for bit.
"""
from __future__ import annotations

import csv
import fcntl
import io
import os
from pathlib import Path
from typing import Iterable, Mapping

from ..core.errors import ConfigError
from .runs import COLUMNS

__all__ = ["RESULTS_CSV", "RESULTS_PARQUET", "ResultsTable", "read_rows", "write_rows"]

RESULTS_CSV = "results.csv"
RESULTS_PARQUET = "results.parquet"

_TEXT = {"design", "record", "law", "inputs_sha256"}
_INTEGER = {"J15_n_devices", "J16_n_sensors", "n_steps"}


def _line(values: Iterable) -> bytes:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow([repr(v) if isinstance(v, float) else v for v in values])
    return buf.getvalue().encode("utf-8")


def _typed(row: Mapping[str, str]) -> dict:
    out = {}
    for key in COLUMNS:
        text = row[key]
        out[key] = text if key in _TEXT else int(text) if key in _INTEGER else float(text)
    return out


def read_rows(path: Path) -> list[dict]:
    """Rows of a results CSV (typed: text, int and float columns).

    Raises
    ------
    ConfigError
        The file's header is not this version's :data:`~structctl_ros.suite.runs.COLUMNS`,
        or a row does not parse.
    """
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        if tuple(reader.fieldnames or ()) != COLUMNS:
            raise ConfigError("--out", f"{str(path)!r} has the columns {reader.fieldnames}, expected {list(COLUMNS)} "
                                       "(a table of another version: choose a new output directory)",
                              source="argument")
        try:
            return [_typed(row) for row in reader]
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError("--out", f"{str(path)!r} line {reader.line_num}: unreadable row ({exc})",
                              source="argument") from None


def write_rows(path: Path, rows: Iterable[Mapping]) -> None:
    """Write ``rows`` (keys :data:`COLUMNS`) as a complete CSV table, atomically."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        fh.write(_line(COLUMNS))
        for row in rows:
            fh.write(_line(row[k] for k in COLUMNS))
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _write_parquet(path: Path, rows: list[Mapping]) -> Path | None:
    """``results.parquet`` beside the CSV when pyarrow is installed (None otherwise)."""
    try:
        import pyarrow
        import pyarrow.parquet
    except ImportError:
        return None
    tmp = path.with_name(path.name + ".tmp")
    table = pyarrow.Table.from_pylist([{k: row[k] for k in COLUMNS} for row in rows])
    pyarrow.parquet.write_table(table, tmp)
    os.replace(tmp, path)
    return path


class ResultsTable:
    """``out_dir/results.csv``: rows already done, and atomic appends of new ones.

    Holds an exclusive ``flock`` on ``out_dir/.lock`` until :meth:`close` (the kernel drops it
    when the process dies), so two studies never write one table.

    Parameters
    ----------
    out_dir : path
        Created if missing.

    Raises
    ------
    ConfigError
        ``--out`` is in use by another run, or holds a table of other columns.
    """

    def __init__(self, out_dir) -> None:
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.path = self.out_dir / RESULTS_CSV
        self._fd: int | None = None
        self._lock: int | None = os.open(self.out_dir / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            if self.path.exists():
                self._cut_torn_line()
                self.rows = read_rows(self.path)
            else:
                write_rows(self.path, [])
                self.rows = []
        except BlockingIOError:
            self.close()
            raise ConfigError("--out", f"{str(self.out_dir)!r} is in use by another evaluate run",
                              source="argument") from None
        except BaseException:
            self.close()
            raise

    def _cut_torn_line(self) -> None:
        data = self.path.read_bytes()
        if data and not data.endswith(b"\n"):
            with open(self.path, "r+b") as fh:
                fh.truncate(data.rfind(b"\n") + 1)

    def append(self, row: Mapping) -> None:
        """Append one finished run (one ``write`` + ``fsync``)."""
        if self._fd is None:
            self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND)
        os.write(self._fd, _line(row[k] for k in COLUMNS))
        os.fsync(self._fd)
        self.rows.append(dict(row))

    def close(self) -> None:
        """Close the append descriptor and release the lock (idempotent)."""
        for name in ("_fd", "_lock"):
            fd = getattr(self, name)
            if fd is not None:
                os.close(fd)
                setattr(self, name, None)

    def finish(self, rows: list[Mapping]) -> Path | None:
        """Rewrite the table as ``rows`` (canonical order); returns the Parquet path or None."""
        write_rows(self.path, rows)
        self.rows = [dict(r) for r in rows]
        return _write_parquet(self.out_dir / RESULTS_PARQUET, rows)
