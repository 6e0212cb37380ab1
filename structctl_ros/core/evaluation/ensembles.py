"""Record sets for evaluating a design: scaled real records and seeded synthetic ensembles.

A record set is a list of :class:`RecordSpec` -- a built-in record name (see
:func:`~structctl_ros.core.ground_motion.list_builtins`) or a PEER ``.AT2`` path, with at
most one scaling rule:

* ``scale``: multiply by this factor;
* ``target_pga_g``: scale so that ``max |a_g|`` equals this PGA (g);
* ``target_sa_g`` with ``period_s`` (and ``damping_ratio``, default 0.05): scale so that the
  pseudo-spectral acceleration ``PSa(T1) = w1^2 Sd(T1)`` equals this value (g), the usual
  code-based scaling (e.g. to a design spectrum at the fundamental period).

Scaling is applied after an optional resampling to the plant rate, so the target holds
exactly for the record the plant sees. A synthetic ensemble (:class:`SyntheticEnsembleSpec`)
draws ``n_records`` Kanai-Tajimi or Clough-Penzien records from
:mod:`~structctl_ros.core.ground_motion`; record ``i`` uses the seed
``SeedSequence([seed, i])``, so one seed reproduces the ensemble and different seeds share
no record. Mappings (from YAML) are read by :func:`parse_records` / :func:`parse_synthetic`,
whose errors name the field, e.g. ``records[2].target_pga_g``.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from pathlib import Path
from types import MappingProxyType
from typing import Iterator, Mapping, Sequence

import numpy as np

from .. import ground_motion as gmm
from ..errors import ConfigError, describe
from .spectra import spectral_acceleration

__all__ = ["RecordSpec", "SyntheticEnsembleSpec", "Ensemble", "parse_records", "parse_synthetic",
           "resolve_records", "synthetic_ensemble", "SYNTHETIC_MODELS"]

SYNTHETIC_MODELS = ("kanai_tajimi", "clough_penzien")
_ENVELOPE_KEYS = ("rise_s", "strong_s", "decay_1_s")


def _number(values: Mapping, key: str, field: str, *, positive: bool, optional: bool) -> None:
    value = values.get(key)
    if value is None and optional:
        return
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
            or not np.isfinite(value) or value < 0 or (positive and value == 0):
        kind = "positive" if positive else "non-negative"
        raise ConfigError(f"{field}.{key}", f"expected a {kind} finite number, got {describe(value)}")


def _known_keys(values: Mapping, cls, field: str) -> None:
    allowed = tuple(f.name for f in fields(cls))
    for key in values:
        if key not in allowed:
            raise ConfigError(f"{field}.{key}", f"unknown key, expected one of {allowed}")


def _check_record(values: Mapping, field: str) -> None:
    source = values.get("source")
    if not isinstance(source, str) or not source.strip():
        raise ConfigError(f"{field}.source", f"expected a built-in record name or an .AT2 path, "
                                             f"got {describe(source)}")
    rules = [key for key in ("scale", "target_pga_g", "target_sa_g") if values.get(key) is not None]
    if len(rules) > 1:
        raise ConfigError(f"{field}.{rules[1]}", f"expected at most one of scale / target_pga_g / target_sa_g, "
                                                 f"got {rules}")
    for key in ("scale", "target_pga_g", "target_sa_g", "period_s"):
        _number(values, key, field, positive=True, optional=True)
    _number(values, "damping_ratio", field, positive=False, optional=False)
    if values.get("target_sa_g") is not None and values.get("period_s") is None:
        raise ConfigError(f"{field}.period_s", "expected the period T1 (s) at which target_sa_g applies, got None")
    if values.get("period_s") is not None and values.get("target_sa_g") is None:
        raise ConfigError(f"{field}.period_s", f"only used with target_sa_g, got period_s = "
                                               f"{describe(values['period_s'])} without it")
    if values.get("name") is not None and (not isinstance(values["name"], str) or not values["name"]):
        raise ConfigError(f"{field}.name", f"expected a non-empty string, got {describe(values['name'])}")


@dataclass(frozen=True)
class RecordSpec:
    """One record of a record set (see the module docstring for the scaling rules).

    Attributes
    ----------
    source : str
        Built-in record name or ``.AT2`` path (relative paths: to ``base_dir``).
    scale, target_pga_g, target_sa_g : float, optional
        At most one; none means the record as recorded.
    period_s : float, optional
        ``T1`` of ``target_sa_g`` (required with it, not allowed without it).
    damping_ratio : float
        Damping of the ``target_sa_g`` oscillator.
    name : str, optional
        Defaults to the built-in name or the file stem.
    """

    source: str
    scale: float | None = None
    target_pga_g: float | None = None
    target_sa_g: float | None = None
    period_s: float | None = None
    damping_ratio: float = 0.05
    name: str | None = None

    def __post_init__(self) -> None:
        _check_record(asdict(self), "record")


def _check_synthetic(values: Mapping, field: str) -> None:
    if values.get("model") not in SYNTHETIC_MODELS:
        raise ConfigError(f"{field}.model", f"expected one of {SYNTHETIC_MODELS}, "
                                            f"got {describe(values.get('model'))}")
    for key, least in (("n_records", 1), ("seed", 0)):
        value = values.get(key)
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < least:
            raise ConfigError(f"{field}.{key}", f"expected an integer >= {least}, got {describe(value)}")
    for key in ("duration_s", "dt_s", "omega_g_rad_s", "zeta_g", "omega_f_rad_s", "zeta_f", "S0_m2_s3"):
        _number(values, key, field, positive=True, optional=False)
    _number(values, "target_pga_g", field, positive=True, optional=True)
    if values["dt_s"] >= values["duration_s"]:
        raise ConfigError(f"{field}.dt_s", f"expected dt_s < duration_s = {values['duration_s']}, "
                                           f"got {values['dt_s']}")
    envelope = values.get("envelope")
    if envelope is not None:
        if not isinstance(envelope, Mapping):
            raise ConfigError(f"{field}.envelope", f"expected a mapping with keys among {_ENVELOPE_KEYS} "
                                                   f"(Amin-Ang envelope), got {describe(envelope)}")
        for key in envelope:
            if key not in _ENVELOPE_KEYS:
                raise ConfigError(f"{field}.envelope.{key}", f"unknown key, expected one of {_ENVELOPE_KEYS}")
            _number(envelope, key, f"{field}.envelope", positive=key != "rise_s", optional=False)


@dataclass(frozen=True)
class SyntheticEnsembleSpec:
    """Seeded ensemble of synthetic records (parameters of ``ground_motion.kanai_tajimi`` /
    ``clough_penzien``; ``omega_f_rad_s`` and ``zeta_f`` only matter for Clough-Penzien).

    Attributes
    ----------
    model : {"kanai_tajimi", "clough_penzien"}
    n_records : int, >= 1
    seed : int, >= 0
    duration_s, dt_s : float
    omega_g_rad_s, zeta_g, omega_f_rad_s, zeta_f, S0_m2_s3 : float
    envelope : mapping, optional
        Amin-Ang envelope parameters (``rise_s``, ``strong_s``, ``decay_1_s``; missing keys
        take the defaults of ``ground_motion.amin_ang_envelope``); stationary if None.
    target_pga_g : float, optional
        Scale every record to this PGA.
    """

    model: str = "kanai_tajimi"
    n_records: int = 10
    seed: int = 0
    duration_s: float = 30.0
    dt_s: float = 0.01
    omega_g_rad_s: float = 15.6
    zeta_g: float = 0.6
    omega_f_rad_s: float = 1.5
    zeta_f: float = 0.6
    S0_m2_s3: float = 0.01
    envelope: Mapping[str, float] | None = None
    target_pga_g: float | None = None

    def __post_init__(self) -> None:
        _check_synthetic({f.name: getattr(self, f.name) for f in fields(self)}, "synthetic")
        if self.envelope is not None:
            object.__setattr__(self, "envelope", MappingProxyType(dict(self.envelope)))


@dataclass(frozen=True, eq=False)
class Ensemble:
    """Resolved, scaled records.

    Attributes
    ----------
    motions : tuple of GroundMotion
    scale_factors : tuple of float
        Factor applied to each record as read / generated (1.0 if unscaled).
    description : str
    """

    motions: tuple
    scale_factors: tuple
    description: str = ""

    def __len__(self) -> int:
        return len(self.motions)

    def __iter__(self) -> Iterator[gmm.GroundMotion]:
        return iter(self.motions)

    @property
    def names(self) -> tuple[str, ...]:
        """Record names, in order."""
        return tuple(m.name for m in self.motions)


def parse_records(entries, *, field: str = "records") -> tuple[RecordSpec, ...]:
    """Record specs from a list of mappings (YAML); a bare string is ``{"source": string}``.

    Raises
    ------
    ConfigError
        Naming the field, e.g. ``records[2].target_pga_g``.
    """
    if isinstance(entries, (str, Mapping)) or not isinstance(entries, Sequence) or len(entries) == 0:
        raise ConfigError(field, f"expected a non-empty list of records, got {describe(entries)}")
    specs = []
    for i, entry in enumerate(entries):
        where = f"{field}[{i}]"
        values = {"source": entry} if isinstance(entry, str) else entry
        if not isinstance(values, Mapping):
            raise ConfigError(where, f"expected a mapping or a record name, got {describe(entry)}")
        _known_keys(values, RecordSpec, where)
        _check_record({"damping_ratio": 0.05, **values}, where)
        specs.append(RecordSpec(**values))
    return tuple(specs)


def parse_synthetic(entry: Mapping, *, field: str = "synthetic") -> SyntheticEnsembleSpec:
    """Synthetic-ensemble spec from a mapping (YAML); missing keys take the defaults."""
    if not isinstance(entry, Mapping):
        raise ConfigError(field, f"expected a mapping, got {describe(entry)}")
    _known_keys(entry, SyntheticEnsembleSpec, field)
    defaults = {f.name: f.default for f in fields(SyntheticEnsembleSpec)}
    _check_synthetic({**defaults, **entry}, field)
    return SyntheticEnsembleSpec(**entry)


def _scaled(gm: gmm.GroundMotion, factor: float, note: str) -> gmm.GroundMotion:
    return gmm.GroundMotion(name=gm.name, dt_s=gm.dt_s, acceleration_m_s2=gm.acceleration_m_s2 * factor,
                            units=gm.units, source=f"{gm.source} ({note}, x {factor:.6g})")


def _load(spec: RecordSpec, base_dir: Path | None, where: str) -> gmm.GroundMotion:
    if spec.source in gmm.list_builtins():
        gm = gmm.builtin(spec.source)
    else:
        path = Path(spec.source).expanduser()
        if not path.is_absolute() and base_dir is not None:
            path = Path(base_dir) / path
        if not path.is_file():
            raise ConfigError(f"{where}.source", f"expected a built-in record {gmm.list_builtins()} or an existing "
                                                 f".AT2 file, got {spec.source!r} (not found at {str(path)!r})")
        gm = gmm.read_at2(path)
    if spec.name:
        gm = gmm.GroundMotion(name=spec.name, dt_s=gm.dt_s, acceleration_m_s2=gm.acceleration_m_s2,
                              units=gm.units, source=gm.source)
    return gm


def resolve_records(specs: Sequence[RecordSpec], *, base_dir=None, dt_s: float | None = None,
                    field: str = "records") -> Ensemble:
    """Read, optionally resample to ``dt_s``, and scale every record of ``specs``.

    Parameters
    ----------
    specs : sequence of RecordSpec (e.g. from :func:`parse_records`)
    base_dir : path, optional
        Directory of relative ``.AT2`` paths (e.g. the YAML file's directory).
    dt_s : float, optional
        Resample (linear interpolation) to the plant rate before scaling.
    field : str
        Name of the list in error messages.

    Returns
    -------
    Ensemble
    """
    motions, factors = [], []
    for i, spec in enumerate(specs):
        where = f"{field}[{i}]"
        gm = _load(spec, base_dir, where)
        if dt_s is not None:
            gm = gmm.resample(gm, dt_s)
        if gm.pga_m_s2 == 0.0 and spec.scale is None and (spec.target_pga_g or spec.target_sa_g):
            raise ConfigError(f"{where}.source", f"record {gm.name!r} is identically zero, cannot scale it")
        if spec.target_pga_g is not None:
            factor = spec.target_pga_g * gmm.STANDARD_GRAVITY_M_S2 / gm.pga_m_s2
            gm = gmm.scale_to_pga(gm, spec.target_pga_g * gmm.STANDARD_GRAVITY_M_S2)
        elif spec.target_sa_g is not None:
            sa = spectral_acceleration(gm, spec.period_s, damping_ratio=spec.damping_ratio)
            factor = spec.target_sa_g * gmm.STANDARD_GRAVITY_M_S2 / sa
            gm = _scaled(gm, factor, f"PSa({spec.period_s:g} s, {spec.damping_ratio:g}) = {spec.target_sa_g:g} g")
        elif spec.scale is not None:
            factor = float(spec.scale)
            gm = _scaled(gm, factor, "scaled")
        else:
            factor = 1.0
        motions.append(gm)
        factors.append(float(factor))
    return Ensemble(motions=tuple(motions), scale_factors=tuple(factors),
                    description=f"{len(motions)} records: {', '.join(m.name for m in motions)}")


def _record_seed(seed: int, index: int) -> int:
    return int(np.random.SeedSequence([seed, index]).generate_state(1, dtype=np.uint64)[0])


def synthetic_ensemble(spec: SyntheticEnsembleSpec) -> Ensemble:
    """Generate the ``spec.n_records`` seeded synthetic records of ``spec``."""
    envelope = None
    if spec.envelope is not None:
        params = dict(spec.envelope)
        envelope = lambda t: gmm.amin_ang_envelope(t, **params)  # noqa: E731
    common = dict(duration_s=spec.duration_s, dt_s=spec.dt_s, omega_g_rad_s=spec.omega_g_rad_s,
                  zeta_g=spec.zeta_g, S0_m2_s3=spec.S0_m2_s3, envelope=envelope)
    if spec.model == "clough_penzien":
        common.update(omega_f_rad_s=spec.omega_f_rad_s, zeta_f=spec.zeta_f)
    generate = gmm.clough_penzien if spec.model == "clough_penzien" else gmm.kanai_tajimi
    motions, factors = [], []
    for i in range(spec.n_records):
        gm = generate(seed=_record_seed(spec.seed, i), name=f"{spec.model}_{spec.seed}_{i:03d}", **common)
        factor = 1.0
        if spec.target_pga_g is not None:
            factor = spec.target_pga_g * gmm.STANDARD_GRAVITY_M_S2 / gm.pga_m_s2
            gm = gmm.scale_to_pga(gm, spec.target_pga_g * gmm.STANDARD_GRAVITY_M_S2)
        motions.append(gm)
        factors.append(float(factor))
    return Ensemble(motions=tuple(motions), scale_factors=tuple(factors),
                    description=f"{spec.n_records} {spec.model} records, seed {spec.seed}")
