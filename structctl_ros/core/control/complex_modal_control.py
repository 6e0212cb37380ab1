"""Modal control in the complex modal space of a generally damped structure (sec. 8.10).

The real modal form ``z = T_inv x`` of :func:`~..model.complex_modes.real_modal_form`
decouples ``x' = A x + B u`` into 2 x 2 blocks (one per conjugate pair) and 1 x 1 blocks
(real eigenvalues): ``z' = Lambda z + T_inv B u``.

* :func:`complex_modal_lqr` - LQR on selected blocks via :func:`~.lqr.reduced_lqr`
  (``W = T_inv[blocks]``, ``T = T[:, blocks]``), verified on the full model. With all
  blocks and the weight ``T^T Q T`` it is the full LQR ``(A, B, Q, R)`` in other
  coordinates: same gain ``K = K_z T_inv``, same closed-loop poles.
* :func:`complex_imsc` - independent control of complex modal pairs. For the complex
  coordinate ``zeta' = lambda zeta + f`` and ``J = int q |zeta|^2 + r |f|^2 dt`` the
  scalar complex Riccati equation ``2 Re(lambda) s - s^2 / r + q = 0`` gives
  ``f = -g zeta`` with ``g = Re(lambda) + sqrt(Re(lambda)^2 + q / r)`` and the closed-loop
  pole ``j Im(lambda) - sqrt(Re(lambda)^2 + q / r)`` (the damped frequency is kept).
  Alternatively ``g = lambda - mu`` puts the pole at a chosen ``mu``. In the real block
  coordinates ``f = -g zeta`` is the 2 x 2 gain ``[[Re g, Im g], [-Im g, Re g]]``. Each
  pair needs two independent real modal forces, so the modal forces are realized exactly
  only when the actuators span them (``m >= 2 x pairs``; a real block needs one), else in
  the least-squares sense, with the residual reported: the "where possible" of IMSC for
  non-self-adjoint systems.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import DesignError
from ..model.complex_modes import ComplexModes, RealModalForm, real_modal_form
from . import _checks as chk
from .lqr import reduced_lqr
from .modal_control import modal_forces_to_actuators
from .results import LqrResult

__all__ = ["ComplexModalLqrResult", "ComplexImscResult", "complex_modal_lqr", "complex_imsc",
           "complex_imsc_gains"]


@dataclass(frozen=True, eq=False)
class ComplexModalLqrResult:
    """LQR on real modal blocks, ``u = -K_modal z_c = -K_full x``.

    Attributes
    ----------
    blocks : (b,) int, controlled blocks of the real modal form
    K_modal : (m, nz) gain on ``z_c = W x``; K_full : (m, 2n) ``K_modal W``
    reduced : LqrResult of the block design
    T : (2n, nz) ``x ~ T z_c``; W : (nz, 2n) ``z_c = W x``
    full_closed_loop_poles : (2n,) complex, ``eig(A - B K_full)``
    """
    blocks: np.ndarray
    K_modal: np.ndarray
    K_full: np.ndarray
    reduced: LqrResult
    T: np.ndarray
    W: np.ndarray
    full_closed_loop_poles: np.ndarray


@dataclass(frozen=True, eq=False)
class ComplexImscResult:
    """Independent control of complex modal pairs, ``u = -actuator_gain z_c``.

    Attributes
    ----------
    blocks : (b,) int; block_eigenvalues : (b,) complex open-loop (``Im >= 0``)
    g : (b,) complex modal gains, ``f_j = -g_j zeta_j``
    target_poles : (b,) complex, ``lambda_j - g_j``
    modal_gain : (nz, nz) real block-diagonal gain on ``z_c``
    actuator_gain : (m, nz); K_full : (m, 2n) ``actuator_gain W``
    force_residual : float, ``||W B K - modal_gain||_F / ||modal_gain||_F``
    exact : bool, ``force_residual <= 1e-10`` (the modal forces are realized)
    full_closed_loop_poles : (2n,) complex, ``eig(A - B K_full)``; when exact, the targets
        (with conjugates) and the open-loop poles of the other blocks
    """
    blocks: np.ndarray
    block_eigenvalues: np.ndarray
    g: np.ndarray
    target_poles: np.ndarray
    modal_gain: np.ndarray
    actuator_gain: np.ndarray
    K_full: np.ndarray
    force_residual: float
    exact: bool
    full_closed_loop_poles: np.ndarray


def _selection(form: RealModalForm, blocks) -> tuple[np.ndarray, np.ndarray]:
    nb = len(form.blocks)
    b = np.arange(nb) if blocks is None else np.asarray(blocks, dtype=int).ravel()
    if b.size == 0 or np.any(b < 0) or np.any(b >= nb) or np.unique(b).size != b.size:
        raise DesignError(f"blocks: expected distinct indices in 0..{nb - 1}, got {b.tolist()}")
    return b, np.concatenate([form.blocks[i] for i in b])


def _input_matrix(modes: ComplexModes, B) -> np.ndarray:
    ns = modes.A.shape[0]
    return chk.as_matrix("B", B, rows=ns, cols=1 if np.ndim(B) == 1 else None)


def complex_modal_lqr(modes: ComplexModes, B, R, *, Q=None, Q_modal=None, blocks=None,
                      verify_tol: float = 0.0) -> ComplexModalLqrResult:
    """LQR on the selected blocks of the real complex-modal form, verified on ``(A, B)``.

    Parameters
    ----------
    modes : ComplexModes of ``A`` (2n, 2n); B : (2n, m) physical input matrix
    R : (m, m) PD control weight (scalar accepted)
    Q : (2n, 2n) PSD weight on ``x``, used as ``T_c^T Q T_c`` on ``z_c``, or
    Q_modal : (nz, nz) PSD weight on ``z_c`` (identity when both are None)
    blocks : sequence of int, controlled blocks (all when None)
    verify_tol : float, required full-model stability margin

    Returns
    -------
    ComplexModalLqrResult
    """
    if Q is not None and Q_modal is not None:
        raise DesignError("Q, Q_modal: expected at most one state weight, got both")
    B = _input_matrix(modes, B)
    form = real_modal_form(modes)
    b, idx = _selection(form, blocks)
    T, W = np.array(form.T[:, idx]), np.array(form.T_inv[idx])
    if Q is not None:
        Qx = chk.psd("Q", chk.weight("Q", Q, modes.A.shape[0]))
        Qz = T.T @ Qx @ T
    else:
        Qz = np.eye(idx.size) if Q_modal is None else Q_modal
    red, K_full, poles = reduced_lqr(modes.A, B, Qz, R, T=T, W=W, verify_tol=verify_tol)
    return ComplexModalLqrResult(blocks=b, K_modal=red.K, K_full=K_full, reduced=red, T=T, W=W,
                                 full_closed_loop_poles=poles)


def complex_imsc_gains(eigenvalues, q, r) -> np.ndarray:
    """Optimal complex modal gains ``g = Re(lambda) + sqrt(Re(lambda)^2 + q / r)`` (real).

    Parameters
    ----------
    eigenvalues : (b,) complex open-loop modal eigenvalues
    q, r : scalar or (b,) positive weights of ``int q |zeta|^2 + r |f|^2 dt``
    """
    lam = np.atleast_1d(np.asarray(eigenvalues, dtype=complex))
    qq = np.broadcast_to(np.asarray(q, dtype=float), lam.shape)
    rr = np.broadcast_to(np.asarray(r, dtype=float), lam.shape)
    if np.any(~np.isfinite(qq)) or np.any(qq <= 0) or np.any(~np.isfinite(rr)) or np.any(rr <= 0):
        raise DesignError(f"q, r: expected positive finite weights, got q={np.asarray(q).tolist()} "
                          f"r={np.asarray(r).tolist()}")
    s = lam.real
    return s + np.sqrt(s * s + qq / rr)


def complex_imsc(modes: ComplexModes, B, *, blocks, q=1.0, r=1.0, targets=None) -> ComplexImscResult:
    """Independent modal-space control of complex modal pairs (and real modes).

    Parameters
    ----------
    modes : ComplexModes; B : (2n, m) physical input matrix
    blocks : sequence of int, controlled blocks of :func:`real_modal_form`
    q, r : weights of the per-block optimal design (ignored with ``targets``)
    targets : (b,) complex closed-loop poles (``Im >= 0`` representative; real for a real
        block), or None for the optimal design

    Returns
    -------
    ComplexImscResult
    """
    B = _input_matrix(modes, B)
    form = real_modal_form(modes)
    b, idx = _selection(form, blocks)
    lam = form.block_eigenvalues[b]
    if targets is None:
        g = complex_imsc_gains(lam, q, r).astype(complex)
    else:
        mu = np.asarray(targets, dtype=complex).ravel()
        if mu.shape != lam.shape or not np.all(np.isfinite(mu)):
            raise DesignError(f"targets: expected {lam.size} finite poles (one per block), got "
                              f"{np.size(targets)}")
        sizes = np.array([form.blocks[i].size for i in b])
        if np.any((sizes == 1) & (mu.imag != 0)) or np.any((sizes == 2) & (mu.imag < 0)):
            raise DesignError("targets: expected real poles for real blocks and Im >= 0 for "
                              f"complex pairs, got {chk.format_eigs(mu)}")
        g = lam - mu
    G = np.zeros((idx.size, idx.size))
    k = 0
    for gj, i in zip(g, b):
        if form.blocks[i].size == 2:
            G[k:k + 2, k:k + 2] = [[gj.real, gj.imag], [-gj.imag, gj.real]]
            k += 2
        else:
            G[k, k] = gj.real
            k += 1
    W = np.array(form.T_inv[idx])
    K, residual, _ = modal_forces_to_actuators(W @ B, G)
    K_full = K @ W
    poles = np.linalg.eigvals(modes.A - B @ K_full)
    return ComplexImscResult(blocks=b, block_eigenvalues=lam, g=g, target_poles=lam - g,
                             modal_gain=G, actuator_gain=K, K_full=K_full, force_residual=residual,
                             exact=residual <= 1e-10, full_closed_loop_poles=poles)
