"""Kalman-Bucy (continuous) and discrete Kalman filters for sampled structures.

* :func:`kalman_bucy` - steady-state filter Riccati equation
  ``A P + P A^T - P C^T Rv^-1 C P + G Qw G^T = 0``, ``L = P C^T Rv^-1``.
* :func:`kalman_bucy_covariance` - the time-varying covariance ``P(t)`` from ``P0``.
* :func:`discrete_kalman` - the sampled system with exact (Van Loan) process noise
  and the steady-state a-priori covariance from the DARE.
* :func:`filterpy_filter` - a configured :class:`filterpy.kalman.KalmanFilter`.

Noise convention: ``x' = A x + B u + G w``, ``E[w(t) w(s)^T] = Qw delta(t - s)``;
``y = C x + D u + v`` with ``E[v v^T] = Rv delta`` (continuous spectral density). A
continuous measurement averaged over a sample ``dt`` has discrete covariance
``Rd = Rv / dt`` (``measurement_noise="continuous"``, the default).
"""
from __future__ import annotations

import numpy as np
import scipy.linalg as sla
from scipy.integrate import solve_ivp

from ..errors import DesignError, describe
from . import _checks as chk
from ..model.discretize import discretize_noise_van_loan, zoh_matrices
from .lqr import closed_loop_check
from .results import DiscreteKalmanResult, KalmanBucyResult

__all__ = ["kalman_bucy", "kalman_bucy_covariance", "discrete_kalman", "filterpy_filter",
           "process_noise"]


def process_noise(n: int, Qw, G=None) -> np.ndarray:
    """``G Qw G^T`` validated: ``G (n, nw)`` (identity when None), ``Qw (nw, nw)`` PSD."""
    if G is None:
        Qw = chk.psd("Qw", chk.weight("Qw", Qw, n))
        return Qw
    G = chk.as_matrix("G", G, rows=n, cols=1 if np.ndim(G) == 1 else None)
    Qw = chk.psd("Qw", chk.weight("Qw", Qw, G.shape[1]))
    out = G @ Qw @ G.T
    return 0.5 * (out + out.T)


def _require_detectable(A, C, *, discrete: bool) -> None:
    bad = chk.uncontrollable_modes(A.T, C.T, discrete=discrete)
    if bad:
        region = "|lambda| >= 1" if discrete else "Re(lambda) >= 0"
        raise DesignError(
            f"(A, C): expected a detectable pair, got unobservable eigenvalue(s) with {region} "
            f"(PBH rank test failed): {chk.format_eigs(bad)}")


def _validated(A, C, Qw, Rv, G):
    A = chk.square("A", A)
    n = A.shape[0]
    C = chk.as_matrix("C", C, cols=n, rows=1 if np.ndim(C) == 1 else None)
    Rv = chk.pd("Rv", chk.weight("Rv", Rv, C.shape[0]))
    return A, C, process_noise(n, Qw, G), Rv


def kalman_bucy(A, C, Qw, Rv, *, G=None) -> KalmanBucyResult:
    """Steady-state Kalman-Bucy filter.

    Parameters
    ----------
    A : (n, n); C : (p, n)
    Qw : (nw, nw) PSD process-noise intensity (scalar / diagonal accepted)
    Rv : (p, p) PD measurement-noise intensity
    G : (n, nw) noise input matrix, identity when None

    Returns
    -------
    KalmanBucyResult

    Raises
    ------
    DesignError
        Bad shapes / covariances, ``(A, C)`` not detectable (names the eigenvalue), no
        stabilizing solution, or unstable filter poles.
    """
    A, C, GQG, Rv = _validated(A, C, Qw, Rv, G)
    _require_detectable(A, C, discrete=False)
    try:
        P = sla.solve_continuous_are(A.T, C.T, GQG, Rv)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise DesignError(
            f"filter CARE: expected a stabilizing solution, got none ({exc}); check that no "
            "mode on the imaginary axis is unexcited by the process noise G Qw G^T") from exc
    P = 0.5 * (P + P.T)
    L = np.linalg.solve(Rv, C @ P).T
    res = A @ P + P @ A.T - L @ Rv @ L.T + GQG
    scale = max(1.0, 2 * float(np.linalg.norm(A @ P)) + float(np.linalg.norm(L @ Rv @ L.T))
                + float(np.linalg.norm(GQG)))
    poles, _ = closed_loop_check(A - L @ C, what="Kalman-Bucy filter A - L C")
    return KalmanBucyResult(L=L, P=P, filter_poles=poles, residual=float(np.linalg.norm(res)) / scale,
                            process_noise=GQG, measurement_noise=Rv)


def kalman_bucy_covariance(A, C, GQGt, Rv, P0, t_s, *, rtol: float = 1e-10,
                           atol: float = 1e-12) -> np.ndarray:
    """Time-varying error covariance of the Kalman-Bucy filter.

    Integrates ``P' = A P + P A^T - P C^T Rv^-1 C P + G Qw G^T`` from ``P(t_s[0]) = P0``
    with :func:`scipy.integrate.solve_ivp` (DOP853).

    Parameters
    ----------
    A : (n, n); C : (p, n); GQGt : (n, n) PSD; Rv : (p, p) PD; P0 : (n, n) PSD
    t_s : (k,) increasing times; ``P0`` is the covariance at ``t_s[0]``

    Returns
    -------
    P : (k, n, n)
    """
    A = chk.square("A", A)
    n = A.shape[0]
    C = chk.as_matrix("C", C, cols=n, rows=1 if np.ndim(C) == 1 else None)
    Q = chk.psd("GQGt", chk.weight("GQGt", GQGt, n))
    Rv = chk.pd("Rv", chk.weight("Rv", Rv, C.shape[0]))
    P0 = chk.psd("P0", chk.weight("P0", P0, n))
    t = np.asarray(t_s, dtype=float).ravel()
    if t.size == 0 or np.any(np.diff(t) <= 0):
        raise DesignError(f"t_s: expected strictly increasing times, got {describe(t_s)}")
    CRC = C.T @ np.linalg.solve(Rv, C)

    def rhs(_t, p):
        P = p.reshape(n, n)
        dP = A @ P + P @ A.T - P @ CRC @ P + Q
        return (0.5 * (dP + dP.T)).ravel()

    if t.size == 1:
        return P0[None].copy()
    sol = solve_ivp(rhs, (t[0], t[-1]), P0.ravel(), t_eval=t, method="DOP853", rtol=rtol, atol=atol)
    if not sol.success:
        raise DesignError(f"Kalman-Bucy covariance: integration failed: {sol.message}")
    return sol.y.T.reshape(t.size, n, n)


def discrete_kalman(A, B, C, Qw, Rv, dt_s: float, *, D=None, G=None,
                    measurement_noise: str = "continuous") -> DiscreteKalmanResult:
    """Steady-state discrete Kalman filter of the ZOH-sampled system.

    Parameters
    ----------
    A : (n, n); B : (n, m); C : (p, n); D : (p, m) or None (zeros)
    Qw : (nw, nw) PSD continuous process-noise intensity; G : (n, nw) or None (identity)
    Rv : (p, p) PD measurement noise: continuous intensity (``Rd = Rv / dt``) when
        ``measurement_noise="continuous"``, the per-sample covariance when ``"discrete"``
    dt_s : float > 0

    Returns
    -------
    DiscreteKalmanResult
        ``Qd`` exact by Van Loan; ``P_prior`` solves
        ``P = Ad P Ad^T - Ad P C^T (C P C^T + Rd)^-1 C P Ad^T + Qd``.
    """
    A, B = chk.system(A, B)
    A, C, GQG, Rv = _validated(A, C, Qw, Rv, G)
    n, m = B.shape
    p = C.shape[0]
    D = np.zeros((p, m)) if D is None else chk.as_matrix("D", D, rows=p, cols=m)
    if not (np.isfinite(dt_s) and dt_s > 0):
        raise DesignError(f"dt_s: expected a positive sample time, got {dt_s!r}")
    if measurement_noise not in ("continuous", "discrete"):
        raise DesignError(
            f"measurement_noise: expected 'continuous' or 'discrete', got {measurement_noise!r}")
    Rd = Rv / dt_s if measurement_noise == "continuous" else Rv
    Ad, Bd = (np.array(M) for M in zoh_matrices(A, B, dt_s))
    Qd = discretize_noise_van_loan(A, np.eye(n), GQG, dt_s)
    _require_detectable(Ad, C, discrete=True)
    try:
        P = sla.solve_discrete_are(Ad.T, C.T, Qd, Rd)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise DesignError(f"filter DARE: expected a stabilizing solution, got none ({exc})") from exc
    P = 0.5 * (P + P.T)
    Sy = C @ P @ C.T + Rd
    K = np.linalg.solve(Sy, C @ P).T
    Ppost = P - K @ Sy @ K.T
    res = Ad @ Ppost @ Ad.T + Qd - P
    scale = max(1.0, float(np.linalg.norm(P)) + float(np.linalg.norm(Qd))
                + float(np.linalg.norm(Ad @ Ppost @ Ad.T)))
    poles, _ = closed_loop_check((np.eye(n) - K @ C) @ Ad, discrete=True,
                                 what="discrete Kalman filter (I - K C) Ad")
    return DiscreteKalmanResult(Ad=Ad, Bd=Bd, C=C, D=D, Qd=Qd, Rd=Rd, P_prior=P,
                                P_posterior=0.5 * (Ppost + Ppost.T), K=K, filter_poles=poles,
                                residual=float(np.linalg.norm(res)) / scale, dt_s=float(dt_s))


def filterpy_filter(result: DiscreteKalmanResult, *, x0=None, P0=None):
    """A :class:`filterpy.kalman.KalmanFilter` for the sampled system.

    ``F = Ad``, ``B = Bd``, ``H = C``, ``Q = Qd``, ``R = Rd``; the state starts at
    ``x0`` (zeros) with covariance ``P0`` (the steady-state a-priori covariance when
    None). filterpy's ``predict(u)`` / ``update(z)`` then run the time-varying filter;
    subtract ``D u`` from ``z`` yourself when ``D != 0``.
    """
    from filterpy.kalman import KalmanFilter

    n, m = result.Bd.shape
    p = result.C.shape[0]
    kf = KalmanFilter(dim_x=n, dim_z=p, dim_u=m)
    kf.F = result.Ad.copy()
    kf.B = result.Bd.copy()
    kf.H = result.C.copy()
    kf.Q = result.Qd.copy()
    kf.R = result.Rd.copy()
    kf.x = np.zeros((n, 1)) if x0 is None else np.asarray(x0, dtype=float).reshape(n, 1).copy()
    kf.P = result.P_prior.copy() if P0 is None else np.asarray(P0, dtype=float).reshape(n, n).copy()
    return kf
