"""Luenberger (full-order) observer by pole placement on the dual pair ``(A^T, C^T)``."""
from __future__ import annotations

import numpy as np

from . import _checks as chk
from .pole_placement import place
from .results import ObserverResult

__all__ = ["luenberger"]


def luenberger(A, C, poles, *, method: str = "YT", max_rel_error: float = 1e-6) -> ObserverResult:
    """Observer gain ``L`` with ``eig(A - L C) = poles``.

    The observer is ``xhat' = A xhat + B u + L (y - C xhat - D u)``; the estimation
    error obeys ``e' = (A - L C) e``. ``L = K_dual^T`` with ``K_dual`` placing the
    poles of ``A^T - C^T K_dual``.

    Parameters
    ----------
    A : (n, n); C : (p, n); poles : (n,) complex

    Returns
    -------
    ObserverResult
    """
    A = chk.square("A", A)
    C = chk.as_matrix("C", C, cols=A.shape[0], rows=1 if np.ndim(C) == 1 else None)
    dual = place(A.T, C.T, poles, method=method, max_rel_error=max_rel_error)
    L = dual.K.T
    return ObserverResult(L=L, observer_poles=dual.achieved_poles,
                          requested_poles=dual.requested_poles, max_pole_error=dual.max_pole_error)
