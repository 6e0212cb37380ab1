"""The single error hierarchy of structctl_ros.

Every error a user can cause derives from :class:`StructCtlError`. Messages name
the field, the expected and the actual value, e.g.::

    config 'actuators[1].dof': 42 is outside 0..19
"""
from __future__ import annotations

from typing import Any


class StructCtlError(Exception):
    """Base class of every error structctl_ros raises on purpose."""


class ConfigError(StructCtlError):
    """A configuration (YAML, parameter, design file) value is invalid.

    Parameters
    ----------
    field : str
        Dotted path of the offending field, e.g. ``"actuators[1].dof"``.
    problem : str
        What is wrong, phrased so that ``f"config '{field}': {problem}"`` reads well,
        and naming the expected and the actual value.
    """

    def __init__(self, field: str, problem: str, *, source: str = "config") -> None:
        self.field = field
        self.problem = problem
        self.source = source
        super().__init__(f"{source} '{field}': {problem}")


class ModelError(StructCtlError):
    """A structural model is inconsistent (sizes, symmetry, definiteness...)."""


class DesignError(StructCtlError):
    """A control or estimator design failed or is not acceptable (e.g. unstable)."""


class SimulationError(StructCtlError):
    """A simulation step received invalid input or diverged."""


class BagError(StructCtlError):
    """A bag could not be written, read or recovered."""


def describe(value: Any) -> str:
    """Short, readable rendering of a value for error messages."""
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
