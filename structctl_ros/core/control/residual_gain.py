"""Peak gains of a sampled modal model's residual modes, in closed form (spillover bound).

A loop verified on its lowest modes leaves out the residual ones. Seen from the controller,
the residual modes are an additive, stable part ``P_R(z)`` of the sampled plant; by the
small-gain theorem the full loop is stable when the loop on the kept modes is and
``||P_R||_inf * ||(I - K P_S)^-1 K||_inf < 1`` (``K`` the controller, ``P_S`` the kept
modes; Zhou, Doyle & Glover, *Robust and Optimal Control*, sec. 9.2). This module gives
the first factor without an eigenvalue problem of the whole loop:
``||P_R||_inf <= sum_i sup_|z|=rho ||P_i(z)||_2``, each mode's peak exact.

For an uncoupled mode ``i`` (a 2x2 block ``Phi_i`` of the ZOH, input rows
``gamma0_i b_i^T + gamma1_i b_i^T z^-1``: the fractional-delay split of
``model.discretize.modal_block_zoh``; outputs ``C_i`` (p, 2)), ``P_i(z) b`` is rank one:
``||P_i(z)|| = ||b_i|| |C_i adj(zI - Phi_i)(gamma0 + gamma1 z^-1)| / |det(zI - Phi_i)|``.
On ``z = rho e^{j theta}`` the squared numerator and denominator are quadratics in
``x = sin^2(theta / 2)`` (and in ``cos^2(theta / 2)``, which resolves a peak near
``theta = pi`` as finely), so the peak is the largest of the ratio at the ends and at the
real roots in ``[0, 1]`` of one quadratic equation. A whole period of delay multiplies by
``z^-d``, of modulus ``rho^-d``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import DesignError
from ..model.discretize import modal_block_zoh, uncoupled_modal_dynamics

__all__ = ["ResidualGain", "residual_mode_gains"]


@dataclass(frozen=True, eq=False)
class ResidualGain:
    """Peak gains of residual modes of a sampled modal model.

    Attributes
    ----------
    modes : (k,) int, the residual modes (0-based, in the model's order)
    peak_gain : (k,) float, ``sup_|z|=rho ||P_i(z)||_2`` of each (output units per input unit)
    total : float, their sum: an upper bound of ``||P_R||_inf`` on ``|z| = rho``
    spectral_radius : (k,) float, each mode's sampled ``max |z|`` (all below ``rho``)
    rho : float, the circle ``exp(-stability_tol dt)``
    dt_s, delay_periods : float
    """

    modes: np.ndarray
    peak_gain: np.ndarray
    total: float
    spectral_radius: np.ndarray
    rho: float
    dt_s: float
    delay_periods: float


def _coefficients(S: np.ndarray, P: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``f(x) = ||S - 2 P x||^2 + 4 ||Q||^2 x (1 - x) = q0 + q1 x + q2 x^2`` (rows of (k, p) arrays).

    With ``x = sin^2(theta / 2)``, ``S`` the value at ``theta = 0``, ``P = v + w`` and
    ``Q = v - w``, this is ``||u + v e^{j theta} + w e^{-j theta}||^2``; with
    ``x = cos^2(theta / 2)``, ``S`` the value at ``theta = pi`` and ``-P``, the same about pi.
    ``S`` is passed in, computed without the cancellation ``u + v + w`` would suffer near a
    lightly damped pole close to ``z = 1`` (or ``-1``).
    """
    qq, pp, sp = np.sum(Q * Q, -1), np.sum(P * P, -1), np.sum(S * P, -1)
    return np.sum(S * S, -1), 4.0 * (qq - sp), 4.0 * (pp - qq)


def _peak_ratio(num: tuple, den: tuple) -> np.ndarray:
    """``max_{x in [0, 1/2]} N(x) / D(x)`` for quadratics ``N, D`` (coefficient triples of
    (k,) arrays, ``D > 0`` there): at the ends and the stationary points. Half the range: each
    parametrization is evaluated on the half circle next to its own expansion point, where
    its coefficients carry no cancellation."""
    n0, n1, n2 = num
    d0, d1, d2 = den
    ratio = lambda x: (n0 + n1 * x + n2 * x * x) / (d0 + d1 * x + d2 * x * x)  # noqa: E731
    best = np.maximum(ratio(np.zeros_like(n0)), ratio(np.full_like(n0, 0.5)))
    # (N/D)' = 0  <=>  a x^2 + b x + e = 0 (the cubic terms cancel)
    a, b, e = n2 * d1 - n1 * d2, 2.0 * (n2 * d0 - n0 * d2), n1 * d0 - n0 * d1
    scale = np.maximum.reduce([np.abs(a), np.abs(b), np.abs(e), np.full_like(a, np.finfo(float).tiny)])
    a, b, e = a / scale, b / scale, e / scale
    disc = b * b - 4.0 * a * e
    root = np.sqrt(np.maximum(disc, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        q = -0.5 * (b + np.copysign(root, b))           # the stable pair of roots: q / a and e / q
        candidates = [np.where(disc >= 0, q / a, np.nan), np.where(disc >= 0, e / q, np.nan)]
    for x in candidates:
        inside = np.isfinite(x) & (x >= 0.0) & (x <= 0.5)
        best = np.where(inside, np.maximum(best, ratio(np.where(inside, x, 0.0))), best)
    return best


def residual_mode_gains(plant, modes, dt_s: float, *, delay_periods: float = 0.0,
                        stability_tol: float = 0.0) -> ResidualGain:
    """Peak gain of each of ``modes`` of the modal ``plant`` sampled as the loop executes it.

    Parameters
    ----------
    plant : StateSpaceModel in modal coordinates ``[eta; eta']`` with uncoupled modes
        (``model.discretize.uncoupled_modal_dynamics``), inputs on the velocity rows only and
        ``D = 0`` (displacement and velocity sensors)
    modes : (k,) int, 0-based mode indices
    dt_s : sample period (s); delay_periods : computation delay ``d + tau`` (periods)
    stability_tol : float >= 0 (1/s): the peaks are taken on ``|z| = exp(-stability_tol dt)``

    Returns
    -------
    ResidualGain

    Raises
    ------
    DesignError
        A plant not of that form, a mode index out of range, or a mode whose sampled poles
        are not inside ``|z| < rho`` (an unstable or undamped mode has no finite peak).
    """
    A, B, C, D = (np.asarray(getattr(plant, k), dtype=float) for k in "ABCD")
    n = A.shape[0]
    N = n // 2
    uncoupled, coupling = uncoupled_modal_dynamics(A)
    if uncoupled is None or np.any(B[:N]):
        raise DesignError(f"residual_mode_gains: expected a modal plant with uncoupled modes and inputs on the "
                          f"velocity rows, got coupling {coupling:.3g} and max|B[:N]| "
                          f"{float(np.max(np.abs(B[:N]), initial=0.0)):.3g}")
    if np.any(D):
        raise DesignError("residual_mode_gains: expected D = 0 (displacement or velocity sensors), got "
                          f"max|D| = {float(np.max(np.abs(D))):.3g}")
    idx = np.asarray(modes, dtype=int).ravel()
    if idx.size and (idx.min() < 0 or idx.max() >= N):
        raise DesignError(f"modes: expected indices in 0..{N - 1}, got {idx.min()}..{idx.max()}")
    if not (np.isfinite(stability_tol) and stability_tol >= 0):
        raise DesignError(f"stability_tol: expected a finite value >= 0 (1/s), got {stability_tol!r}")
    rho = math.exp(-stability_tol * dt_s)
    if idx.size == 0:
        empty = np.zeros(0)
        for arr in (idx, empty):
            arr.setflags(write=False)
        return ResidualGain(modes=idx, peak_gain=empty, total=0.0, spectral_radius=empty, rho=rho,
                            dt_s=float(dt_s), delay_periods=float(delay_periods))
    Phi, g0, g1, d = modal_block_zoh(-uncoupled[N + idx, idx], -uncoupled[N + idx, N + idx], dt_s,
                                     delay_periods=delay_periods)     # per unit modal force
    a, b, c, e = Phi[:, 0, 0], Phi[:, 0, 1], Phi[:, 1, 0], Phi[:, 1, 1]
    trace, det = a + e, a * e - b * c
    disc = trace * trace - 4.0 * det
    root = np.sqrt(np.abs(disc))
    radius = np.where(disc >= 0, 0.5 * (np.abs(trace) + root), np.sqrt(np.maximum(det, 0.0)))
    if np.any(radius >= rho):
        bad = idx[radius >= rho]
        raise DesignError(f"residual modes: expected sampled poles inside |z| < {rho:.12g}, got modes "
                          f"{bad[:10].tolist()} with spectral radius up to {float(radius.max()):.12g} "
                          "(undamped or unstable modes have no finite peak gain)")
    # on z = rho w, |w| = 1: (z I - Phi)^-1 (g0 + g1 / z) = (w I - Phi')^-1 (g0' + g1' conj(w)), and
    # adj(w I - Phi') g = w g + [-e' g_eta + b' g_v; c' g_eta - a' g_v]
    a_, b_, c_, e_ = a / rho, b / rho, c / rho, e / rho
    g0_, g1_ = g0 / rho, g1 / rho**2
    Cm = np.stack([C[:, idx].T, C[:, N + idx].T], axis=2)         # (k, p, 2)
    out = lambda v: np.einsum("kpj,kj->kp", Cm, v)                 # noqa: E731

    def adj(g, sign):   # adj(sign I - Phi') g, formed from sign - a', sign - e' (no cancellation)
        return np.stack([(sign - e_) * g[:, 0] + b_ * g[:, 1], c_ * g[:, 0] + (sign - a_) * g[:, 1]], axis=1)

    def rest(g):
        return np.stack([-e_ * g[:, 0] + b_ * g[:, 1], c_ * g[:, 0] - a_ * g[:, 1]], axis=1)

    # numerator u + v w + w' conj(w): v = C g0', w' = C rest(g1'), u = C (rest(g0') + g1')
    P_num, Q_num = out(g0_ + rest(g1_)), out(g0_ - rest(g1_))
    at_one = out(adj(g0_ + g1_, 1.0))              # theta = 0: C adj(I - Phi') (g0' + g1')
    at_pi = out(adj(g0_ - g1_, -1.0))              # theta = pi: C adj(-I - Phi') (g0' - g1'), w = -1
    # denominator |w^2 - t w + delta| = |w - t + delta conj(w)|: v = 1, w' = delta
    dl = a_ * e_ - b_ * c_
    P_den, Q_den = (1.0 + dl)[:, None], (1.0 - dl)[:, None]
    den_one = ((1.0 - a_) * (1.0 - e_) - b_ * c_)[:, None]       # det(I - Phi')
    den_pi = -((1.0 + a_) * (1.0 + e_) - b_ * c_)[:, None]       # value at w = -1: -det(I + Phi')
    near_one = _peak_ratio(_coefficients(at_one, P_num, Q_num), _coefficients(den_one, P_den, Q_den))
    near_pi = _peak_ratio(_coefficients(at_pi, -P_num, Q_num), _coefficients(den_pi, -P_den, Q_den))
    ratio = np.maximum(near_one, near_pi)
    b_norm = np.linalg.norm(B[N + idx], axis=1)
    peak = np.sqrt(np.maximum(ratio, 0.0)) * b_norm / rho**d
    for arr in (idx, peak, radius):
        arr.setflags(write=False)
    return ResidualGain(modes=idx, peak_gain=peak, total=float(np.sum(peak)), spectral_radius=radius, rho=rho,
                        dt_s=float(dt_s), delay_periods=float(delay_periods))
