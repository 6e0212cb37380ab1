"""Export one topic of a bag to CSV or NPZ.

Columns (one row per message, ``nan`` where a message lacks a value):

* always ``log_time_s`` (receive time, seconds since the epoch);
* ``sensor_msgs/msg/JointState``: ``stamp_s`` then ``position.<name>``,
  ``velocity.<name>``, ``effort.<name>`` for every joint name seen (a field's
  columns appear only if some message fills that field);
* ``std_msgs/msg/Float64MultiArray``: ``data.0`` ... ``data.<k-1>``;
* anything else: every numeric field flattened (``a.b.2``), strings skipped,
  ``header.stamp`` as ``stamp_s``.

The NPZ file holds one 1-D float64 array per column, keyed by the column name,
plus ``columns`` (the ordered names), ``topic`` and ``type``.
"""
from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from structctl_ros.bag.reader import BagReader
from structctl_ros.bag.errors import BagError

FORMATS = ("csv", "npz")


@dataclass(frozen=True, eq=False)
class Table:
    """A topic as a table: ``data`` is ``(n_messages, len(columns))`` float64."""

    topic: str
    msg_type: str
    columns: tuple[str, ...]
    data: np.ndarray

    def column(self, name: str) -> np.ndarray:
        """One column by name."""
        try:
            return self.data[:, self.columns.index(name)]
        except ValueError:
            raise BagError(
                f"export column '{name}': expected one of {', '.join(self.columns)}"
            ) from None


def _stamp_s(msg: Any) -> float:
    stamp = msg.header.stamp
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def _joint_state_row(msg: Any) -> dict[str, float]:
    row = {"stamp_s": _stamp_s(msg)}
    for fname in ("position", "velocity", "effort"):
        for name, value in zip(msg.name, getattr(msg, fname)):
            row[f"{fname}.{name}"] = float(value)
    return row


def _multiarray_row(msg: Any) -> dict[str, float]:
    return {f"data.{i}": float(v) for i, v in enumerate(msg.data)}


def _flatten(value: Any, prefix: str, out: dict[str, float]) -> None:
    if isinstance(value, bool):
        out[prefix] = float(value)
    elif isinstance(value, (int, float, np.integer, np.floating)):
        out[prefix] = float(value)
    elif isinstance(value, (str, bytes)):
        return
    elif isinstance(value, (list, tuple, np.ndarray)):
        for i, item in enumerate(value):
            _flatten(item, f"{prefix}.{i}" if prefix else str(i), out)
    elif hasattr(value, "__slots__"):
        slots = list(value.__slots__)
        if set(slots) == {"sec", "nanosec"}:
            out[prefix or "stamp"] = float(value.sec) + 1e-9 * float(value.nanosec)
            return
        for name in slots:
            _flatten(getattr(value, name), f"{prefix}.{name}" if prefix else name, out)


def _generic_row(msg: Any) -> dict[str, float]:
    out: dict[str, float] = {}
    _flatten(msg, "", out)
    if "header.stamp" in out:
        out = {"stamp_s": out.pop("header.stamp"), **out}
    return out


_ROW_BUILDERS: dict[str, Callable[[Any], dict[str, float]]] = {
    "sensor_msgs/msg/JointState": _joint_state_row,
    "std_msgs/msg/Float64MultiArray": _multiarray_row,
}


def _ordered_columns(rows: Iterable[dict[str, float]], msg_type: str) -> list[str]:
    seen: dict[str, None] = {}
    for row in rows:
        for key in row:
            seen.setdefault(key, None)
    keys = [k for k in seen if k != "log_time_s"]
    if msg_type == "sensor_msgs/msg/JointState":
        group = {"stamp_s": 0, "position": 1, "velocity": 2, "effort": 3}
        keys.sort(key=lambda k: group.get(k.split(".", 1)[0], 4))  # stable: name order kept
    return ["log_time_s"] + keys


def topic_table(bag: str | Path, topic: str) -> Table:
    """Decode every message of ``topic`` into a :class:`Table`.

    Raises
    ------
    BagError
        If the bag has no such topic.
    """
    reader = BagReader(bag)
    topics = reader.topics()
    if topic not in topics:
        raise BagError(
            f"export topic '{topic}': expected one of {', '.join(sorted(topics)) or '(none)'}"
        )
    msg_type = topics[topic].msg_type
    build = _ROW_BUILDERS.get(msg_type, _generic_row)
    rows: list[dict[str, float]] = []
    for raw, msg in reader.decoded(topics=[topic]):
        row = build(msg)
        row["log_time_s"] = raw.log_time_ns * 1e-9
        rows.append(row)
    columns = _ordered_columns(rows, msg_type)
    data = np.full((len(rows), len(columns)), np.nan)
    index = {c: j for j, c in enumerate(columns)}
    for i, row in enumerate(rows):
        for key, value in row.items():
            data[i, index[key]] = value
    return Table(topic=topic, msg_type=msg_type, columns=tuple(columns), data=data)


def default_output(bag: str | Path, topic: str, fmt: str) -> Path:
    """``<bag>/<topic with / -> _>.<fmt>`` beside the bag files."""
    base = Path(bag) if Path(bag).is_dir() else Path(bag).parent
    stem = topic.strip("/").replace("/", "_") or "topic"
    return base / f"{stem}.{fmt}"


def write_table(table: Table, path: str | Path, *, fmt: str) -> Path:
    """Write ``table`` as CSV (header row + ``repr``-exact floats) or NPZ."""
    if fmt not in FORMATS:
        raise BagError(f"export format: expected one of {', '.join(FORMATS)}, got {fmt!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "csv":
        with open(path, "w", newline="", encoding="utf-8") as fh:
            out = csv.writer(fh)
            out.writerow(table.columns)
            for row in table.data:
                out.writerow(["" if np.isnan(v) else repr(float(v)) for v in row])
    else:
        arrays = {c: table.data[:, j] for j, c in enumerate(table.columns)}
        np.savez(
            path,
            columns=np.array(table.columns),
            topic=np.array(table.topic),
            type=np.array(table.msg_type),
            **arrays,
        )
    return path


def export_topic(
    bag: str | Path, topic: str, *, fmt: str = "csv", output: str | Path | None = None
) -> Path:
    """Export ``topic`` of ``bag`` to ``output`` (default beside the bag); returns the path."""
    if fmt not in FORMATS:
        raise BagError(f"export format: expected one of {', '.join(FORMATS)}, got {fmt!r}")
    table = topic_table(bag, topic)
    return write_table(table, output if output is not None else default_output(bag, topic, fmt), fmt=fmt)
