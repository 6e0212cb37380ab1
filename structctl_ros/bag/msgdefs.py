"""Full ``ros2msg`` schema text of a message type, as rosbag2's MCAP plugin writes it.

The text is the type's own ``.msg`` file followed, for every dependency (depth
first, each once, dependencies of one file in sorted order), by a line of 80
``=``, a line ``MSG: pkg/Type`` and that dependency's ``.msg`` text. Files are
found through the ament index: ``<prefix>/share/<pkg>/msg/<Type>.msg`` for each
prefix of ``AMENT_PREFIX_PATH`` that registers the package.
"""
from __future__ import annotations

import functools
import json
import os
import re
import sys
from pathlib import Path

from structctl_ros.bag.errors import BagError

SEPARATOR = "=" * 80

_TYPE_RE = re.compile(r"^([a-zA-Z][a-zA-Z0-9_]*)/(?:msg/)?([a-zA-Z][a-zA-Z0-9_]*)$")
# Same pattern rosbag2_storage_mcap uses to find field types in .msg text.
_FIELD_TYPE_RE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_PRIMITIVES = frozenset(
    "bool byte char float32 float64 int8 uint8 int16 uint16 int32 uint32 int64 uint64 string"
    .split()
)


def ament_prefixes() -> tuple[Path, ...]:
    """Prefixes of the ament index, from ``AMENT_PREFIX_PATH`` (else ``sys.prefix``)."""
    raw = os.environ.get("AMENT_PREFIX_PATH", "")
    prefixes = [Path(p) for p in raw.split(os.pathsep) if p]
    return tuple(prefixes) if prefixes else (Path(sys.prefix),)


def split_type(msg_type: str) -> tuple[str, str]:
    """``"pkg/msg/Type"`` or ``"pkg/Type"`` -> ``("pkg", "Type")``.

    Raises
    ------
    BagError
        If the name does not look like a ROS 2 message type.
    """
    match = _TYPE_RE.match(msg_type)
    if match is None:
        raise BagError(
            f"message type {msg_type!r}: expected 'pkg/msg/Type' or 'pkg/Type'"
        )
    return match.group(1), match.group(2)


def _share_file(package: str, relative: str) -> Path:
    for prefix in ament_prefixes():
        marker = prefix / "share" / "ament_index" / "resource_index" / "packages" / package
        candidate = prefix / "share" / package / relative
        if marker.exists() and candidate.is_file():
            return candidate
    searched = ", ".join(str(p) for p in ament_prefixes())
    raise BagError(
        f"message definition '{package}/{relative}': not found in the ament index "
        f"(AMENT_PREFIX_PATH prefixes searched: {searched})"
    )


@functools.lru_cache(maxsize=None)
def _msg_text(package: str, name: str) -> str:
    return _share_file(package, f"msg/{name}.msg").read_text(encoding="utf-8")


def _dependencies(text: str, package: str) -> list[str]:
    deps = set()
    for match in _FIELD_TYPE_RE.finditer(text):
        field_type = match.group(1)
        if field_type in _PRIMITIVES:
            continue
        deps.add(field_type if "/" in field_type else f"{package}/{field_type}")
    return sorted(deps)


@functools.lru_cache(maxsize=None)
def message_definition(msg_type: str) -> str:
    """Concatenated ``ros2msg`` definition of ``msg_type`` and all its dependencies.

    Parameters
    ----------
    msg_type : str
        E.g. ``"sensor_msgs/msg/JointState"``.

    Returns
    -------
    str
        Schema text for an MCAP schema record with encoding ``"ros2msg"``.
    """
    seen: set[str] = set()

    def expand(type_name: str, depth: int) -> str:
        if depth <= 0:
            raise BagError(f"message type {msg_type!r}: dependency nesting deeper than 50")
        package, name = split_type(type_name)
        text = _msg_text(package, name)
        parts = [text]
        for dep in _dependencies(text, package):
            if dep not in seen:
                seen.add(dep)
                parts.append(f"\n{SEPARATOR}\nMSG: {dep}\n")
                parts.append(expand(dep, depth - 1))
        return "".join(parts)

    return expand(msg_type, 50)


@functools.lru_cache(maxsize=None)
def type_description_hash(msg_type: str) -> str:
    """RIHS01 type hash of ``msg_type`` from its generated ``.json`` description.

    Returns an empty string when the description file is not installed.
    """
    package, name = split_type(msg_type)
    try:
        path = _share_file(package, f"msg/{name}.json")
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (BagError, OSError, ValueError):
        return ""
    wanted = f"{package}/msg/{name}"
    for entry in doc.get("type_hashes", []):
        if entry.get("type_name") == wanted:
            return str(entry.get("hash_string", ""))
    return ""
