"""Reading YAML files safely: bounded size, nesting, aliases and values; no duplicate keys.

Every file the scenario stack reads (the scenario, a lagrangian ``model_file``) goes through
:func:`read_yaml`. A hostile or broken file ends in one :class:`ConfigError` naming the field
(or ``<file>``), the limit and the actual figure, never in a traceback, a hang or gigabytes:

* at most :data:`MAX_FILE_BYTES`, UTF-8 text;
* at most :data:`MAX_DEPTH` levels of nesting and :data:`MAX_ALIASES` aliases (``*name``);
* at most :data:`MAX_VALUES` values, counted with every alias expanded (a "billion laughs"
  document of a few hundred bytes has 10^9 values once validated), and no recursive alias;
* no key twice in one mapping (PyYAML would keep the last one silently);
* YAML 1.2 floats such as ``3.6e5`` are numbers (PyYAML's YAML 1.1 resolver reads a string).

Parsing uses libyaml's C parser when PyYAML has it (about 3x faster than the pure-Python
one, which remains the fallback); nodes are composed here, in Python, so that the limits
apply while the document is read rather than after.
"""
from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import yaml
from yaml.composer import Composer
from yaml.constructor import SafeConstructor
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode
from yaml.resolver import Resolver

from ..errors import ConfigError, describe
from .schema import index, join

try:  # libyaml bindings, optional in PyYAML
    from yaml._yaml import CParser as _CParser
except ImportError:  # pragma: no cover - depends on the PyYAML build
    _CParser = None

__all__ = ["read_yaml", "parse_yaml", "MAX_FILE_BYTES", "MAX_DEPTH", "MAX_ALIASES", "MAX_VALUES"]

#: largest file read (bytes); scenario files are a few kB, a 1000x1000 lumped matrix ~10 MB
MAX_FILE_BYTES = 16 * 2**20
#: deepest nesting of mappings / lists (a scenario nests 5 levels: structure.point_masses[0].x_m)
MAX_DEPTH = 64
#: most aliases (``*name``) in one file
MAX_ALIASES = 1000
#: most values (scalars, lists, mappings) with aliases expanded; ~0.4 kB each while parsing
MAX_VALUES = 2**20
#: longest text of a parser message quoted in an error
_MAX_PROBLEM_CHARS = 200

#: tags of the special keys ``<<`` (merge) and ``=`` (value), resolved by the constructor
_KEY_TAGS = ("tag:yaml.org,2002:merge", "tag:yaml.org,2002:value")
_FLOAT_12 = re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
                    |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
                    |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
                    |[-+]?\.(?:inf|Inf|INF)
                    |\.(?:nan|NaN|NAN))$""", re.X)


class _Refused(Exception):
    """A limit of this module was hit at ``path`` (key path inside the document)."""

    def __init__(self, path: str, problem: str) -> None:
        super().__init__(problem)
        self.path, self.problem = path, problem


class _Resolver(Resolver):
    """PyYAML's resolver plus YAML 1.2 floats (``3.6e5``)."""


_Resolver.yaml_implicit_resolvers = {k: list(v) for k, v in Resolver.yaml_implicit_resolvers.items()}
_Resolver.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT_12, list("-+0123456789."))


class _BoundedComposer(Composer):
    """A composer that counts nesting, aliases and values while it builds the node graph."""

    def __init__(self) -> None:
        super().__init__()
        self._segments: list[str | int | None] = []
        self._aliases = 0
        self._values = 0

    def compose_node(self, parent: Node | None, index: Any) -> Node:
        if self.check_event(yaml.AliasEvent):
            self._aliases += 1
            if self._aliases > MAX_ALIASES:
                raise _Refused(self._path(), f"more than {MAX_ALIASES} aliases (*name){_at(self.peek_event())}")
            return super().compose_node(parent, index)
        self._segments.append(_segment(index))
        self._values += 1
        try:
            if len(self._segments) > MAX_DEPTH:
                raise _Refused(self._path(), f"nested deeper than {MAX_DEPTH} levels{_at(self.peek_event())}")
            if self._values > MAX_VALUES:
                raise _Refused(self._path(), f"more than {MAX_VALUES} values{_at(self.peek_event())}")
            return super().compose_node(parent, index)
        finally:
            self._segments.pop()

    def _path(self) -> str:
        return _path_text(self._segments)


class _Constructor(SafeConstructor):
    """SafeConstructor whose value errors (``int('9' * 5000)``, ``0000-01-01``) are YAML errors."""

    def construct_object(self, node: Node, deep: bool = False) -> Any:
        try:
            return super().construct_object(node, deep=deep)
        except (ValueError, OverflowError) as exc:
            raise yaml.constructor.ConstructorError(None, None, f"cannot read the value: {exc}",
                                                    node.start_mark) from None


if _CParser is not None:
    class _Loader(_BoundedComposer, _CParser, _Constructor, _Resolver):
        """libyaml events, composed here with the limits."""

        def __init__(self, text: str) -> None:
            _CParser.__init__(self, text)
            _Constructor.__init__(self)
            _Resolver.__init__(self)
            _BoundedComposer.__init__(self)
else:  # pragma: no cover - depends on the PyYAML build
    class _Loader(yaml.reader.Reader, yaml.scanner.Scanner, yaml.parser.Parser, _BoundedComposer,
                  _Constructor, _Resolver):
        """Pure-Python events, composed here with the limits."""

        def __init__(self, text: str) -> None:
            yaml.reader.Reader.__init__(self, text)
            yaml.scanner.Scanner.__init__(self)
            yaml.parser.Parser.__init__(self)
            _BoundedComposer.__init__(self)
            _Constructor.__init__(self)
            _Resolver.__init__(self)


def read_yaml(path: str | os.PathLike, field: str, *, key_prefix: str = "") -> Any:
    """Parsed YAML of file ``path`` (plain dicts, lists, numbers, strings; None if empty).

    Parameters
    ----------
    path : path
        The file.
    field : str
        Field named by errors about the whole file (``"<file>"``, ``"structure.model_file"``).
    key_prefix : str
        Field path of the document's root (default: the scenario's root): errors at a key
        inside it (duplicate key, nesting, too many values) name ``key_prefix.<key path>``.

    Raises
    ------
    ConfigError
        Unreadable, too large, not UTF-8, not valid YAML or beyond a limit of this module.
    """
    p = Path(path)
    try:
        with open(p, "rb") as fh:
            data = fh.read(MAX_FILE_BYTES + 1)
            size = os.fstat(fh.fileno()).st_size
    except OSError as exc:
        raise ConfigError(field, f"cannot read {str(p)!r}: {exc.strerror or exc}") from None
    if len(data) > MAX_FILE_BYTES:
        actual = f"{size / 2**20:.1f} MiB" if size > MAX_FILE_BYTES else "more"
        raise ConfigError(field, f"{str(p)!r} is {actual}; expected at most {MAX_FILE_BYTES // 2**20} MiB "
                                 "(a scenario file is a few kB)")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        column = exc.start - (data.rfind(b"\n", 0, exc.start) + 1) + 1
        raise ConfigError(field, f"{str(p)!r} is not UTF-8 text: byte 0x{data[exc.start]:02x} at line {line}, "
                                 f"column {column}; expected a UTF-8 encoded file") from None
    # the newline translation of Path.read_text, which earlier versions used
    text = text.replace("\r\n", "\n").replace("\r", "\n")
    return parse_yaml(text, name=str(p), field=field, key_prefix=key_prefix)


def parse_yaml(text: str, *, name: str, field: str, key_prefix: str = "") -> Any:
    """Parsed YAML of ``text`` (read from ``name``), with the limits of :func:`read_yaml`."""
    loader = _Loader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _check_graph(node)
        _check_nodes(loader, node, [])
        return loader.construct_document(node)
    except _Refused as exc:
        where = join(key_prefix, exc.path) if exc.path else field
        raise ConfigError(where, f"{name!r}: {exc.problem}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = str(getattr(exc, "problem", None) or exc)
        if len(problem) > _MAX_PROBLEM_CHARS:
            problem = problem[:_MAX_PROBLEM_CHARS - 3] + "..."
        raise ConfigError(field, f"{name!r} is not valid YAML{where}: {problem}") from None
    except RecursionError:  # pragma: no cover - the depth limit comes first
        raise ConfigError(field, f"{name!r}: nested too deeply; expected at most {MAX_DEPTH} levels") from None
    finally:
        loader.dispose()


# --------------------------------------------------------------------------- node graph
def _segment(index: Any) -> str | int | None:
    """Path segment of a node composed at ``index`` (a key node, a list position, None)."""
    if isinstance(index, int):
        return index
    if isinstance(index, ScalarNode):
        return index.value
    return None if index is None else "<key>"


def _path_text(segments) -> str:
    path = ""
    for seg in segments:
        if isinstance(seg, int):
            path = index(path, seg)
        elif seg is not None:
            path = join(path, seg if len(seg) <= 40 else seg[:37] + "...")
        if len(path) > 120:
            return path[:117] + "..."
    return path


def _at(event) -> str:
    mark = getattr(event, "start_mark", None)
    return f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""


def _children(node: Node) -> list[tuple[str | int | None, Node]]:
    """``(segment, child)`` of a node; a mapping's keys are children too (segment None)."""
    if isinstance(node, SequenceNode):
        return list(enumerate(node.value))
    if isinstance(node, MappingNode):
        out: list = []
        for key, value in node.value:
            out += [(None, key), (key.value if isinstance(key, ScalarNode) else "<key>", value)]
        return out
    return []


def _check_graph(root: Node) -> None:
    """Values and depth with aliases expanded, and no recursive alias, in one pass over the
    node graph (each node once: linear in the file, however large the expansion)."""
    measure: dict[int, tuple[int, int]] = {}    # id(node) -> (values, depth) of its expansion
    open_nodes: set[int] = set()
    stack: list[tuple[Node, bool]] = [(root, False)]
    while stack:
        node, done = stack.pop()
        key = id(node)
        if done:
            kids = [measure[id(child)] for _, child in _children(node)]
            measure[key] = (1 + sum(v for v, _ in kids), 1 + max((d for _, d in kids), default=0))
            open_nodes.discard(key)
        elif key in open_nodes:
            raise _Refused(_path_to(root, node), f"a recursive alias{_at(node)} (a value that contains "
                                                 "itself); expected a finite document")
        elif key not in measure:
            open_nodes.add(key)
            stack.append((node, True))
            stack.extend((child, False) for _, child in _children(node))
    values, depth = measure[id(root)]
    if values > MAX_VALUES:
        raise _Refused(_largest_path(root, measure), f"{values} values with the aliases expanded; "
                                                     f"expected at most {MAX_VALUES}")
    if depth > MAX_DEPTH:
        raise _Refused(_deepest_path(root, measure), f"nested {depth} levels deep with the aliases expanded; "
                                                     f"expected at most {MAX_DEPTH}")


def _largest_path(root: Node, measure: dict) -> str:
    """Path down the largest children while they alone exceed :data:`MAX_VALUES`."""
    segments, node = [], root
    while True:
        big = [(measure[id(child)][0], i, seg, child) for i, (seg, child) in enumerate(_children(node))
               if measure[id(child)][0] > MAX_VALUES]
        if not big:
            return _path_text(segments)
        _, _, seg, node = max(big, key=lambda item: (item[0], -item[1]))
        segments.append(seg)


def _path_to(root: Node, target: Node) -> str:
    """Path of the first occurrence of ``target`` below ``root`` (each node searched once)."""
    parent: dict[int, tuple[Node | None, str | int | None]] = {id(root): (None, None)}
    stack = [root]
    while stack:
        node = stack.pop()
        if node is target:
            segments = []
            while parent[id(node)][0] is not None:
                up, seg = parent[id(node)]
                segments.append(seg)
                node = up
            return _path_text(reversed(segments))
        for seg, child in reversed(_children(node)):
            if id(child) not in parent:
                parent[id(child)] = (node, seg)
                stack.append(child)
    return ""


def _deepest_path(root: Node, measure: dict) -> str:
    """Path down the deepest children, :data:`MAX_DEPTH` levels (where the limit is crossed)."""
    segments, node = [], root
    while len(segments) < MAX_DEPTH:
        kids = [(measure[id(child)][1], -i, seg, child) for i, (seg, child) in enumerate(_children(node))]
        if not kids:
            break
        _, _, seg, node = max(kids, key=lambda item: item[:2])
        segments.append(seg)
    return _path_text(segments)


def _check_nodes(loader: _Loader, node: Node, segments: list, seen: set | None = None) -> None:
    """Every scalar readable, and no key twice in a mapping (merge keys ``<<`` excepted: later
    keys override merged ones), errors naming the key path.

    Each node is visited once, at its anchor (an alias leads to a node already visited), so
    the recursion is as deep as the document's nesting (<= :data:`MAX_DEPTH`).
    """
    seen = set() if seen is None else seen
    if id(node) in seen:
        return
    seen.add(id(node))
    if isinstance(node, ScalarNode):
        if node.tag not in _KEY_TAGS:
            _construct(loader, node, segments)
        return
    if isinstance(node, MappingNode):
        first: dict = {}
        for key_node, _ in node.value:
            if not isinstance(key_node, ScalarNode) or key_node.tag in _KEY_TAGS:
                continue
            key = _construct(loader, key_node, segments)
            try:
                earlier = first.setdefault(key, key_node)
            except TypeError:  # unhashable: the constructor reports it
                continue
            if earlier is not key_node:
                path = _path_text(segments + [key_node.value])
                raise _Refused(path, f"key {describe(key_node.value)} given twice ({_at(earlier)[4:]} and "
                                     f"{_at(key_node)[4:]}); expected each key once")
    for seg, child in _children(node):
        _check_nodes(loader, child, segments + [seg] if seg is not None else segments, seen)


def _construct(loader: _Loader, node: ScalarNode, segments: list) -> Any:
    try:
        return loader.construct_object(node, deep=True)
    except yaml.constructor.ConstructorError as exc:
        raise _Refused(_path_text(segments), f"{exc.problem}{_at(node)}") from None
