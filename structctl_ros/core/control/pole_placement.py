"""Pole allocation: state feedback ``eig(A - B K)`` and, by duality, observer gains.

Built on :func:`scipy.signal.place_poles` (Kautz-Nichols-Van Dooren / Tits-Yang);
requested and achieved poles are matched one-to-one (Hungarian assignment) and the
maximum error is reported.
"""
from __future__ import annotations

import numpy as np
import scipy.signal as ss
from scipy.optimize import linear_sum_assignment

from ..errors import DesignError
from . import _checks as chk
from .results import PolePlacementResult

__all__ = ["place", "match_poles"]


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


def _validate_poles(poles, n: int, rank_b: int) -> np.ndarray:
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
    for lam in p:
        mult = int(np.sum(np.abs(p - lam) <= tol))
        if mult > rank_b:
            raise DesignError(
                f"poles: pole {lam:.6g} is repeated {mult} times, but a repeated pole can be "
                f"placed at most rank(B) = {rank_b} times; expected multiplicity <= {rank_b}")
    # exact conjugate symmetry for the numerics
    p = np.where(np.abs(p.imag) <= tol, p.real + 0j, p)
    return p


def place(A, B, poles, *, method: str = "YT", max_rel_error: float = 1e-6) -> PolePlacementResult:
    """State feedback ``u = -K x`` with ``eig(A - B K) = poles``.

    Parameters
    ----------
    A : (n, n); B : (n, m)
    poles : (n,) complex, conjugate-closed; a pole may repeat at most ``rank(B)`` times
    method : {"YT", "KNV0"}, passed to :func:`scipy.signal.place_poles`
    max_rel_error : float
        The design fails if ``max |achieved - requested| / max(1, max |requested|)``
        exceeds this (ill-conditioned allocation).

    Returns
    -------
    PolePlacementResult

    Raises
    ------
    DesignError
        Bad shapes, poles not conjugate-closed, a pole repeated more than ``rank(B)``
        times, uncontrollable eigenvalues that would have to move, or achieved poles
        too far from the requested ones.
    """
    A, B = chk.system(A, B)
    n = A.shape[0]
    rank_b = int(np.linalg.matrix_rank(B))
    p = _validate_poles(poles, n, rank_b)
    try:
        fsf = ss.place_poles(A, B, p, method=method)
    except (ValueError, np.linalg.LinAlgError) as exc:
        bad = chk.uncontrollable_modes(A, B, discrete=False)
        hint = f"; uncontrollable eigenvalues (PBH): {chk.format_eigs(bad)}" if bad else ""
        raise DesignError(f"pole placement: scipy.signal.place_poles failed: {exc}{hint}") from exc
    K = np.asarray(fsf.gain_matrix, dtype=float)
    achieved = np.linalg.eigvals(A - B @ K)
    matched, err = match_poles(achieved, p)
    rel = err / max(1.0, float(np.max(np.abs(p))))
    if rel > max_rel_error:
        bad = chk.uncontrollable_modes(A, B, discrete=False)
        hint = f"; uncontrollable eigenvalues (PBH): {chk.format_eigs(bad)}" if bad else ""
        raise DesignError(
            f"pole placement: expected achieved poles within relative {max_rel_error:g} of the "
            f"requested ones, got relative error {rel:.3g}{hint}")
    return PolePlacementResult(K=K, requested_poles=p, achieved_poles=matched,
                               max_pole_error=err, relative_error=rel, method=method)
