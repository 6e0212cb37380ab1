"""Passive tuned mass damper (TMD) attached to one DOF of a structural model.

Den Hartog (1956, *Mechanical Vibrations*, sec. 3.3): for an undamped primary mass ``M``
under a harmonic force, with an absorber of mass ``m = mu M``, the amplification curve
passes through two points independent of the absorber damping; the tuning

    f_opt = w_d / w_s = 1 / (1 + mu),    zeta_opt = sqrt(3 mu / (8 (1 + mu)^3))

makes those two fixed points equally high (``sqrt(1 + 2/mu)`` times the static deflection)
and the curve nearly flat there. For a multi-DOF structure the absorber is tuned to one
mode ``phi`` (``phi = 1`` at the attachment DOF) with the primary mass taken as the modal
mass ``M = phi^T M phi`` and ``w_s`` the mode's undamped frequency; this is the usual
single-mode approximation (exact for one DOF, good for well-separated modes and light
structural damping). Den Hartog's optimum is for force excitation of the primary; under
ground acceleration it is near-optimal for small ``mu``.

The absorber DOF, like the structure's, is measured relative to the ground, so the rigid
ground influence stays ``r = ones`` for a shear building.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError, describe
from ..model.modal import modal_analysis
from ..model.structure import StructuralModel

__all__ = ["TunedMassDamper", "den_hartog_tuning", "add_tmd"]


def den_hartog_tuning(mass_ratio: float) -> tuple[float, float]:
    """Den Hartog's optimal ``(frequency ratio w_d/w_s, absorber damping ratio)`` for ``mu``."""
    mu = _positive(mass_ratio, "tmd.mass_ratio")
    return 1.0 / (1.0 + mu), math.sqrt(3.0 * mu / (8.0 * (1.0 + mu) ** 3))


@dataclass(frozen=True, eq=False)
class TunedMassDamper:
    """A TMD design and the structure it is attached to.

    Attributes
    ----------
    model : StructuralModel
        Augmented model, n + 1 DOFs; the absorber is the last DOF.
    mass_kg, stiffness_n_m, damping_n_s_m : float
        Absorber mass ``m``, spring ``k = m w_d^2`` and dashpot ``c = 2 zeta m w_d``.
    frequency_rad_s : float
        Absorber frequency ``w_d = f w_s``.
    frequency_ratio, damping_ratio, mass_ratio : float
        ``f``, ``zeta``, ``mu = m / M_modal``.
    attached_dof : int
        Index of the structure DOF the absorber hangs on.
    mode : int
        1-based mode it is tuned to.
    modal_frequency_rad_s, modal_mass_kg : float
        ``w_s`` and ``phi^T M phi`` with ``phi[attached_dof] = 1``.
    """

    model: StructuralModel
    mass_kg: float
    stiffness_n_m: float
    damping_n_s_m: float
    frequency_rad_s: float
    frequency_ratio: float
    damping_ratio: float
    mass_ratio: float
    attached_dof: int
    mode: int
    modal_frequency_rad_s: float
    modal_mass_kg: float


def _positive(value, field: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
            or not math.isfinite(value) or value <= 0:
        raise ConfigError(field, f"expected a positive finite number, got {describe(value)}", source="argument")
    return float(value)


def _dof(model: StructuralModel, floor: int | str) -> int:
    if isinstance(floor, str):
        return model.dof_index(floor)
    if isinstance(floor, bool) or not isinstance(floor, (int, np.integer)) or not -model.n_dof <= floor < model.n_dof:
        raise ConfigError("tmd.floor", f"expected a DOF name or an index in -{model.n_dof}..{model.n_dof - 1}, "
                                       f"got {describe(floor)}", source="argument")
    return int(floor) % model.n_dof


def add_tmd(model: StructuralModel, *, mass_ratio: float, floor: int | str = -1, mode: int = 1,
            frequency_ratio: float | None = None, damping_ratio: float | None = None,
            name: str = "tmd") -> TunedMassDamper:
    """Attach a TMD to DOF ``floor`` of ``model``, tuned to ``mode`` (Den Hartog by default).

    Parameters
    ----------
    model : StructuralModel, n DOFs (dense or sparse; the result is dense)
    mass_ratio : float
        ``mu``, absorber mass over the modal mass of ``mode`` (``phi = 1`` at ``floor``).
    floor : int or str
        Attachment DOF (index, negative from the end, or name); default the top floor.
    mode : int
        1-based mode number (ascending frequency).
    frequency_ratio, damping_ratio : float, optional
        Override Den Hartog's ``f_opt`` / ``zeta_opt`` (e.g. to sweep the absorber damping).
    name : str
        Name of the absorber DOF.

    Returns
    -------
    TunedMassDamper

    Raises
    ------
    ConfigError
        Bad ratios, floor or mode, or a mode with no motion at ``floor``.
    """
    mu = _positive(mass_ratio, "tmd.mass_ratio")
    j = _dof(model, floor)
    if isinstance(mode, bool) or not isinstance(mode, (int, np.integer)) or not 1 <= mode <= model.n_dof:
        raise ConfigError("tmd.mode", f"expected a mode number in 1..{model.n_dof}, got {describe(mode)}",
                          source="argument")
    f_opt, zeta_opt = den_hartog_tuning(mu)
    f = f_opt if frequency_ratio is None else _positive(frequency_ratio, "tmd.frequency_ratio")
    if damping_ratio is None:
        zeta = zeta_opt
    elif isinstance(damping_ratio, bool) or not isinstance(damping_ratio, (int, float)) \
            or not math.isfinite(damping_ratio) or damping_ratio < 0:
        raise ConfigError("tmd.damping_ratio", f"expected a non-negative finite ratio, got {describe(damping_ratio)}",
                          source="argument")
    else:
        zeta = float(damping_ratio)
    basis = modal_analysis(model, n_modes=int(mode))
    phi = basis.shapes[:, mode - 1]
    if abs(phi[j]) <= 1e-9 * np.max(np.abs(phi)):
        raise ConfigError("tmd.floor", f"mode {mode} has (almost) no motion at DOF {model.dof_names[j]!r}; "
                                       "a TMD there cannot tune to it", source="argument")
    phi = phi / phi[j]
    w_s = float(basis.frequencies_rad_s[mode - 1])
    if w_s == 0.0:
        raise ConfigError("tmd.mode", f"mode {mode} is a rigid-body mode (w = 0), nothing to tune to",
                          source="argument")
    mass, damping, stiffness = model.dense()
    m_modal = float(phi @ mass @ phi)
    m_d = mu * m_modal
    w_d = f * w_s
    k_d, c_d = m_d * w_d ** 2, 2.0 * zeta * m_d * w_d
    n = model.n_dof
    link = np.zeros(n + 1)
    link[j], link[n] = -1.0, 1.0  # absorber stroke = q_tmd - q_j
    spring = np.outer(link, link)

    def grow(mat: np.ndarray) -> np.ndarray:
        out = np.zeros((n + 1, n + 1))
        out[:n, :n] = mat
        return out

    m_aug = grow(mass)
    m_aug[n, n] = m_d
    augmented = StructuralModel(mass=m_aug, stiffness=grow(stiffness) + k_d * spring,
                                damping=grow(damping) + c_d * spring, dof_names=model.dof_names + (name,),
                                description=f"{model.description or 'structure'} + TMD on "
                                            f"{model.dof_names[j]} (mu={mu:g}, mode {mode})")
    return TunedMassDamper(model=augmented, mass_kg=m_d, stiffness_n_m=k_d, damping_n_s_m=c_d, frequency_rad_s=w_d,
                           frequency_ratio=f, damping_ratio=zeta, mass_ratio=mu, attached_dof=j, mode=int(mode),
                           modal_frequency_rad_s=w_s, modal_mass_kg=m_modal)
