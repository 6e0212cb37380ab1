"""Direct output feedback ``u = -G y`` (collocated displacement / velocity feedback).

With collocated actuators and sensors (``C_v = B^T`` on velocities, ``C_d = B^T`` on
displacements) and ``G ⪰ 0`` the closed loop ``M q'' + (C + b G_v b^T) q' +
(K + b G_d b^T) q = 0`` only adds damping and stiffness: it is stable for every PSD
gain (Meirovitch sec. 6.13).
"""
from __future__ import annotations

import numpy as np

from ..errors import DesignError
from . import _checks as chk
from .results import OutputFeedbackResult

__all__ = ["output_feedback", "collocated_feedback"]


def output_feedback(A, B, C, G, *, D=None, require_psd: bool | None = None) -> OutputFeedbackResult:
    """Closed loop of ``x' = A x + B u``, ``y = C x + D u``, ``u = -G y``.

    Parameters
    ----------
    A : (n, n); B : (n, m); C : (p, n); G : (m, p); D : (p, m) or None
    require_psd : bool, optional
        Validate ``G`` symmetric PSD; default True when ``G`` is square.

    Returns
    -------
    OutputFeedbackResult
        ``A_cl = A - B (I + G D)^-1 G C``.
    """
    A, B = chk.system(A, B)
    n, m = B.shape
    C = chk.as_matrix("C", C, cols=n, rows=1 if np.ndim(C) == 1 else None)
    p = C.shape[0]
    G = chk.as_matrix("G", G, rows=m, cols=p)
    if require_psd is None:
        require_psd = m == p
    if require_psd:
        if m != p:
            raise DesignError(f"G: expected a square (m, m) gain to be PSD, got shape {G.shape}")
        G = chk.psd("G", G)
    Geff = G
    if D is not None:
        D = chk.as_matrix("D", D, rows=p, cols=m)
        IGD = np.eye(m) + G @ D
        if np.linalg.cond(IGD) > 1e12:
            raise DesignError("(G, D): expected I + G D invertible (well-posed loop), got singular")
        Geff = np.linalg.solve(IGD, G)
    Acl = A - B @ Geff @ C
    poles = np.linalg.eigvals(Acl)
    return OutputFeedbackResult(G=G, closed_loop=Acl, closed_loop_poles=poles,
                                max_real_part=float(np.max(poles.real)))


def collocated_feedback(A, B, C_displacement, C_velocity, *, G_displacement=None,
                        G_velocity=None) -> OutputFeedbackResult:
    """``u = -G_d y_d - G_v y_v`` with both gains symmetric PSD (m, m).

    Parameters
    ----------
    A : (n, n); B : (n, m); C_displacement, C_velocity : (m, n) collocated outputs
    G_displacement, G_velocity : (m, m) PSD, zeros when None

    Returns
    -------
    OutputFeedbackResult with ``G = [G_d, G_v]`` (m, 2m) acting on ``y = [y_d; y_v]``.
    """
    A, B = chk.system(A, B)
    m = B.shape[1]
    Cd = chk.as_matrix("C_displacement", C_displacement, rows=m, cols=A.shape[0])
    Cv = chk.as_matrix("C_velocity", C_velocity, rows=m, cols=A.shape[0])
    Gd = np.zeros((m, m)) if G_displacement is None else chk.psd(
        "G_displacement", chk.weight("G_displacement", G_displacement, m))
    Gv = np.zeros((m, m)) if G_velocity is None else chk.psd(
        "G_velocity", chk.weight("G_velocity", G_velocity, m))
    return output_feedback(A, B, np.vstack([Cd, Cv]), np.hstack([Gd, Gv]), require_psd=False)
