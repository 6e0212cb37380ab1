"""The single error hierarchy of structctl_ros.

Every error a user can cause derives from :class:`StructCtlError`. Messages name
the field, the expected and the actual value, e.g.::

    config 'actuators[1].dof': 42 is outside 0..19
"""
from __future__ import annotations

import enum
from typing import Any, Iterator

__all__ = ["StructCtlError", "Source", "ConfigError", "ModelError", "DesignError", "SimulationError",
           "describe", "DESCRIBE_MAX_CHARS"]


class StructCtlError(Exception):
    """Base class of every error structctl_ros raises on purpose."""


class Source(enum.StrEnum):
    """Where a :class:`ConfigError` value came from; the value starts the message."""

    CONFIG = "config"          #: a scenario YAML file or mapping
    ARGUMENT = "argument"      #: a function argument or command-line option
    PARAMETER = "parameter"    #: a ROS parameter
    DESIGN = "design"          #: a saved design file
    PLAY = "play"              #: ``structctl bag play`` input
    RERUN = "rerun"            #: ``structctl bag rerun`` input
    ROS = "ros"                #: the ROS environment
    WATCHDOG = "watchdog"      #: supervisor watchdog settings


class ConfigError(StructCtlError, ValueError):
    """A configuration (YAML, parameter, design file) value is invalid.

    Also a :class:`ValueError` (a wrong value), like python-control's ``ControlDimension``.

    Parameters
    ----------
    field : str
        Dotted path of the offending field, e.g. ``"actuators[1].dof"``.
    problem : str
        What is wrong, phrased so that ``f"config '{field}': {problem}"`` reads well,
        and naming the expected and the actual value.
    source : Source or str
        Where the value came from (default :attr:`Source.CONFIG`); a string naming a
        :class:`Source` value becomes that member, any other string (e.g. a file
        name) is kept as it is.
    """

    def __init__(self, field: str, problem: str, *, source: Source | str = Source.CONFIG) -> None:
        self.field = field
        self.problem = problem
        self.source = _source(source)
        super().__init__(f"{self.source} '{field}': {problem}")


def _source(source: Source | str) -> Source | str:
    try:
        return Source(source)
    except ValueError:
        return str(source)


class ModelError(StructCtlError, ValueError):
    """A structural model is inconsistent (sizes, symmetry, definiteness...); also a ValueError."""


class DesignError(StructCtlError):
    """A control or estimator design failed or is not acceptable (e.g. unstable)."""


class SimulationError(StructCtlError):
    """A simulation step received invalid input or diverged."""


#: longest rendering of a value in an error message (characters)
DESCRIBE_MAX_CHARS = 60


def describe(value: Any) -> str:
    """Short, readable rendering of a value for error messages.

    ``repr(value)``, cut to :data:`DESCRIBE_MAX_CHARS` characters (``...`` at the end). Lists,
    tuples, dicts and sets are rendered lazily and only as far as the message shows, so a
    value of billions of shared nodes (a YAML alias bomb) costs microseconds, not gigabytes.
    """
    limit = DESCRIBE_MAX_CHARS
    parts: list[str] = []
    length = 0
    for piece in _pieces(value):
        parts.append(piece)
        length += len(piece)
        if length > limit:
            break
    text = "".join(parts)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _pieces(value: Any) -> Iterator[str]:
    """``repr(value)`` piece by piece (builtin containers item by item)."""
    kind = type(value)
    if kind is list or kind is tuple:
        yield "[" if kind is list else "("
        for i, item in enumerate(value):
            if i:
                yield ", "
            yield from _pieces(item)
        yield "]" if kind is list else ("," if len(value) == 1 else "") + ")"
    elif kind is dict:
        yield "{"
        for i, (key, item) in enumerate(value.items()):
            yield ", " if i else ""
            yield from _pieces(key)
            yield ": "
            yield from _pieces(item)
        yield "}"
    elif (kind is set or kind is frozenset) and value:
        yield "{" if kind is set else "frozenset({"
        for i, item in enumerate(value):
            yield ", " if i else ""
            yield from _pieces(item)
        yield "}" if kind is set else "})"
    elif kind is int:
        try:
            yield repr(value)
        except ValueError:  # beyond sys.get_int_max_str_digits()
            yield f"<integer of {value.bit_length()} bits>"
    else:
        yield repr(value)
