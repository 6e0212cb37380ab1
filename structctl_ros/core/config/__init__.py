"""The scenario YAML: safe reading, schema and validation (reference: ``docs/config.md``).

One YAML file describes a run: ``structure`` + ``damping`` + ``model`` + ``actuators`` +
``sensors`` + ``disturbance`` + ``simulation``, and the design sections ``controller`` /
``estimator``. This package turns a file or a mapping into a validated dict; turning that
into a :class:`~structctl_ros.core.scenario.Scenario` is ``core.scenario``'s job (this
package never imports it).

Modules
-------
schema      declarative specs (``Number``, ``Record``, ``Tagged`` ...) for plain data
loading     :func:`read_yaml`: size, encoding, nesting, alias and value limits, no duplicate keys
sections    :data:`SCHEMA`, the spec of every section, and the method / record names
structure   checks across the fields of ``structure``; :func:`n_dof_of`
signals     checks of the ``disturbance`` entries
validation  :func:`validate_config`, :func:`load_config`, :func:`config_sha256`
budget      :func:`check_memory`: the memory a scenario needs, refused beyond what is available
"""
from __future__ import annotations

from .budget import MemoryEstimate, check_memory, estimate_memory
from .loading import read_yaml
from .sections import (BUILTIN_RECORDS, CONTROLLER_METHODS, ESTIMATOR_METHODS, INTEGRATORS,
                       LAGRANGIAN_STRUCTURE_KEYS, PLANTS, SCHEMA, STOCHASTIC_RECORDS, lagrangian_model_keys)
from .structure import n_dof_of
from .validation import config_sha256, load_config, validate_config

__all__ = ["validate_config", "load_config", "read_yaml", "config_sha256", "check_memory", "estimate_memory",
           "MemoryEstimate", "n_dof_of", "lagrangian_model_keys", "SCHEMA", "CONTROLLER_METHODS",
           "ESTIMATOR_METHODS", "BUILTIN_RECORDS", "STOCHASTIC_RECORDS", "LAGRANGIAN_STRUCTURE_KEYS", "PLANTS",
           "INTEGRATORS"]
