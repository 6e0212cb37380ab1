"""Viscous damping models (Meirovitch 1990, sec. 4.10-4.11).

* Rayleigh (proportional): ``C = alpha M + beta K`` so ``zeta(w) = alpha/(2w) + beta w/2``.
* Modal: ``C = M Phi diag(2 zeta_j w_j) Phi^T M`` reproduces chosen ratios in the retained
  modes (and leaves the other modes undamped).
* Explicit: any symmetric PSD matrix, possibly non-proportional.
"""
from __future__ import annotations

import math

import numpy as np
import scipy.sparse

from ..errors import ConfigError
from .modal import ModalBasis, modal_analysis
from .structure import StructuralModel

__all__ = ["rayleigh_damping", "rayleigh_coefficients_for", "modal_damping", "explicit_damping",
           "rayleigh_ratio"]


def _finite(value, name: str, *, positive: bool = False, non_negative: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(name, f"expected a number, got {value!r}", source="argument") from None
    if not math.isfinite(v) or (positive and v <= 0) or (non_negative and v < 0):
        kind = "positive" if positive else "non-negative" if non_negative else "finite"
        raise ConfigError(name, f"expected a {kind} finite value, got {value!r}", source="argument")
    return v


def rayleigh_damping(model: StructuralModel, *, alpha: float, beta: float) -> StructuralModel:
    """Copy of ``model`` with ``C = alpha M + beta K`` (alpha in 1/s, beta in s, both >= 0)."""
    a = _finite(alpha, "alpha", non_negative=True)
    b = _finite(beta, "beta", non_negative=True)
    return model.with_damping(a * model.mass + b * model.stiffness)


def rayleigh_ratio(omega_rad_s, *, alpha: float, beta: float) -> np.ndarray:
    """Damping ratio ``alpha / (2 w) + beta w / 2`` of Rayleigh damping at ``omega_rad_s``."""
    w = np.asarray(omega_rad_s, dtype=np.float64)
    return alpha / (2.0 * w) + beta * w / 2.0


def rayleigh_coefficients_for(omega1: float, omega2: float, zeta1: float, zeta2: float) -> tuple[float, float]:
    """Rayleigh ``(alpha, beta)`` giving ratio ``zeta1`` at ``omega1`` and ``zeta2`` at ``omega2`` (rad/s).

    Solves ``zeta_i = alpha / (2 w_i) + beta w_i / 2``::

        alpha = 2 w1 w2 (zeta1 w2 - zeta2 w1) / (w2^2 - w1^2)
        beta  = 2 (zeta2 w2 - zeta1 w1) / (w2^2 - w1^2)

    Raises
    ------
    ConfigError
        If a frequency is not positive, the frequencies coincide, or a coefficient
        would be negative (the requested ratios cannot be met with PSD damping).
    """
    w1 = _finite(omega1, "omega1", positive=True)
    w2 = _finite(omega2, "omega2", positive=True)
    z1 = _finite(zeta1, "zeta1", non_negative=True)
    z2 = _finite(zeta2, "zeta2", non_negative=True)
    if abs(w2 - w1) <= 1e-12 * max(w1, w2):
        raise ConfigError("omega2", f"expected a frequency different from omega1 = {w1!r}, got {omega2!r}",
                          source="argument")
    den = w2 * w2 - w1 * w1
    alpha = 2.0 * w1 * w2 * (z1 * w2 - z2 * w1) / den
    beta = 2.0 * (z2 * w2 - z1 * w1) / den
    tol = 1e-12 * (z1 + z2)
    if alpha < -tol * max(w1, w2) or beta < -tol / max(w1, w2):
        raise ConfigError("zeta2", f"ratios zeta1={z1!r} at omega1={w1!r}, zeta2={z2!r} at omega2={w2!r} give "
                          f"alpha={alpha:.3e}, beta={beta:.3e}; expected both >= 0 (PSD damping)",
                          source="argument")
    return max(alpha, 0.0), max(beta, 0.0)


def modal_damping(model: StructuralModel, ratios, *, basis: ModalBasis | None = None) -> StructuralModel:
    """Copy of ``model`` with ``C = M Phi diag(2 zeta_j w_j) Phi^T M``.

    Parameters
    ----------
    model : StructuralModel
        n DOFs.
    ratios : float or (r,) array_like
        Damping ratios of the r lowest modes (a scalar applies to every mode of ``basis``,
        or to all n modes when ``basis`` is omitted).
    basis : ModalBasis, optional
        Modes to damp (shapes (n, r')). Computed with :func:`modal_analysis` if omitted.
        Only the first r modes of the basis are used.

    Returns
    -------
    StructuralModel
        Dense C (n, n). Modes beyond the r damped ones get zero damping, because
        ``Phi^T M phi_k = 0`` for them.
    """
    z = np.atleast_1d(np.asarray(ratios, dtype=np.float64))
    if z.ndim != 1 or z.size == 0 or not np.all(np.isfinite(z)) or np.any(z < 0):
        raise ConfigError("ratios", f"expected non-negative finite damping ratios, got {ratios!r}",
                          source="argument")
    scalar = np.ndim(ratios) == 0
    if basis is None:
        r = model.n_dof if scalar else z.size
        if r > model.n_dof:
            raise ConfigError("ratios", f"expected at most {model.n_dof} ratios (DOFs), got {z.size}",
                              source="argument")
        basis = modal_analysis(model, n_modes=r)
    if basis.shapes.shape[0] != model.n_dof:
        raise ConfigError("basis", f"expected shapes with {model.n_dof} rows, got {basis.shapes.shape[0]}",
                          source="argument")
    r = basis.n_modes if scalar else z.size
    if r > basis.n_modes:
        raise ConfigError("ratios", f"expected at most {basis.n_modes} ratios (modes in basis), got {z.size}",
                          source="argument")
    z = np.full(r, z[0]) if scalar else z
    phi = basis.shapes[:, :r]
    m_phi = np.asarray(model.mass @ phi)
    c = (m_phi * (2.0 * z * basis.frequencies_rad_s[:r])) @ m_phi.T
    return model.with_damping(0.5 * (c + c.T))


def explicit_damping(model: StructuralModel, C) -> StructuralModel:
    """Copy of ``model`` with an explicit (n, n) damping matrix ``C`` (symmetric PSD, dense or sparse).

    Non-proportional matrices are accepted; :attr:`ModalBasis.modal_damping` shows their
    modal coupling.
    """
    if not scipy.sparse.issparse(C):
        C = np.asarray(C, dtype=np.float64)
    return model.with_damping(C)
