"""Pole allocation: state feedback ``eig(A - B K)`` and, by duality, observer gains.

Two algorithms behind one entry point, :func:`place`:

* multi-input: :func:`scipy.signal.place_poles` (Kautz-Nichols-Van Dooren / Tits-Yang),
  which can place a pole at most ``rank(B)`` times;
* single-input: Ackermann's formula (:func:`acker`), where the gain is unique and a
  pole may be repeated any number of times.

Requested and achieved poles are matched one-to-one (Hungarian assignment) and the
maximum error is reported.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
import scipy.signal as ss
from scipy.optimize import linear_sum_assignment

from ..errors import DesignError
from . import _checks as chk
from .results import PolePlacementResult

__all__ = ["place", "acker", "match_poles", "AckermannResult"]


@dataclass(frozen=True, eq=False)
class AckermannResult(PolePlacementResult):
    """:class:`PolePlacementResult` of Ackermann's formula, with its own diagnostics.

    A pole of multiplicity ``k`` is an ill-conditioned eigenvalue (a perturbation
    ``eps`` of ``A - B K`` moves it by ``~eps^(1/k)``), so the design is judged by the
    characteristic polynomial instead, whose coefficients are well conditioned.

    Attributes
    ----------
    requested_polynomial, achieved_polynomial : (n + 1,) float, monic, highest power first
    polynomial_residual : float
        ``max_k |a_k - c_k| rho^-k / max_k |c_k| rho^-k`` with ``rho = max(1, max |p|)``
        (coefficients compared in the scaled variable ``s / rho``)
    controllability : float
        ``min(|beta|, |h_{k+1,k}|) / max(1, ||A||_2)`` of the controller-Hessenberg form
        (``U^T A U = H``, ``U^T b = beta e_1``); 0 means uncontrollable
    """
    requested_polynomial: np.ndarray
    achieved_polynomial: np.ndarray
    polynomial_residual: float
    controllability: float


def match_poles(achieved, requested) -> tuple[np.ndarray, float]:
    """Reorder ``achieved`` to best match ``requested``; return it and the max error.

    Parameters
    ----------
    achieved, requested : (n,) complex

    Returns
    -------
    matched : (n,) complex, ``matched[i]`` paired with ``requested[i]``
    max_error : float, ``max |matched - requested|``
    """
    a = np.asarray(achieved, dtype=complex).ravel()
    r = np.asarray(requested, dtype=complex).ravel()
    cost = np.abs(a[None, :] - r[:, None])
    rows, cols = linear_sum_assignment(cost)
    matched = np.empty_like(r)
    matched[rows] = a[cols]
    return matched, float(np.max(np.abs(matched - r))) if r.size else 0.0


def _validate_poles(poles, n: int, max_multiplicity: int | None) -> np.ndarray:
    """Conjugate-closed ``(n,)`` poles; multiplicity limited to ``max_multiplicity`` (None: any)."""
    p = np.asarray(poles, dtype=complex).ravel()
    if p.size != n:
        raise DesignError(f"poles: expected {n} requested poles (one per state), got {p.size}")
    if not np.all(np.isfinite(p)):
        raise DesignError("poles: expected finite values, got non-finite entries")
    scale = max(1.0, float(np.max(np.abs(p))))
    tol = 1e-12 * scale
    for lam in p[p.imag > tol]:
        n_conj = int(np.sum(np.abs(p - np.conj(lam)) <= tol))
        n_self = int(np.sum(np.abs(p - lam) <= tol))
        if n_conj != n_self:
            raise DesignError(
                f"poles: expected complex poles in conjugate pairs, got {lam:.6g} "
                f"{n_self} time(s) but its conjugate {np.conj(lam):.6g} {n_conj} time(s)")
    if max_multiplicity is not None:
        for lam in p:
            mult = int(np.sum(np.abs(p - lam) <= tol))
            if mult > max_multiplicity:
                raise DesignError(
                    f"poles: pole {lam:.6g} is repeated {mult} times, but with {max_multiplicity} "
                    f"independent inputs a repeated pole can be placed at most rank(B) = "
                    f"{max_multiplicity} times; expected multiplicity <= {max_multiplicity} "
                    "(a single-input B accepts any multiplicity)")
    # exact conjugate symmetry for the numerics
    return np.where(np.abs(p.imag) <= tol, p.real + 0j, p)


def _uncontrollable_hint(A: np.ndarray, B: np.ndarray) -> str:
    bad = chk.uncontrollable_modes(A, B, discrete=False)
    return f"; uncontrollable eigenvalues (PBH): {chk.format_eigs(bad)}" if bad else ""


def _scaled_polynomial_error(achieved: np.ndarray, requested: np.ndarray, rho: float) -> float:
    w = rho ** -np.arange(requested.size, dtype=float)
    ref = float(np.max(np.abs(requested * w)))
    return float(np.max(np.abs((achieved - requested) * w))) / ref


def _controller_hessenberg(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Orthogonal ``U`` with ``U^T A U = H`` upper Hessenberg and ``U^T b = beta e_1``.

    A Householder reflector maps ``b`` onto ``e_1``; the Hessenberg reduction that follows
    leaves ``e_1`` fixed (its first column is ``e_1``).
    """
    n = A.shape[0]
    beta = float(np.linalg.norm(b))
    if beta == 0.0:
        return np.array(A), np.eye(n), 0.0
    v = b.copy()
    v[0] += np.copysign(beta, b[0])
    P = np.eye(n) - 2.0 * np.outer(v, v) / float(v @ v)
    H, Q = sla.hessenberg(P @ A @ P, calc_q=True)
    U = P @ Q
    return H, U, float((U.T @ b)[0])


def acker(A, B, poles, *, max_rel_error: float = 1e-6) -> AckermannResult:
    """Single-input state feedback ``u = -K x`` by Ackermann's formula.

    ``K = e_n^T C^-1 phi(A)`` with ``C = [b, A b, ..., A^(n-1) b]`` and
    ``phi(s) = prod (s - p_i)`` the requested characteristic polynomial. It is evaluated
    in the controller-Hessenberg coordinates ``H = U^T A U``, ``U^T b = beta e_1``, where
    the controllability matrix is upper triangular with last diagonal entry
    ``beta h_21 h_32 ... h_n,n-1``, so that ``K = e_n^T phi(H) U^T / (beta prod h_k+1,k)``:
    no Krylov matrix is formed or inverted.

    Parameters
    ----------
    A : (n, n); B : (n,) or (n, 1)
    poles : (n,) complex, conjugate-closed, any multiplicity
    max_rel_error : float
        The design fails if the characteristic polynomial of ``A - B K`` differs from the
        requested one by more than this (:attr:`AckermannResult.polynomial_residual`).

    Returns
    -------
    AckermannResult
        ``method="acker"``; ``max_pole_error`` / ``relative_error`` are the (possibly
        ``eps^(1/k)``-sized, for a k-fold pole) eigenvalue errors, reported not judged.

    Raises
    ------
    DesignError
        ``B`` not a single column, poles not conjugate-closed, ``(A, b)`` uncontrollable,
        or a characteristic-polynomial residual above ``max_rel_error``.
    """
    A, B = chk.system(A, B)
    n, m = B.shape
    if m != 1:
        raise DesignError(f"B: expected a single input column for Ackermann's formula, got {m} columns")
    p = _validate_poles(poles, n, None)
    b = B[:, 0]
    H, U, beta = _controller_hessenberg(A, b)
    sub = np.concatenate([[beta], np.diag(H, -1)])
    controllability = float(np.min(np.abs(sub))) / max(1.0, float(np.linalg.norm(A, 2)))
    if controllability <= 1e-12:
        raise DesignError("(A, B): expected a controllable pair for Ackermann's formula, got a "
                          f"controllability measure {controllability:.3g}{_uncontrollable_hint(A, B)}")
    coeffs = np.real(np.poly(p))
    # Horner on the row e_n^T: e_n^T phi(H) = (((e_n^T) H + c_1 e_n^T) H + ...) + c_n e_n^T
    e_n = np.zeros(n)
    e_n[-1] = 1.0
    row = e_n.copy()
    for c in coeffs[1:]:
        row = row @ H + c * e_n
    K = (row / float(np.prod(sub)) @ U.T).reshape(1, n)
    Acl = A - B @ K
    achieved = np.linalg.eigvals(Acl)
    matched, err = match_poles(achieved, p)
    rho = max(1.0, float(np.max(np.abs(p))))
    achieved_poly = np.real(np.poly(Acl))
    residual = _scaled_polynomial_error(achieved_poly, coeffs, rho)
    if residual > max_rel_error:
        raise DesignError(
            f"Ackermann: expected the closed-loop characteristic polynomial within relative "
            f"{max_rel_error:g} of the requested one, got {residual:.3g} (controllability "
            f"measure {controllability:.3g}){_uncontrollable_hint(A, B)}")
    return AckermannResult(K=K, requested_poles=p, achieved_poles=matched, max_pole_error=err,
                           relative_error=err / rho, method="acker", requested_polynomial=coeffs,
                           achieved_polynomial=achieved_poly, polynomial_residual=residual,
                           controllability=controllability)


def place(A, B, poles, *, method: str = "auto", max_rel_error: float = 1e-6) -> PolePlacementResult:
    """State feedback ``u = -K x`` with ``eig(A - B K) = poles``.

    Parameters
    ----------
    A : (n, n); B : (n, m)
    poles : (n,) complex, conjugate-closed; with ``m > 1`` a pole may repeat at most
        ``rank(B)`` times, with ``m = 1`` any number of times
    method : {"auto", "acker", "YT", "KNV0"}
        ``"auto"``: Ackermann (:func:`acker`) when ``B`` has one column, else ``"YT"``.
        ``"YT"`` / ``"KNV0"`` are passed to :func:`scipy.signal.place_poles`.
    max_rel_error : float
        The design fails if ``max |achieved - requested| / max(1, max |requested|)``
        exceeds this (ill-conditioned allocation); for Ackermann the same bound applies
        to the characteristic polynomial (see :func:`acker`).

    Returns
    -------
    PolePlacementResult
        An :class:`AckermannResult` when Ackermann's formula was used.

    Raises
    ------
    DesignError
        Bad shapes, poles not conjugate-closed, a pole repeated more than ``rank(B)``
        times (multi-input), uncontrollable eigenvalues that would have to move, or
        achieved poles too far from the requested ones.
    """
    A, B = chk.system(A, B)
    n, m = B.shape
    if method not in ("auto", "acker", "YT", "KNV0"):
        raise DesignError(f"method: expected 'auto', 'acker', 'YT' or 'KNV0', got {method!r}")
    if method == "acker" or (method == "auto" and m == 1):
        return acker(A, B, poles, max_rel_error=max_rel_error)
    method = "YT" if method == "auto" else method
    rank_b = int(np.linalg.matrix_rank(B))
    p = _validate_poles(poles, n, rank_b)
    try:
        fsf = ss.place_poles(A, B, p, method=method)
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise DesignError(f"pole placement: scipy.signal.place_poles failed: {exc}"
                          f"{_uncontrollable_hint(A, B)}") from exc
    K = np.asarray(fsf.gain_matrix, dtype=float)
    achieved = np.linalg.eigvals(A - B @ K)
    matched, err = match_poles(achieved, p)
    rel = err / max(1.0, float(np.max(np.abs(p))))
    if rel > max_rel_error:
        raise DesignError(
            f"pole placement: expected achieved poles within relative {max_rel_error:g} of the "
            f"requested ones, got relative error {rel:.3g}{_uncontrollable_hint(A, B)}")
    return PolePlacementResult(K=K, requested_poles=p, achieved_poles=matched,
                               max_pole_error=err, relative_error=rel, method=method)
