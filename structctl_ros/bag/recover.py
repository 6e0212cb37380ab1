"""Recover a bag whose writer died (SIGKILL, power loss): no footer, no summary.

Every complete record of a damaged file is read with the ``mcap`` StreamReader
(the truncated tail, at most the chunk being filled, is skipped); the file is
rewritten complete (chunks, indexes, summary, ``rosbag2`` metadata record) and
``metadata.yaml`` is regenerated from all files of the bag.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Mapping

from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from structctl_ros.bag.reader import _qos_from_channel, bag_files, read_metadata_yaml
from structctl_ros.bag.metadata import FileStats, TopicSpec, bag_metadata, dump_yaml, write_metadata_file
from structctl_ros.bag.writer import LIBRARY
from structctl_ros.bag.errors import BagError


@dataclass(frozen=True)
class FileRecovery:
    """Outcome for one MCAP file."""

    path: Path
    was_complete: bool
    messages_kept: int
    bytes_dropped: int


@dataclass(frozen=True)
class RecoveryReport:
    """Outcome of :func:`recover`."""

    bag_dir: Path
    files: tuple[FileRecovery, ...]
    topic_counts: Mapping[str, int]

    @property
    def messages_kept(self) -> int:
        return sum(f.messages_kept for f in self.files)

    @property
    def repaired(self) -> tuple[Path, ...]:
        return tuple(f.path for f in self.files if not f.was_complete)


@dataclass(frozen=True)
class Salvaged:
    """Readable content of a (possibly truncated) MCAP file."""

    schemas: Mapping[int, Schema]
    channels: Mapping[int, Channel]
    messages: tuple[Message, ...]
    compression: str
    good_bytes: int
    total_bytes: int


def has_summary(path: Path) -> bool:
    """True if ``path`` is a complete MCAP file (footer and statistics present)."""
    try:
        with open(path, "rb") as stream:
            summary = make_reader(stream).get_summary()
    except Exception:  # noqa: BLE001 - any failure means "not complete"
        return False
    return summary is not None and summary.statistics is not None


def iter_readable(path: Path) -> Iterator[tuple[Any, int]]:
    """Records of ``path`` with the byte offset reached after each, up to the first bad one."""
    with open(path, "rb") as stream:
        reader = StreamReader(stream, emit_chunks=True)
        records = reader.records
        while True:
            try:
                record = next(records)
            except StopIteration:
                return
            except Exception:  # noqa: BLE001 - a truncated/corrupt tail ends the readable part
                return
            if isinstance(record, Chunk):
                try:
                    inner = breakup_chunk(record, validate_crc=True)
                except Exception:  # noqa: BLE001 - damaged chunk: stop here
                    return
                pos = stream.tell()
                for item in inner:
                    yield item, pos
                yield record, pos
            else:
                yield record, stream.tell()


def salvage(path: str | Path) -> Salvaged:
    """Everything readable from ``path`` (complete chunks and records before the damage)."""
    path = Path(path)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[Message] = []
    compression = ""
    good = 0
    for record, pos in iter_readable(path):
        good = max(good, pos)
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            channels[record.id] = record
        elif isinstance(record, Message):
            messages.append(record)
        elif isinstance(record, Chunk):
            compression = compression or record.compression
    if good == 0:
        raise BagError(f"bag file '{path}': expected an MCAP file, no readable records")
    return Salvaged(schemas, channels, tuple(messages), compression, good, path.stat().st_size)


_COMPRESSION = {"": CompressionType.NONE, "zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4}


def rewrite(path: Path, content: Salvaged) -> None:
    """Replace ``path`` with a complete MCAP file holding ``content``."""
    tmp = path.with_suffix(".mcap.recovering")
    kept = [m for m in content.messages if m.channel_id in content.channels]
    with open(tmp, "wb") as stream:
        writer = Writer(stream, compression=_COMPRESSION.get(content.compression, CompressionType.NONE))
        writer.start(profile="ros2", library=LIBRARY)
        schema_ids = {
            sid: writer.register_schema(s.name, s.encoding, s.data)
            for sid, s in content.schemas.items()
        }
        channel_ids = {
            cid: writer.register_channel(
                c.topic, c.message_encoding, schema_ids.get(c.schema_id, 0), dict(c.metadata)
            )
            for cid, c in content.channels.items()
        }
        for m in sorted(kept, key=lambda m: m.log_time):
            writer.add_message(
                channel_ids[m.channel_id], m.log_time, m.data, m.publish_time, m.sequence
            )
        stats = _file_stats(path.name, kept)
        topics, counts = _topics_of(content.schemas, content.channels, kept)
        info = bag_metadata(topics=topics, counts=counts, files=[stats])
        writer.add_metadata("rosbag2", {"serialized_metadata": dump_yaml(info)})
        writer.finish()
    os.replace(tmp, path)


def _file_stats(name: str, messages: list[Message]) -> FileStats:
    times = [m.log_time for m in messages]
    return FileStats(name, min(times, default=0), max(times, default=0), len(messages))


def _topics_of(
    schemas: Mapping[int, Schema], channels: Mapping[int, Channel], messages: list[Message]
) -> tuple[list[TopicSpec], dict[str, int]]:
    topics: dict[str, TopicSpec] = {}
    counts: dict[str, int] = {}
    for cid, c in channels.items():
        schema = schemas.get(c.schema_id)
        topics.setdefault(c.topic, TopicSpec(
            name=c.topic,
            msg_type=schema.name if schema else "",
            qos_profiles=_qos_from_channel(c.metadata),
            type_description_hash=c.metadata.get("topic_type_hash", ""),
            serialization_format=c.message_encoding,
        ))
        counts.setdefault(c.topic, 0)
    by_id = {cid: c.topic for cid, c in channels.items()}
    for m in messages:
        counts[by_id[m.channel_id]] += 1
    return list(topics.values()), counts


def recover(bag_dir: str | Path) -> RecoveryReport:
    """Repair every incomplete MCAP file of a bag and regenerate ``metadata.yaml``.

    Parameters
    ----------
    bag_dir : str or Path
        The bag directory (or one ``.mcap`` file).

    Returns
    -------
    RecoveryReport
        Per file: whether it was complete, messages kept, bytes dropped.
    """
    bag_dir, files = bag_files(bag_dir)
    old_meta = read_metadata_yaml(bag_dir) or {}
    outcomes: list[FileRecovery] = []
    all_topics: dict[str, TopicSpec] = {}
    totals: dict[str, int] = {}
    file_stats: list[FileStats] = []
    for path in files:
        complete = has_summary(path)
        content = salvage(path)
        if not complete:
            rewrite(path, content)
        kept = [m for m in content.messages if m.channel_id in content.channels]
        topics, counts = _topics_of(content.schemas, content.channels, kept)
        for t in topics:
            all_topics.setdefault(t.name, t)
        for name, n in counts.items():
            totals[name] = totals.get(name, 0) + n
        file_stats.append(_file_stats(path.name, kept))
        outcomes.append(FileRecovery(
            path=path,
            was_complete=complete,
            messages_kept=len(kept),
            bytes_dropped=0 if complete else content.total_bytes - content.good_bytes,
        ))
    custom = dict(old_meta.get("custom_data") or {})
    if any(not o.was_complete for o in outcomes):
        custom["recovered_by"] = "structctl bag recover"
    write_metadata_file(
        bag_dir,
        bag_metadata(topics=all_topics.values(), counts=totals, files=file_stats, custom_data=custom),
    )
    return RecoveryReport(bag_dir=bag_dir, files=tuple(outcomes), topic_counts=totals)
