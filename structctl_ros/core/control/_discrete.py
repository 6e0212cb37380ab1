"""Exact sampling of continuous linear systems (private fallbacks).

Used only until / unless :mod:`structctl_ros.core.discretize` provides the same on
plain arrays: ZOH ``(Ad, Bd)`` and the Van Loan process-noise covariance ``Qd``.
"""
from __future__ import annotations

import numpy as np
import scipy.linalg as sla


def zoh(A: np.ndarray, B: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """``Ad = e^{A dt}``, ``Bd = int_0^dt e^{A s} ds B`` (exact for inputs held over the sample).

    Parameters
    ----------
    A : (n, n); B : (n, m); dt_s : float > 0
    """
    n, m = B.shape
    aug = np.zeros((n + m, n + m))
    aug[:n, :n] = A
    aug[:n, n:] = B
    E = sla.expm(aug * dt_s)
    return E[:n, :n].copy(), E[:n, n:].copy()


def van_loan(A: np.ndarray, GQGt: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact discrete process noise ``Qd = int_0^dt e^{A s} G Qc G^T e^{A^T s} ds`` (Van Loan 1978).

    Returns
    -------
    Ad : (n, n); Qd : (n, n) symmetric
    """
    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -A
    M[:n, n:] = GQGt
    M[n:, n:] = A.T
    E = sla.expm(M * dt_s)
    Ad = E[n:, n:].T
    Qd = Ad @ E[:n, n:]
    return Ad.copy(), 0.5 * (Qd + Qd.T)
