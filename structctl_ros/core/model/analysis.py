"""Controllability and observability (Meirovitch 1990, sec. 6.x, 7.x).

* :func:`controllability_rank` / :func:`observability_rank`: the PBH (Popov-Belevitch-
  Hautus) test ``rank [lambda I - A, B] = ns`` per eigenvalue, which stays reliable for
  lightly damped models where the Kalman matrix ``[B, AB, A^2B, ...]`` is numerically
  rank deficient; the Kalman test is available with ``method="kalman"``.
* :func:`controllability_gramian` / :func:`observability_gramian`: Lyapunov solutions
  (A must be Hurwitz).
* :func:`modal_controllability` / :func:`modal_observability`: per-mode measures of a
  modal model (how strongly the actuators drive / the sensors see each mode).

Functions accept either a model (``StateSpaceModel`` or ``DiscreteStateSpace``) or the
arrays; for discrete models the PBH test uses ``Ad`` (rank criteria are identical).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ..errors import ConfigError, ModelError

__all__ = ["RankTest", "Gramian", "ModalMeasure", "controllability_rank", "observability_rank",
           "controllability_gramian", "observability_gramian", "modal_controllability",
           "modal_observability"]

#: default relative tolerance of the rank tests
DEFAULT_RTOL = 1e-8


@dataclass(frozen=True, eq=False)
class RankTest:
    """Result of a controllability / observability rank test.

    Attributes
    ----------
    kind : {"controllability", "observability"}
    method : {"pbh", "kalman"}
    rank : int
        Dimension of the controllable (observable) subspace.
    n_states : int
    full : bool
        ``rank == n_states``.
    tolerance : float
        Relative singular-value threshold used.
    eigenvalues : (ns,) complex ndarray
        Eigenvalues of A (PBH; empty for Kalman).
    margins : (ns,) ndarray
        PBH: per eigenvalue, the smallest singular value of ``W^H B~`` (W: orthonormal
        left eigenvectors of the balanced A for that eigenvalue, B~: balanced B with unit
        columns), in [0, 1]; ~0 means that eigenvalue's mode is uncontrollable (the mode
        shape vanishes at every actuator). Kalman: relative singular values of
        ``[B, AB, ...]``.
    deficient_eigenvalues : (k,) complex ndarray
        Eigenvalues whose mode failed the test.
    """

    kind: str
    method: str
    rank: int
    n_states: int
    full: bool
    tolerance: float
    eigenvalues: np.ndarray
    margins: np.ndarray
    deficient_eigenvalues: np.ndarray


@dataclass(frozen=True, eq=False)
class Gramian:
    """Controllability or observability Gramian.

    Attributes
    ----------
    kind : {"controllability", "observability"}
    matrix : (ns, ns) ndarray, symmetric PSD
        ``W_c``: ``A W + W A^T + B B^T = 0``; ``W_o``: ``A^T W + W A + C^T C = 0``.
    eigenvalues : (ns,) ndarray
        Descending.
    residual : float
        ``||Lyapunov residual||_F / ||B B^T||_F`` (resp. ``C^T C``).
    """

    kind: str
    matrix: np.ndarray
    eigenvalues: np.ndarray
    residual: float

    @property
    def condition_number(self) -> float:
        """``lambda_max / lambda_min`` (inf if singular)."""
        lo = float(self.eigenvalues[-1])
        return float(self.eigenvalues[0]) / lo if lo > 0 else float("inf")


@dataclass(frozen=True, eq=False)
class ModalMeasure:
    """Per-mode controllability or observability measure of a modal model.

    Attributes
    ----------
    kind : {"controllability", "observability"}
    values : (r,) ndarray
        Controllability: ``||(Phi^T b)_i||`` (norm over actuators of the modal input row).
        Observability: ``sqrt(||c_eta_i||^2 + w_i^2 ||c_etad_i||^2)`` -- output amplitude per
        unit modal amplitude of free vibration in mode i (C columns of eta_i, eta'_i).
    normalized : (r,) ndarray
        ``values / max(values)`` (zeros if all are zero).
    frequencies_rad_s : (r,) ndarray
    mode_names : tuple of str
    """

    kind: str
    values: np.ndarray
    normalized: np.ndarray
    frequencies_rad_s: np.ndarray
    mode_names: tuple


def _system_a(system_or_A) -> np.ndarray:
    a = getattr(system_or_A, "Ad", None)
    if a is None:
        a = getattr(system_or_A, "A", system_or_A)
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[0] != arr.shape[1]:
        raise ModelError(f"A: expected a square (ns, ns) matrix, got shape {arr.shape}")
    return arr


def _input_matrix(system_or_A, B) -> np.ndarray:
    if B is None:
        B = getattr(system_or_A, "Bd", None)
        if B is None:
            B = getattr(system_or_A, "B", None)
        if B is None:
            raise ConfigError("B", "expected an input matrix (or a model with B), got None", source="argument")
    return np.asarray(B, dtype=np.float64)


def _output_matrix(system_or_A, C) -> np.ndarray:
    if C is None:
        C = getattr(system_or_A, "C", None)
        if C is None:
            raise ConfigError("C", "expected an output matrix (or a model with C), got None", source="argument")
    return np.asarray(C, dtype=np.float64)


def _check_tol(tol) -> float:
    if not isinstance(tol, (int, float, np.floating)) or not 0 < tol < 1:
        raise ConfigError("tol", f"expected a relative tolerance in (0, 1), got {tol!r}", source="argument")
    return float(tol)


def _clusters(lam: np.ndarray, scale: float) -> list[np.ndarray]:
    """Group (numerically) repeated eigenvalues; returns index arrays."""
    free = np.ones(lam.size, dtype=bool)
    groups = []
    for i in range(lam.size):
        if not free[i]:
            continue
        same = free & (np.abs(lam - lam[i]) <= 1e-8 * max(abs(lam[i]), 1e-6 * scale))
        free &= ~same
        groups.append(np.flatnonzero(same))
    return groups


def _pbh(a: np.ndarray, b: np.ndarray, tol: float, kind: str) -> RankTest:
    """Eigenvector form of the PBH test on the balanced pair.

    A mode (eigenvalue cluster with left eigenvectors W, orthonormalized) is
    uncontrollable in the directions where ``W^H B~ = 0`` (``B~``: columns of the
    balanced B scaled to unit norm). Margin = smallest singular value of ``W^H B~``,
    in [0, 1]; deficiency = number of singular values <= tol (plus missing columns).
    """
    ns = a.shape[0]
    if b.ndim != 2 or b.shape[0] != ns:
        raise ModelError(f"{'B' if kind == 'controllability' else 'C^T'}: expected {ns} rows, got shape {b.shape}")
    a_bal, (perm_scale, perm) = scipy.linalg.matrix_balance(a, permute=False, separate=True)
    b_bal = b / perm_scale[:, None]
    norms = np.linalg.norm(b_bal, axis=0)
    b_hat = b_bal[:, norms > 0] / norms[norms > 0]
    lam, left = scipy.linalg.eig(a_bal, left=True, right=False)
    scale = max(float(np.max(np.abs(lam))) if lam.size else 0.0, np.finfo(float).tiny)
    margins = np.zeros(ns)
    deficient = np.zeros(ns, dtype=bool)
    rank = ns
    for idx in _clusters(lam, scale):
        w, _ = np.linalg.qr(left[:, idx])
        sv = np.linalg.svd(w.conj().T @ b_hat, compute_uv=False) if b_hat.shape[1] else np.zeros(0)
        sv = np.concatenate([sv, np.zeros(max(idx.size - sv.size, 0))])[: idx.size]
        margins[idx] = sv.min() if sv.size else 0.0
        lost = int(np.sum(sv <= tol))
        rank -= lost
        deficient[idx] = lost > 0
    return RankTest(kind=kind, method="pbh", rank=rank, n_states=ns, full=rank == ns, tolerance=tol,
                    eigenvalues=lam, margins=margins, deficient_eigenvalues=lam[deficient])


def _kalman(a: np.ndarray, b: np.ndarray, tol: float, kind: str) -> RankTest:
    ns = a.shape[0]
    blocks = [b]
    for _ in range(ns - 1):
        blocks.append(a @ blocks[-1])
    sv = np.linalg.svd(np.hstack(blocks), compute_uv=False)
    rel = sv / max(sv[0], np.finfo(float).tiny) if sv.size else sv
    rank = int(np.sum(rel > tol))
    return RankTest(kind=kind, method="kalman", rank=rank, n_states=ns, full=rank == ns, tolerance=tol,
                    eigenvalues=np.zeros(0, complex), margins=rel, deficient_eigenvalues=np.zeros(0, complex))


def _rank_test(a, b, tol, method, kind) -> RankTest:
    tol = _check_tol(tol)
    if method == "pbh":
        return _pbh(a, b, tol, kind)
    if method == "kalman":
        return _kalman(a, b, tol, kind)
    raise ConfigError("method", f"expected 'pbh' or 'kalman', got {method!r}", source="argument")


def controllability_rank(system_or_A, B=None, *, tol: float = DEFAULT_RTOL, method: str = "pbh") -> RankTest:
    """Rank of the controllable subspace of ``(A, B)``.

    Parameters
    ----------
    system_or_A : StateSpaceModel, DiscreteStateSpace or (ns, ns) array_like
    B : (ns, m) array_like, optional
        Defaults to the model's B (Bd for a discrete model).
    tol : float
        Relative singular-value threshold.
    method : {"pbh", "kalman"}

    Returns
    -------
    RankTest
    """
    return _rank_test(_system_a(system_or_A), _input_matrix(system_or_A, B), tol, method, "controllability")


def observability_rank(system_or_A, C=None, *, tol: float = DEFAULT_RTOL, method: str = "pbh") -> RankTest:
    """Rank of the observable subspace of ``(A, C)`` (dual: controllability of ``(A^T, C^T)``).

    Parameters
    ----------
    system_or_A : StateSpaceModel, DiscreteStateSpace or (ns, ns) array_like
    C : (p, ns) array_like, optional
        Defaults to the model's C.
    """
    a = _system_a(system_or_A)
    c = _output_matrix(system_or_A, C)
    if c.ndim != 2 or c.shape[1] != a.shape[0]:
        raise ModelError(f"C: expected {a.shape[0]} columns, got shape {c.shape}")
    return _rank_test(a.T, c.T, tol, method, "observability")


def _check_hurwitz(a: np.ndarray) -> None:
    lam = np.linalg.eigvals(a)
    worst = float(np.max(lam.real)) if lam.size else -1.0
    if worst >= 0.0:
        raise ModelError(f"A: expected Hurwitz (all eigenvalues with Re < 0) for a Gramian, "
                         f"got max Re(lambda) = {worst:.3e}; add damping or use a finite-horizon measure")


def _gramian(a: np.ndarray, q: np.ndarray, kind: str) -> Gramian:
    _check_hurwitz(a)
    w = scipy.linalg.solve_continuous_lyapunov(a, -q)
    w = 0.5 * (w + w.T)
    res = np.linalg.norm(a @ w + w @ a.T + q) / max(np.linalg.norm(q), np.finfo(float).tiny)
    eig = np.sort(np.linalg.eigvalsh(w))[::-1]
    for arr in (w, eig):
        arr.setflags(write=False)
    return Gramian(kind=kind, matrix=w, eigenvalues=eig, residual=float(res))


def controllability_gramian(system_or_A, B=None) -> Gramian:
    """Infinite-horizon controllability Gramian ``A W + W A^T + B B^T = 0``.

    Parameters
    ----------
    system_or_A : StateSpaceModel or (ns, ns) array_like
        Continuous-time, Hurwitz.
    B : (ns, m) array_like, optional

    Raises
    ------
    ModelError
        If A is not Hurwitz (e.g. an undamped structure or a rigid-body mode).
    """
    a = np.asarray(getattr(system_or_A, "A", system_or_A), dtype=np.float64)
    b = np.asarray(B if B is not None else system_or_A.B, dtype=np.float64)
    return _gramian(a, b @ b.T, "controllability")


def observability_gramian(system_or_A, C=None) -> Gramian:
    """Infinite-horizon observability Gramian ``A^T W + W A + C^T C = 0``.

    Raises
    ------
    ModelError
        If A is not Hurwitz.
    """
    a = np.asarray(getattr(system_or_A, "A", system_or_A), dtype=np.float64)
    c = np.asarray(C if C is not None else system_or_A.C, dtype=np.float64)
    return _gramian(a.T, c.T @ c, "observability")


def _modal_parts(ss) -> tuple[int, np.ndarray]:
    if getattr(ss, "coordinates", None) != "modal":
        raise ConfigError("ss.coordinates", f"expected a modal state space, got {getattr(ss, 'coordinates', None)!r}",
                          source="argument")
    r = ss.n_states // 2
    a = getattr(ss, "A", None)
    if a is not None:
        omega = np.sqrt(np.clip(-np.diag(a[r:, :r]), 0.0, None))
    else:
        omega = np.asarray(ss.basis.frequencies_rad_s, dtype=np.float64)
    return r, omega


def _measure(kind: str, values: np.ndarray, omega: np.ndarray, r: int) -> ModalMeasure:
    top = float(values.max()) if values.size else 0.0
    normalized = values / top if top > 0 else np.zeros_like(values)
    for arr in (values, normalized, omega):
        arr.setflags(write=False)
    return ModalMeasure(kind=kind, values=values, normalized=normalized, frequencies_rad_s=omega,
                        mode_names=tuple(f"mode{i + 1}" for i in range(r)))


def modal_controllability(ss_modal) -> ModalMeasure:
    """Per-mode controllability ``||(Phi^T b)_i||`` of a continuous modal model.

    Parameters
    ----------
    ss_modal : StateSpaceModel
        ``coordinates == "modal"``, 2r states; uses rows r..2r-1 of B.

    Returns
    -------
    ModalMeasure
        ``values`` (r,); ~0 for a mode whose shape vanishes at every actuator.
    """
    r, omega = _modal_parts(ss_modal)
    values = np.linalg.norm(np.asarray(ss_modal.B)[r:], axis=1)
    return _measure("controllability", values, omega.copy(), r)


def modal_observability(ss_modal) -> ModalMeasure:
    """Per-mode observability ``sqrt(||C[:, i]||^2 + w_i^2 ||C[:, r+i]||^2)``.

    Parameters
    ----------
    ss_modal : StateSpaceModel
        ``coordinates == "modal"``, 2r states.

    Returns
    -------
    ModalMeasure
        ``values`` (r,); ~0 for a mode whose shape vanishes at every sensor.
    """
    r, omega = _modal_parts(ss_modal)
    c = np.asarray(ss_modal.C)
    values = np.sqrt(np.sum(c[:, :r] ** 2, axis=0) + omega ** 2 * np.sum(c[:, r:] ** 2, axis=0))
    return _measure("observability", values, omega.copy(), r)
