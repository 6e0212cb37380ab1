"""Modal control: IMSC closed form, modal forces -> actuator forces, modal filters.

Independent modal-space control (Meirovitch, ch. 6-7) designs each controlled mode
``eta_i'' + omega_i^2 eta_i = f_i`` separately. With the energy-scaled modal state
``z_i = [omega_i eta_i, eta_i']``, ``Q = I`` (twice the modal energy) and ``R = r_i``,
the 2x2 CARE has the closed-form solution (derived in :func:`imsc_gains`) and the
optimal modal force is

    f_i = -g_i eta_i - h_i eta_i'
    g_i = -omega_i^2 + omega_i sqrt(omega_i^2 + 1/r_i)
    h_i = sqrt(-2 omega_i^2 + 2 omega_i sqrt(omega_i^2 + 1/r_i) + 1/r_i)

i.e. the gain on the scaled state is ``[g_i / omega_i, h_i]``. The closed-loop mode
has ``omega_c^2 = omega_i sqrt(omega_i^2 + 1/r_i)`` and damping ``2 zeta_c omega_c = h_i``.

Coupled modal control is LQR on the reduced modal model: :func:`..lqr.modal_lqr`.
"""
from __future__ import annotations

import numpy as np

from ..errors import DesignError
from . import _checks as chk
from .lqr import modal_state_matrices
from .results import ImscResult

__all__ = ["imsc_gains", "imsc", "modal_forces_to_actuators", "modal_filter_matrix",
           "modal_to_physical_gain", "modal_state_from_physical"]


def imsc_gains(omega_rad_s, r) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form IMSC gains of undamped modes.

    Derivation: with ``z = [omega eta, eta']``, ``A = [[0, omega], [-omega, 0]]``,
    ``b = [0, 1]^T`` and ``S = [[s1, s2], [s2, s3]]``, the CARE
    ``A^T S + S A - S b b^T S / r + I = 0`` gives
    (1,1) ``s2^2 + 2 omega r s2 - r = 0``, (2,2) ``s3^2 = r (1 + 2 omega s2)``,
    (1,2) ``s1 = s3 (1 + s2 / (omega r))``. The force ``f = -(1/r) [s2, s3] z
    = -(omega s2 / r) eta - (s3 / r) eta'``, hence ``g = omega s2 / r`` and ``h = s3 / r``.

    Parameters
    ----------
    omega_rad_s : (r,) positive natural frequencies
    r : scalar or (r,) positive control weights

    Returns
    -------
    g, h : (r,) gains on ``eta`` and ``eta'``
    """
    w = np.atleast_1d(np.asarray(omega_rad_s, dtype=float))
    rr = np.broadcast_to(np.asarray(r, dtype=float), w.shape)
    if not np.all(np.isfinite(w)) or np.any(w <= 0):
        raise DesignError(f"omega_rad_s: expected positive finite frequencies, got {w.tolist()}")
    if not np.all(np.isfinite(rr)) or np.any(rr <= 0):
        raise DesignError(f"r: expected positive finite control weights, got {np.asarray(r).tolist()}")
    root = np.sqrt(w * w + 1.0 / rr)
    g = -w * w + w * root
    h = np.sqrt(-2.0 * w * w + 2.0 * w * root + 1.0 / rr)
    return g, h


def modal_forces_to_actuators(modal_inputs, modal_gain) -> tuple[np.ndarray, float, bool]:
    """Actuator gain ``K`` realizing modal forces ``f = -modal_gain z`` through ``Bm``.

    ``f = Bm u`` with ``Bm = Phi_c^T B`` (r, m). Exact (``K = Bm^-1 G``) when
    ``m = r``; for ``m > r`` the minimum-norm exact solution; for ``m < r`` least
    squares, with the relative residual ``||Bm K - G||_F / ||G||_F``.

    Parameters
    ----------
    modal_inputs : (r, m); modal_gain : (r, k)

    Returns
    -------
    K : (m, k); residual : float; exact : bool (m == r)
    """
    Bm = chk.as_matrix("modal_inputs", modal_inputs, cols=1 if np.ndim(modal_inputs) == 1 else None)
    Gm = chk.as_matrix("modal_gain", modal_gain, rows=Bm.shape[0])
    r, m = Bm.shape
    sv = np.linalg.svd(Bm, compute_uv=False)
    if sv[-1] <= 1e-12 * max(sv[0], 1e-300) and m >= r:
        raise DesignError(
            f"modal_inputs: expected the actuators to reach every controlled mode "
            f"(rank {min(r, m)}), got rank {int(np.sum(sv > 1e-12 * sv[0]))}; an actuator sits "
            "on a node of a controlled mode")
    if m == r:
        K = np.linalg.solve(Bm, Gm)
    else:
        K = np.linalg.lstsq(Bm, Gm, rcond=None)[0]
    nrm = float(np.linalg.norm(Gm))
    residual = float(np.linalg.norm(Bm @ K - Gm)) / nrm if nrm > 0 else 0.0
    return K, residual, m == r


def imsc(frequencies_rad_s, modal_inputs, r, *, modes=None, damping_ratios=0.0) -> ImscResult:
    """Independent modal-space control of the selected modes.

    Parameters
    ----------
    frequencies_rad_s : (N,) natural frequencies of the modal basis
    modal_inputs : (N, m) ``Phi^T B``
    r : scalar or (len(modes),) control weights
    modes : sequence of int, controlled modes (default: all N)
    damping_ratios : scalar or (N,), used only for the reported closed-loop poles

    Returns
    -------
    ImscResult
        ``u = -actuator_gain [eta_c; eta_c']``.
    """
    w = np.asarray(frequencies_rad_s, dtype=float).ravel()
    nm = w.size
    Bm = chk.as_matrix("modal_inputs", modal_inputs, rows=nm,
                       cols=1 if np.ndim(modal_inputs) == 1 else None)
    modes = np.arange(nm) if modes is None else np.asarray(modes, dtype=int).ravel()
    if modes.size == 0 or np.any(modes < 0) or np.any(modes >= nm) or np.unique(modes).size != modes.size:
        raise DesignError(f"modes: expected distinct indices in 0..{nm - 1}, got {modes.tolist()}")
    g, h = imsc_gains(w[modes], r)
    modal_gain = np.hstack([np.diag(g), np.diag(h)])
    K, residual, exact = modal_forces_to_actuators(Bm[modes], modal_gain)
    z = np.broadcast_to(np.asarray(damping_ratios, dtype=float), (nm,))[modes]
    A_c, B_c = modal_state_matrices(w[modes], z, Bm[modes])
    poles = np.linalg.eigvals(A_c - B_c @ K)
    return ImscResult(modes=modes, g=g, h=h, modal_gain=modal_gain, actuator_gain=K,
                      force_residual=residual, closed_loop_poles=poles, exact=exact)


def modal_filter_matrix(mass, shapes, modes=None) -> np.ndarray:
    """Modal filter ``W = Phi_c^T M`` (r, n): ``eta_c = W q`` for mass-normalized shapes.

    Applied to a distributed displacement (velocity) estimate it extracts the modal
    displacements (velocities) exactly, whatever the other modes do.

    Parameters
    ----------
    mass : (n, n) dense or sparse; shapes : (n, N); modes : sequence of int or None (all)
    """
    phi = np.asarray(shapes, dtype=float)
    if phi.ndim != 2 or phi.shape[0] != mass.shape[0]:
        raise DesignError(f"shapes: expected ({mass.shape[0]}, N), got {phi.shape}")
    if modes is not None:
        phi = phi[:, np.asarray(modes, dtype=int)]
    return np.asarray((mass @ phi)).T


def modal_state_from_physical(mass, shapes, modes=None) -> np.ndarray:
    """``blockdiag(W, W)`` (2r, 2n): ``[eta_c; eta_c'] = T [q; q']``."""
    W = modal_filter_matrix(mass, shapes, modes)
    r, n = W.shape
    out = np.zeros((2 * r, 2 * n))
    out[:r, :n] = W
    out[r:, n:] = W
    return out


def modal_to_physical_gain(K_modal, mass, shapes, modes=None) -> np.ndarray:
    """Gain on the physical state: ``K_phys = K_modal blockdiag(W, W)`` (m, 2n)."""
    T = modal_state_from_physical(mass, shapes, modes)
    K = chk.as_matrix("K_modal", K_modal, cols=T.shape[0])
    return K @ T
