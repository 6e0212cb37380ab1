"""Linear elastic response spectra of a ground motion (Sd, Sv, Sa and the pseudo-spectra).

An SDOF oscillator of period ``T`` (``w = 2 pi / T``) and damping ratio ``zeta``, at rest at
t = 0, in displacement ``u`` relative to the ground::

    u'' + 2 zeta w u' + w^2 u = -a_g(t)

``Sd = max |u|``, ``Sv = max |u'|``, ``Sa = max |u'' + a_g| = max |2 zeta w u' + w^2 u|``
(absolute acceleration), ``PSv = w Sd``, ``PSa = w^2 Sd``; maxima over the sample instants.

Integrator: Nigam & Jennings (1969) -- the exact solution for an excitation linear between
samples, which is what a sampled record means under first-order hold. The recurrence
``[u, u']_(k+1) = E [u, u', p_k, (p_(k+1) - p_k)/h]`` takes its coefficients ``E`` (the first
two rows of ``expm(A_aug h)`` of the oscillator augmented with ``p' = s``, ``s' = 0``); this
equals the closed-form Nigam-Jennings coefficients for every ``zeta`` (also ``zeta >= 1``)
without case distinctions, and is vectorized over the periods. ``substeps > 1`` integrates
the same piecewise-linear excitation at ``h = dt / substeps`` (still exact) to catch peaks
between the record's samples.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ..errors import ConfigError, describe
from ..ground_motion import STANDARD_GRAVITY_M_S2, GroundMotion

__all__ = ["ResponseSpectrum", "response_spectrum", "spectral_acceleration", "nigam_jennings_coefficients"]


@dataclass(frozen=True, eq=False)
class ResponseSpectrum:
    """Elastic response spectrum of one record at one damping ratio.

    Attributes
    ----------
    record : str
    periods_s : (P,) ``T``
    damping_ratio : float
    sd_m : (P,) spectral displacement ``max |u|``
    sv_m_s : (P,) spectral (relative) velocity ``max |u'|``
    sa_m_s2 : (P,) spectral absolute acceleration ``max |u'' + a_g|``
    substeps : int
        Integration steps per record sample.
    """

    record: str
    periods_s: np.ndarray
    damping_ratio: float
    sd_m: np.ndarray
    sv_m_s: np.ndarray
    sa_m_s2: np.ndarray
    substeps: int = 1

    @property
    def omega_rad_s(self) -> np.ndarray:
        """(P,) ``2 pi / T``."""
        return 2.0 * np.pi / self.periods_s

    @property
    def psv_m_s(self) -> np.ndarray:
        """(P,) pseudo-velocity ``w Sd``."""
        return self.omega_rad_s * self.sd_m

    @property
    def psa_m_s2(self) -> np.ndarray:
        """(P,) pseudo-acceleration ``w^2 Sd``."""
        return self.omega_rad_s ** 2 * self.sd_m

    @property
    def psa_g(self) -> np.ndarray:
        """(P,) pseudo-acceleration in units of standard gravity."""
        return self.psa_m_s2 / STANDARD_GRAVITY_M_S2


def _periods(periods_s) -> np.ndarray:
    try:
        t = np.atleast_1d(np.asarray(periods_s, dtype=np.float64))
    except (TypeError, ValueError):
        raise ConfigError("periods_s", f"expected positive periods (s), got {describe(periods_s)}",
                          source="argument") from None
    if t.ndim != 1 or t.size == 0 or not np.all(np.isfinite(t)) or np.any(t <= 0):
        raise ConfigError("periods_s", f"expected a non-empty 1-D array of positive finite periods (s), "
                                       f"got {describe(periods_s)}", source="argument")
    return t


def _damping(zeta) -> float:
    if isinstance(zeta, bool) or not isinstance(zeta, (int, float, np.floating, np.integer)) \
            or not np.isfinite(zeta) or zeta < 0:
        raise ConfigError("damping_ratio", f"expected a non-negative finite ratio, got {describe(zeta)}",
                          source="argument")
    return float(zeta)


def nigam_jennings_coefficients(omega_rad_s, damping_ratio: float, h_s: float) -> np.ndarray:
    """Exact one-step coefficients for piecewise-linear excitation, shape (P, 2, 4).

    ``[u, u']_(k+1) = E @ [u_k, u'_k, p_k, (p_(k+1) - p_k) / h]`` for
    ``u'' + 2 zeta w u' + w^2 u = p(t)``, ``p`` linear on ``[t_k, t_k + h]``.
    """
    w = np.atleast_1d(np.asarray(omega_rad_s, dtype=np.float64))
    a = np.zeros((w.size, 4, 4))
    a[:, 0, 1] = 1.0
    a[:, 1, 0] = -w ** 2
    a[:, 1, 1] = -2.0 * damping_ratio * w
    a[:, 1, 2] = 1.0
    a[:, 2, 3] = 1.0
    return scipy.linalg.expm(a * h_s)[:, :2, :]


def response_spectrum(gm: GroundMotion, periods_s, *, damping_ratio: float = 0.05,
                      substeps: int = 1) -> ResponseSpectrum:
    """Elastic response spectrum of ``gm`` at ``periods_s``.

    Parameters
    ----------
    gm : GroundMotion
    periods_s : (P,) array_like, positive
    damping_ratio : float, >= 0
    substeps : int, >= 1
        Integration steps per record interval (the excitation is interpolated linearly).

    Returns
    -------
    ResponseSpectrum
    """
    t = _periods(periods_s)
    zeta = _damping(damping_ratio)
    if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1:
        raise ConfigError("substeps", f"expected an integer >= 1, got {describe(substeps)}", source="argument")
    h = gm.dt_s / substeps
    p = -gm.acceleration_m_s2
    if substeps > 1:
        fine = np.arange((gm.n_samples - 1) * substeps + 1) * h
        p = np.interp(fine, gm.time_s, p)
    w = 2.0 * np.pi / t
    e = nigam_jennings_coefficients(w, zeta, h)
    e00, e01, e02, e03 = (e[:, 0, j] for j in range(4))
    e10, e11, e12, e13 = (e[:, 1, j] for j in range(4))
    slopes = np.diff(p) / h
    u = np.zeros_like(w)
    v = np.zeros_like(w)
    sd = np.zeros_like(w)
    sv = np.zeros_like(w)
    sa = np.zeros_like(w)
    c_v, c_u = 2.0 * zeta * w, w ** 2
    for pk, sk in zip(p[:-1], slopes):
        u, v = e00 * u + e01 * v + e02 * pk + e03 * sk, e10 * u + e11 * v + e12 * pk + e13 * sk
        np.maximum(sd, np.abs(u), out=sd)
        np.maximum(sv, np.abs(v), out=sv)
        np.maximum(sa, np.abs(c_v * v + c_u * u), out=sa)
    return ResponseSpectrum(record=gm.name, periods_s=t, damping_ratio=zeta, sd_m=sd, sv_m_s=sv, sa_m_s2=sa,
                            substeps=int(substeps))


def spectral_acceleration(gm: GroundMotion, period_s: float, *, damping_ratio: float = 0.05,
                          pseudo: bool = True, substeps: int = 1) -> float:
    """Spectral acceleration at one period (m/s^2): ``PSa = w^2 Sd`` (default) or the absolute ``Sa``."""
    spec = response_spectrum(gm, [period_s], damping_ratio=damping_ratio, substeps=substeps)
    return float(spec.psa_m_s2[0] if pseudo else spec.sa_m_s2[0])
