"""Preparing a study in the driver: records at the plant rate, record scenarios, designs, fingerprinted runs.

The scenario's ``disturbance`` section is replaced by one uniform ground-motion entry
(``E = [0; -r]``) and the scenario is built once per run length; each record then becomes
``w[:, 0]`` of its record scenario (cut or padded with zeros to ``duration_s``; the record named
in that scenario's ``config`` is only the placeholder it was built with). Each design's
``controller`` / ``estimator`` overrides are validated with the scenario schema (errors name
``designs[i].<field>``) and designed once by
:func:`~structctl_ros.core.control.from_scenario.design_for_scenario`. (``Study`` and ``DesignSpec``
in the annotations are those of :mod:`structctl_ros.suite.study`, which imports this module.)
"""
from __future__ import annotations

import contextlib
import copy
import dataclasses
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Mapping

import numpy as np

from ..core import ground_motion as gmm
from ..core.config import config_sha256, validate_config
from ..core.control.from_scenario import design_for_scenario
from ..core.errors import ConfigError, StructCtlError
from ..core.evaluation.ensembles import resolve_records, synthetic_ensemble
from ..core.scenario import build
from .runs import RunSpec

__all__ = ["PreparedStudy", "prepare_study"]

#: the ground-motion entry the record scenarios are built with; its signal is replaced by each record
_GROUND = {"type": "ground_motion", "name": "ground", "record": "el_centro_1940"}
#: bump when a row's meaning changes: rows of older versions are then run again
_FINGERPRINT_VERSION = 1

@dataclass(frozen=True, eq=False)
class PreparedStudy:
    """Everything the runs need, made once in the driver.

    Attributes
    ----------
    study : Study
    scenarios : dict of str -> Scenario
        Per record: the record scenario, ``w[:, 0]`` the unscaled record at the plant rate.
    designs : dict of str -> Design or None
        None for an uncontrolled design (``controller.method: none``).
    motions : dict of str -> GroundMotion
        The records at the plant rate (before ``duration_s`` cuts or pads them).
    runs : tuple of RunSpec
        Every run, canonical order (designs, records, scales as in the study).
    story_heights_m : (n,) ndarray
    """

    study: object
    scenarios: dict
    designs: dict
    motions: dict
    runs: tuple
    story_heights_m: np.ndarray


def _section(base: Mapping, override: Mapping) -> dict:
    """``override`` merged into ``base``, or replacing it when it names another method."""
    if "method" in override and override["method"] != base.get("method"):
        return copy.deepcopy(dict(override))
    return {**copy.deepcopy(dict(base)), **copy.deepcopy(dict(override))}


def _motions(study: "Study", dt_s: float) -> dict:
    motions = list(resolve_records(study.records, base_dir=study.base_dir, dt_s=dt_s)) if study.records else []
    where = [f"records[{i}].name" for i in range(len(motions))]
    for i, spec in enumerate(study.synthetic):
        ens = synthetic_ensemble(spec)
        motions += [gmm.resample(gm, dt_s) for gm in ens]
        where += [f"synthetic[{i}].seed" if len(study.synthetic) > 1 else "synthetic.seed"] * len(ens)
    out = {}
    for gm, field in zip(motions, where):
        if gm.name in out:
            raise ConfigError(field, f"duplicate record name {gm.name!r}; record names must be unique")
        out[gm.name] = gm
    return out


def _record_scenarios(study: "Study", cfg: dict, motions: dict) -> dict:
    """Per record the scenario of its length with the record as ``w[:, 0]``."""
    rate = cfg["simulation"]["rate_hz"]
    built: dict[int, object] = {}
    out = {}
    for name, gm in motions.items():
        n = gm.n_samples if study.duration_s is None else int(round(study.duration_s * rate))
        if n < 2:
            raise ConfigError("duration_s", f"{n} samples at rate_hz = {rate:g}; expected at least 2")
        if n not in built:
            run_cfg = copy.deepcopy(cfg)
            run_cfg["simulation"]["duration_s"] = n / rate
            with _as_scenario_error():
                built[n] = build(run_cfg, source_path=study.scenario_path)
        w = np.zeros((n, 1))
        k = min(n, gm.n_samples)
        w[:k, 0] = gm.acceleration_m_s2[:k]
        w.setflags(write=False)
        out[name] = dataclasses.replace(built[n], disturbance=w)
    return out


@contextlib.contextmanager
def _as_scenario_error() -> Iterator[None]:
    """A scenario-building error becomes a ConfigError of field ``scenario...``."""
    try:
        yield
    except ConfigError as exc:
        raise ConfigError(f"scenario.{exc.field}", exc.problem) from None
    except StructCtlError as exc:
        raise ConfigError("scenario", str(exc)) from None


def _check_floors(study: "Study", scenario) -> np.ndarray:
    mass = np.asarray(scenario.structure.dense()[0])
    n = mass.shape[0]
    if np.any(mass != np.diag(np.diag(mass))):
        raise ConfigError("scenario.structure", "the benchmark criteria need floors: a lumped-mass structure "
                                                "(diagonal mass matrix), got a non-diagonal one")
    heights = np.asarray(study.story_heights_m, dtype=float)
    if heights.ndim == 1 and heights.size != n:
        raise ConfigError("story_heights_m", f"expected one value or {n} (one per story), got {heights.size}")
    out = np.array(np.broadcast_to(heights, (n,)))
    out.setflags(write=False)
    return out


def _design(study: "Study", cfg: dict, i: int, spec: "DesignSpec"):
    """``(design or None, resolved sections)`` of design ``i``."""
    where = f"designs[{i}]"
    raw = copy.deepcopy(cfg)
    raw["controller"] = _section(cfg["controller"], spec.controller)
    raw["estimator"] = _section(cfg["estimator"], spec.estimator)
    try:
        d_cfg = validate_config(raw, base_dir=Path(study.scenario_path).parent)
    except ConfigError as exc:
        raise ConfigError(f"{where}.{exc.field}", exc.problem) from None
    sections = {"controller": d_cfg["controller"], "estimator": d_cfg["estimator"]}
    if d_cfg["controller"]["method"] == "none":
        return None, sections
    try:
        return design_for_scenario(build(d_cfg, source_path=study.scenario_path)), sections
    except StructCtlError as exc:
        raise ConfigError(where, f"design {spec.name!r} failed: {exc}") from None


def _sha(*parts) -> str:
    return hashlib.sha256(json.dumps(parts, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def prepare_study(study: "Study") -> PreparedStudy:
    """Records at the plant rate, record scenarios, designs and the list of runs (with fingerprints).

    A run's fingerprint hashes the record scenario's config, the design's resolved sections,
    the record's samples, the scale and the story heights: a row is reused only while all
    of them are unchanged.
    """
    cfg = copy.deepcopy(study.scenario_config)
    cfg["disturbance"] = [dict(_GROUND)]
    motions = _motions(study, 1.0 / cfg["simulation"]["rate_hz"])
    scenarios = _record_scenarios(study, cfg, motions)
    heights = _check_floors(study, next(iter(scenarios.values())))
    designs, design_sha = {}, {}
    for i, spec in enumerate(study.designs):
        designs[spec.name], sections = _design(study, cfg, i, spec)
        design_sha[spec.name] = config_sha256(sections)
    record_sha = {name: hashlib.sha256(np.ascontiguousarray(s.disturbance).tobytes()).hexdigest()
                  for name, s in scenarios.items()}
    runs = tuple(RunSpec(design=d.name, record=r, scale=s,
                         inputs_sha256=_sha(_FINGERPRINT_VERSION, scenarios[r].config_sha256, d.name,
                                            design_sha[d.name], r, record_sha[r], repr(s), heights.tolist()))
                 for d in study.designs for r in scenarios for s in study.scales)
    return PreparedStudy(study=study, scenarios=scenarios, designs=designs, motions=motions, runs=runs,
                         story_heights_m=heights)
