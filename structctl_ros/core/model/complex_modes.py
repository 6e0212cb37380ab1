"""Complex modes of structures with general viscous damping (Meirovitch 1990, sec. 8.10).

With non-proportional damping ``Phi^T C Phi`` is not diagonal and the natural modes do
not decouple ``M q'' + C q' + K q = 0``. The first-order form ``x = [q; q']``,

    x' = A x,   A = [[0, I], [-M^-1 K, -M^-1 C]]   (2n x 2n, not symmetric),

has right eigenvectors ``A u_j = lambda_j u_j`` and left eigenvectors
``v_j^H A = lambda_j v_j^H``, which are bi-orthogonal and normalized here so that
``V^H U = I`` and ``V^H A U = Lambda``. The complex modal coordinates
``zeta = V^H x`` obey ``zeta_j' = lambda_j zeta_j + v_j^H B u``: the modes decouple.
Underdamped modes come in conjugate pairs ``lambda = -zeta w +- j w sqrt(1 - zeta^2)``;
overdamped ones are real.

The symmetric form ``A_s x' + B_s x = 0`` with ``A_s = [[C, M], [M, 0]]`` and
``B_s = [[K, 0], [0, -M]]`` (both symmetric, :func:`symmetric_first_order_form`) has the
same right eigenvectors, orthogonal with respect to ``A_s`` in the transpose sense:
``u_i^T A_s u_j = 0`` for ``lambda_i != lambda_j``.

:func:`real_modal_form` turns each conjugate pair into a real 2 x 2 block
``[[sigma, omega], [-omega, sigma]]`` (a real similarity transform), the form used by the
modal-space controllers of :mod:`structctl_ros.core.control.complex_modal_control`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from ..errors import ModelError
from .structure import StructuralModel

__all__ = ["ComplexModes", "RealModalForm", "complex_modes", "state_matrix",
           "symmetric_first_order_form", "modal_quadratic_forms", "real_modal_form"]

#: eigenvalues with |Im| <= this * max(1, max |lambda|) are real (overdamped or rigid)
_REAL_RTOL = 1e-10
#: cond(U) above which A is treated as defective (no complete set of eigenvectors)
_MAX_COND = 1e12


def state_matrix(model: StructuralModel) -> np.ndarray:
    """``A = [[0, I], [-M^-1 K, -M^-1 C]]`` (2n, 2n) dense; ``M`` factorized, not inverted."""
    M, C, K = model.dense()
    n = model.n_dof
    factor = sla.cho_factor(M)
    A = np.zeros((2 * n, 2 * n))
    A[:n, n:] = np.eye(n)
    A[n:, :n] = -sla.cho_solve(factor, K)
    A[n:, n:] = -sla.cho_solve(factor, C)
    return A


def symmetric_first_order_form(model: StructuralModel) -> tuple[np.ndarray, np.ndarray]:
    """``(A_s, B_s)`` (2n, 2n) symmetric with ``A_s x' + B_s x = 0`` for ``x = [q; q']``.

    ``A_s = [[C, M], [M, 0]]``, ``B_s = [[K, 0], [0, -M]]``: the first block row is the
    equation of motion, the second the identity ``M q' - M q' = 0``.
    """
    M, C, K = model.dense()
    Z = np.zeros_like(M)
    return np.block([[C, M], [M, Z]]), np.block([[K, Z], [Z, -M]])


@dataclass(frozen=True, eq=False)
class ComplexModes:
    """Eigen-solution of ``x' = A x`` with ``V^H U = I``.

    Ordering: by ``|lambda|`` ascending; a conjugate pair is adjacent, ``Im > 0`` first,
    with ``lambda``, ``u``, ``v`` of the second exactly the conjugates of the first.
    Each right eigenvector is scaled so that the largest-magnitude component of its
    displacement part ``u[:n]`` equals 1 (real eigenvectors stay real).

    Attributes
    ----------
    eigenvalues : (2n,) complex, rad/s
    right : (2n, 2n) complex ``U``; left : (2n, 2n) complex ``V``
    A : (2n, 2n) state matrix
    natural_frequencies_rad_s : (2n,) ``|lambda|``
    damping_ratios : (2n,) ``-Re(lambda) / |lambda|`` (nan at ``lambda = 0``)
    biorthogonality_residual : float, ``max |V^H U - I|``
    diagonalization_residual : float, ``max |V^H A U - Lambda| / max(1, max |lambda|)``
    condition : float, ``cond(U)``
    n_dof : int
    """
    eigenvalues: np.ndarray
    right: np.ndarray
    left: np.ndarray
    A: np.ndarray
    natural_frequencies_rad_s: np.ndarray
    damping_ratios: np.ndarray
    biorthogonality_residual: float
    diagonalization_residual: float
    condition: float
    n_dof: int

    @property
    def shapes(self) -> np.ndarray:
        """(n, 2n) complex displacement parts of the right eigenvectors."""
        return self.right[: self.n_dof]

    def modal_coordinates(self, x) -> np.ndarray:
        """``zeta = V^H x``: (2n,) or (2n, k) complex from a state (2n,) or (2n, k)."""
        return self.left.conj().T @ np.asarray(x)

    def state(self, zeta) -> np.ndarray:
        """``x = Re(U zeta)`` (real for conjugate-symmetric ``zeta``)."""
        return np.real(self.right @ np.asarray(zeta))


def _order(lam: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the representatives (``Im >= 0``) sorted by ``|lambda|`` and a mask of pairs."""
    upper = np.flatnonzero(lam.imag > tol)
    real = np.flatnonzero(np.abs(lam.imag) <= tol)
    lower = int(np.sum(lam.imag < -tol))
    if lower != upper.size:
        raise ModelError(f"state matrix: expected complex eigenvalues in conjugate pairs, got "
                         f"{upper.size} with Im > 0 and {lower} with Im < 0")
    reps = np.concatenate([upper, real])
    pair = np.concatenate([np.ones(upper.size, bool), np.zeros(real.size, bool)])
    order = np.lexsort((lam[reps].real, np.abs(lam[reps])))
    return reps[order], pair[order]


def complex_modes(model_or_A) -> ComplexModes:
    """Right and left eigenvectors of the first-order form, bi-orthonormalized.

    Parameters
    ----------
    model_or_A : StructuralModel (uses :func:`state_matrix`) or a real (2n, 2n) matrix

    Returns
    -------
    ComplexModes

    Raises
    ------
    ModelError
        ``A`` defective (e.g. an undamped rigid-body mode: a Jordan block at 0), i.e.
        ``cond(U) > 1e12``, or not square with an even size.
    """
    if isinstance(model_or_A, StructuralModel):
        A = state_matrix(model_or_A)
    else:
        A = np.array(model_or_A, dtype=float)
        if A.ndim != 2 or A.shape[0] != A.shape[1] or A.shape[0] % 2 or not np.all(np.isfinite(A)):
            raise ModelError(f"A: expected a finite real (2n, 2n) state matrix, got shape {A.shape}")
    ns = A.shape[0]
    n = ns // 2
    lam, VL, VR = sla.eig(A, left=True, right=True)
    scale = max(1.0, float(np.max(np.abs(lam))))
    reps, pair = _order(lam, _REAL_RTOL * scale)
    cols_u, cols_v, vals = [], [], []
    for i, is_pair in zip(reps, pair):
        u = VR[:, i]
        u = u / u[:n][np.argmax(np.abs(u[:n]))] if np.any(u[:n]) else u / u[np.argmax(np.abs(u))]
        v = VL[:, i]
        if not is_pair:
            u, v, li = u.real + 0j, v.real + 0j, complex(lam[i].real)
        else:
            li = complex(lam[i])
        v = v / np.conj(np.vdot(v, u))                    # v^H u = 1
        cols_u.append(u), cols_v.append(v), vals.append(li)
        if is_pair:
            cols_u.append(u.conj()), cols_v.append(v.conj()), vals.append(np.conj(li))
    U, V, lam = np.column_stack(cols_u), np.column_stack(cols_v), np.array(vals)
    cond = float(np.linalg.cond(U))
    if not np.isfinite(cond) or cond > _MAX_COND:
        raise ModelError(f"state matrix: expected a complete set of eigenvectors, got cond(U) = "
                         f"{cond:.3g} (> {_MAX_COND:g}): A is defective, e.g. an undamped "
                         "rigid-body mode (double eigenvalue 0)")
    gram = V.conj().T @ U
    if float(np.max(np.abs(gram - np.eye(ns)))) > 1e-8:
        # repeated eigenvalues: the eigen-solver's left vectors need not be bi-orthogonal
        V = np.linalg.inv(U).conj().T
        gram = V.conj().T @ U
    wn = np.abs(lam)
    with np.errstate(invalid="ignore", divide="ignore"):
        zeta = np.where(wn > 0, -lam.real / np.where(wn > 0, wn, 1.0), np.nan)
    diag_res = float(np.max(np.abs(V.conj().T @ A @ U - np.diag(lam)))) / scale
    for arr in (U, V, lam, wn, zeta, A):
        arr.setflags(write=False)
    return ComplexModes(eigenvalues=lam, right=U, left=V, A=A, natural_frequencies_rad_s=wn,
                        damping_ratios=zeta,
                        biorthogonality_residual=float(np.max(np.abs(gram - np.eye(ns)))),
                        diagonalization_residual=diag_res, condition=cond, n_dof=n)


def modal_quadratic_forms(model: StructuralModel, modes: ComplexModes):
    """``(m, c, k)`` (2n,) real: ``psi^H M psi``, ``psi^H C psi``, ``psi^H K psi``, ``psi = u[:n]``.

    Premultiplying ``(lambda^2 M + lambda C + K) psi = 0`` by ``psi^H`` gives the real
    quadratic ``m lambda^2 + c lambda + k = 0``; an underdamped mode therefore has
    ``|lambda| = sqrt(k / m)`` and damping ratio ``c / (2 sqrt(k m))``.
    """
    M, C, K = model.dense()
    psi = modes.shapes
    return tuple(np.real(np.einsum("ij,ik,kj->j", psi.conj(), X, psi)) for X in (M, C, K))


@dataclass(frozen=True, eq=False)
class RealModalForm:
    """Real block-diagonal modal form ``z = T_inv x``, ``z' = Lambda z + T_inv B u``.

    A pair ``lambda = sigma +- j omega`` with right eigenvector ``u = a + j b`` gives the
    columns ``[a, b]`` of ``T`` and the block ``[[sigma, omega], [-omega, sigma]]``; its
    coordinates are ``[2 Re zeta, -2 Im zeta]`` (rows ``2 Re v^H`` and ``-2 Im v^H`` of
    ``T_inv``). A real eigenvalue gives a 1 x 1 block.

    Attributes
    ----------
    T : (2n, 2n) real; T_inv : (2n, 2n) real, ``T_inv T = I``
    Lambda : (2n, 2n) real block diagonal, ``T_inv A T``
    blocks : tuple of (1,) or (2,) int arrays, the ``z`` indices of each block
    block_eigenvalues : (nb,) complex, the ``Im >= 0`` eigenvalue of each block
    """
    T: np.ndarray
    T_inv: np.ndarray
    Lambda: np.ndarray
    blocks: tuple
    block_eigenvalues: np.ndarray


def real_modal_form(modes: ComplexModes) -> RealModalForm:
    """The real block-diagonal form of :class:`ComplexModes` (see :class:`RealModalForm`)."""
    lam, U, Vh = modes.eigenvalues, modes.right, modes.left.conj().T
    ns = lam.size
    T, T_inv, Lam = np.zeros((ns, ns)), np.zeros((ns, ns)), np.zeros((ns, ns))
    blocks, reps = [], []
    i = 0
    while i < ns:
        if lam[i].imag != 0.0:
            T[:, i], T[:, i + 1] = U[:, i].real, U[:, i].imag
            T_inv[i], T_inv[i + 1] = 2.0 * Vh[i].real, -2.0 * Vh[i].imag
            s, w = lam[i].real, lam[i].imag
            Lam[i:i + 2, i:i + 2] = [[s, w], [-w, s]]
            blocks.append(np.array([i, i + 1]))
            step = 2
        else:
            T[:, i], T_inv[i], Lam[i, i] = U[:, i].real, Vh[i].real, lam[i].real
            blocks.append(np.array([i]))
            step = 1
        reps.append(lam[i])
        i += step
    for arr in (T, T_inv, Lam):
        arr.setflags(write=False)
    return RealModalForm(T=T, T_inv=T_inv, Lambda=Lam, blocks=tuple(blocks),
                         block_eigenvalues=np.array(reps))
