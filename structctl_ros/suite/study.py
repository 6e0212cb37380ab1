"""Evaluation studies: designs x ground-motion records x scales, scored like the field publishes them.

A study YAML names a scenario and what to vary::

    name: two_mass_study                 # optional (default: the file's stem)
    scenario: two_mass.yaml              # structure, sensors, actuators, rate, noise (relative path: to this file)
    designs:                             # overrides of the scenario's controller / estimator sections
      - {name: lqr_r1, controller: {control_weight: 1.0}}
      - {name: uncontrolled, controller: {method: none}}
    records: [el_centro_1940, {source: loma_prieta_1989, target_pga_g: 0.3}]   # ensembles.parse_records
    synthetic: {model: kanai_tajimi, n_records: 2, seed: 3, duration_s: 10.0}   # or a list; parse_synthetic
    scales: [0.5, 1.0, 1.5]              # factors on every record (default [1.0])
    duration_s: 10.0                     # optional: every run this long (records cut or padded with zeros);
                                         #   default: each record's own length
    story_heights_m: 3.0                 # optional: h_i of the drift criteria, one value or one per story (1.0)

The scenario's own ``disturbance`` section is replaced by one uniform ground-motion input
(``E = [0; -r]``) carrying the record at the plant rate, so every structure whose DOFs are
floors (diagonal mass matrix; not a lagrangian model) can be studied. A design override
merges into the scenario's section unless it names another ``method``, in which case it
replaces it; ``controller: {method: none}`` is the uncontrolled structure. Designs are made
by :func:`~structctl_ros.core.control.from_scenario.design_for_scenario`, once, in the driver
(:mod:`~structctl_ros.suite.prepare`).

Every run is one closed-loop simulation (:mod:`~structctl_ros.suite.runs`) normalized by the
uncontrolled run of its ``(record, scale)`` -- simulated once per pair -- and becomes one row of
``OUT/results.csv`` (:mod:`~structctl_ros.suite.table`) as soon as it finishes, keyed by
``(design, record, scale)`` with a fingerprint of its inputs. A re-run skips every row whose
fingerprint still matches, so an interrupted study resumes where it stopped. At the end the
table is rewritten in canonical order and ``OUT/report.html`` / ``report.png`` are written.
"""
from __future__ import annotations

import copy
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import numpy as np

from ..core.config import read_yaml, validate_config
from ..core.errors import ConfigError, describe
from ..core.evaluation.ensembles import parse_records, parse_synthetic
from .execute import check_backend, open_backend
from .prepare import PreparedStudy, prepare_study
from .report import write_report
from .table import ResultsTable

__all__ = ["DesignSpec", "Study", "PreparedStudy", "StudyResult", "parse_study", "load_study", "prepare_study",
           "run_study", "STUDY_KEYS"]

STUDY_KEYS = ("name", "description", "scenario", "designs", "records", "synthetic", "scales", "duration_s",
              "story_heights_m")
_DESIGN_KEYS = ("name", "controller", "estimator")


@dataclass(frozen=True)
class DesignSpec:
    """One design of a study: overrides of the scenario's ``controller`` / ``estimator`` sections."""

    name: str
    controller: Mapping = field(default_factory=dict)
    estimator: Mapping = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class Study:
    """A parsed study (see the module docstring; fields as there, validated).

    Attributes
    ----------
    scenario_path : str
        The scenario YAML (absolute).
    scenario_config : dict
        Its validated config.
    base_dir : str
        Directory of relative record paths (the study file's).
    """

    name: str
    scenario_path: str
    scenario_config: dict
    designs: tuple
    records: tuple = ()
    synthetic: tuple = ()
    scales: tuple = (1.0,)
    duration_s: float | None = None
    story_heights_m: float | tuple = 1.0
    base_dir: str = "."
    description: str = ""


def _positive(value, field: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value) or value <= 0:
        raise ConfigError(field, f"expected a positive finite number, got {describe(value)}")
    return float(value)


def _text(value, field: str) -> str:
    if not isinstance(value, str) or not value.strip():
        raise ConfigError(field, f"expected a non-empty string, got {describe(value)}")
    return value


def _list(raw: Mapping, key: str) -> list:
    value = raw[key]
    if isinstance(value, (str, Mapping)) or not isinstance(value, (list, tuple)) or not value:
        raise ConfigError(key, f"expected a non-empty list, got {describe(value)}")
    return list(value)


def _designs(raw: Mapping) -> tuple[DesignSpec, ...]:
    if "designs" not in raw:
        raise ConfigError("designs", "required: a list of {name, controller?, estimator?} overrides")
    out, seen = [], set()
    for i, entry in enumerate(_list(raw, "designs")):
        where = f"designs[{i}]"
        if not isinstance(entry, Mapping):
            raise ConfigError(where, f"expected a mapping {{name, controller?, estimator?}}, got {describe(entry)}")
        for key in entry:
            if key not in _DESIGN_KEYS:
                raise ConfigError(f"{where}.{key}", f"unknown key, expected one of {_DESIGN_KEYS}")
        name = _text(entry.get("name"), f"{where}.name")
        if name in seen:
            raise ConfigError(f"{where}.name", f"duplicate design name {name!r}; names must be unique")
        seen.add(name)
        sections = {}
        for key in ("controller", "estimator"):
            value = entry.get(key) or {}
            if not isinstance(value, Mapping):
                raise ConfigError(f"{where}.{key}", f"expected a mapping of {key} keys, got {describe(value)}")
            sections[key] = copy.deepcopy(dict(value))
        out.append(DesignSpec(name=name, **sections))
    return tuple(out)


def _scales(raw: Mapping) -> tuple[float, ...]:
    if "scales" not in raw:
        return (1.0,)
    scales = tuple(_positive(v, f"scales[{i}]") for i, v in enumerate(_list(raw, "scales")))
    for i, s in enumerate(scales):
        if s in scales[:i]:
            raise ConfigError(f"scales[{i}]", f"duplicate scale {s!r}; scales must be distinct")
    return scales


def _heights(value) -> float | tuple:
    if isinstance(value, (list, tuple)):
        if not value:
            raise ConfigError("story_heights_m", "expected a positive number or a non-empty list, got []")
        return tuple(_positive(v, f"story_heights_m[{i}]") for i, v in enumerate(value))
    return _positive(value, "story_heights_m")


def parse_study(raw: Mapping, *, base_dir=".", name: str = "study") -> Study:
    """Validate a study mapping (parsed YAML); relative paths are taken from ``base_dir``.

    Raises
    ------
    ConfigError
        Naming the first offending field, e.g. ``designs[1].controller.control_weight``,
        ``records[0].target_pga_g``, ``scales[2]`` or ``scenario.structure.type``.
    """
    if not isinstance(raw, Mapping):
        raise ConfigError("<root>", f"expected a mapping with scenario, designs, records, got {describe(raw)}")
    for key in raw:
        if key not in STUDY_KEYS:
            raise ConfigError(str(key), f"unknown key, expected one of {STUDY_KEYS}")
    base = Path(base_dir).resolve()
    scenario = base / _text(raw.get("scenario"), "scenario")
    if not scenario.is_file():
        raise ConfigError("scenario", f"expected a scenario YAML file, {str(scenario)!r} does not exist")
    cfg_raw = read_yaml(scenario, "scenario")
    if not isinstance(cfg_raw, Mapping):
        raise ConfigError("scenario", f"{str(scenario)!r} is not a mapping, got {describe(cfg_raw)}")
    try:
        cfg = validate_config(cfg_raw, base_dir=scenario.parent)
    except ConfigError as exc:
        raise ConfigError(f"scenario.{exc.field}", exc.problem) from None
    if cfg["structure"]["type"] == "lagrangian":
        raise ConfigError("scenario.structure.type", "a lagrangian structure takes no ground motion; a study "
                                                     "needs floors excited at the base")
    records = parse_records(raw["records"]) if raw.get("records") is not None else ()
    synth = raw.get("synthetic")
    if synth is None:
        synthetic = ()
    elif isinstance(synth, Mapping):
        synthetic = (parse_synthetic(synth, field="synthetic"),)
    else:
        synthetic = tuple(parse_synthetic(s, field=f"synthetic[{i}]") for i, s in enumerate(_list(raw, "synthetic")))
    if not records and not synthetic:
        raise ConfigError("records", "expected at least one record: give records, synthetic or both")
    duration = raw.get("duration_s")
    return Study(name=_text(raw.get("name", name), "name"), scenario_path=str(scenario), scenario_config=cfg,
                 designs=_designs(raw), records=records, synthetic=synthetic, scales=_scales(raw),
                 duration_s=None if duration is None else _positive(duration, "duration_s"),
                 story_heights_m=_heights(raw.get("story_heights_m", 1.0)), base_dir=str(base),
                 description=str(raw.get("description", "")))


def load_study(path) -> Study:
    """Read and validate a study YAML file (:func:`parse_study`)."""
    p = Path(path)
    raw = read_yaml(p, "<file>")
    if raw is None:
        raise ConfigError("<root>", f"{str(p)!r} is empty; expected scenario, designs and records")
    return parse_study(raw, base_dir=p.resolve().parent, name=p.stem)


# --------------------------------------------------------------------------- running
@dataclass(frozen=True, eq=False)
class StudyResult:
    """Outcome of :func:`run_study`.

    Attributes
    ----------
    rows : tuple of dict
        The table, canonical order (one row per run, keys ``runs.COLUMNS``).
    table_path : Path
    report_path, png_path : Path or None
        None when the report was not asked for.
    parquet_path : Path or None
        Written only when pyarrow is installed.
    n_run, n_skipped : int
        Runs simulated now / found done in the table.
    n_reference : int
        Uncontrolled normalizer simulations done now (one per ``(record, scale)`` with a run to do).
    executors : tuple of int
        Process ids that simulated this time's runs.
    backend : str
        ``in-process`` or the Dask scheduler address.
    n_workers : int
    wall_s : float
    timings_s : dict
        ``prepare`` (records, scenarios, designs), ``execute`` (backend start, runs, stop) and
        ``finish`` (table rewrite, report) wall times.
    """

    study: Study
    rows: tuple
    table_path: Path
    report_path: Path | None
    png_path: Path | None
    parquet_path: Path | None
    n_run: int
    n_skipped: int
    n_reference: int
    executors: tuple
    backend: str
    n_workers: int
    wall_s: float
    timings_s: dict = field(default_factory=dict)


def _key(row: Mapping) -> tuple:
    return (row["design"], row["record"], row["scale"])


def run_study(study: Study, *, out_dir, workers: int = 1, scheduler: str | None = None,
              progress: bool = True, report: bool = True) -> StudyResult:
    """Run every run of ``study`` not yet in ``out_dir/results.csv``; write the table and the report.

    Parameters
    ----------
    study : Study
    out_dir : path
        Results directory (created); re-running into it resumes.
    workers : int
        0: in this process; N >= 1: a LocalCluster of N processes (ignored with ``scheduler``).
    scheduler : str, optional
        Address of an existing Dask scheduler.
    progress : bool
        Show a progress bar (tqdm, on stderr).
    report : bool
        Write ``report.html`` / ``report.png`` (False: the table only).

    Returns
    -------
    StudyResult
    """
    from tqdm import tqdm

    t0 = time.perf_counter()
    check_backend(workers=workers, scheduler=scheduler)
    prepared = prepare_study(study)
    t1 = time.perf_counter()
    table = ResultsTable(out_dir)
    current = {spec.key: spec for spec in prepared.runs}
    done = {}
    for row in table.rows:       # the latest row of a run whose inputs are unchanged
        spec = current.get(_key(row))
        if spec is not None and row["inputs_sha256"] == spec.inputs_sha256:
            done[spec.key] = row
    pending = [spec for spec in prepared.runs if spec.key not in done]
    n_skipped, executors = len(done), set()
    n_reference = len({(s.record, s.scale) for s in pending})
    bar = tqdm(total=len(prepared.runs), initial=n_skipped, unit="run", desc=study.name, disable=not progress)
    address, n_workers = "none (nothing to run)", 0
    try:
        if pending:
            with open_backend(workers=workers, scheduler=scheduler) as backend:
                address, n_workers = backend.address, backend.n_workers
                for row, pid in backend.run(prepared, pending):
                    table.append(row)
                    done[_key(row)] = row
                    executors.add(pid)
                    bar.update(1)
        t2 = time.perf_counter()
        rows = tuple(done[spec.key] for spec in prepared.runs)
        parquet = table.finish(list(rows))
    finally:
        bar.close()
        table.close()
    html, png = write_report(prepared, rows, Path(out_dir)) if report else (None, None)
    return StudyResult(study=study, rows=rows, table_path=table.path, report_path=html, png_path=png,
                       parquet_path=parquet, n_run=len(pending), n_skipped=n_skipped, n_reference=n_reference,
                       executors=tuple(sorted(executors)), backend=address, n_workers=n_workers,
                       wall_s=time.perf_counter() - t0,
                       timings_s={"prepare": t1 - t0, "execute": t2 - t1, "finish": time.perf_counter() - t2})
