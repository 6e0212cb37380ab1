"""Input validation shared by the control design functions (private).

Every check raises :class:`~structctl_ros.core.errors.DesignError` whose message
names the argument, the expected and the actual value.
"""
from __future__ import annotations

import numpy as np

from ..errors import DesignError, describe

#: Relative tolerance used for symmetry / definiteness tests.
SYM_RTOL = 1e-10


def as_matrix(name: str, value, *, rows: int | None = None, cols: int | None = None) -> np.ndarray:
    """Return ``value`` as a 2-D float64 array, checking its shape.

    Scalars become ``(1, 1)`` and 1-D arrays become a single column only when
    ``cols == 1``; otherwise a 1-D array becomes a row when ``rows == 1``.
    """
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise DesignError(f"{name}: expected a real matrix, got {describe(value)}") from exc
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    elif arr.ndim == 1:
        if cols == 1:
            arr = arr.reshape(-1, 1)
        elif rows == 1 or rows is None:
            arr = arr.reshape(1, -1)
        else:
            arr = arr.reshape(-1, 1)
    if arr.ndim != 2:
        raise DesignError(f"{name}: expected a 2-D matrix, got an array with {arr.ndim} dimensions")
    if rows is not None and arr.shape[0] != rows or cols is not None and arr.shape[1] != cols:
        exp = f"({'?' if rows is None else rows}, {'?' if cols is None else cols})"
        raise DesignError(f"{name}: expected shape {exp}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise DesignError(f"{name}: expected finite entries, got non-finite values")
    return arr


def square(name: str, value, n: int | None = None) -> np.ndarray:
    """A square ``(n, n)`` matrix (``n`` inferred when None)."""
    arr = as_matrix(name, value)
    if arr.shape[0] != arr.shape[1]:
        raise DesignError(f"{name}: expected a square matrix, got shape {arr.shape}")
    if n is not None and arr.shape[0] != n:
        raise DesignError(f"{name}: expected shape ({n}, {n}), got {arr.shape}")
    return arr


def weight(name: str, value, n: int) -> np.ndarray:
    """A weight matrix: scalar -> ``value * I``, 1-D of length ``n`` -> ``diag``, else ``(n, n)``."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = float(arr) * np.eye(n)
    elif arr.ndim == 1 and arr.shape[0] == n:
        arr = np.diag(arr)
    return square(name, arr, n)


def symmetric(name: str, arr: np.ndarray) -> np.ndarray:
    scale = float(np.max(np.abs(arr))) if arr.size else 0.0
    asym = float(np.max(np.abs(arr - arr.T))) if arr.size else 0.0
    if asym > SYM_RTOL * scale:
        raise DesignError(f"{name}: expected a symmetric matrix, got max |{name} - {name}^T| = {asym:.3g}")
    return 0.5 * (arr + arr.T)


def psd(name: str, arr: np.ndarray) -> np.ndarray:
    """Symmetric positive semidefinite (eigenvalues >= -tol * max|eig|)."""
    arr = symmetric(name, arr)
    eig = np.linalg.eigvalsh(arr)
    tol = SYM_RTOL * float(np.max(np.abs(eig)))
    if eig[0] < -tol:
        raise DesignError(
            f"{name}: expected symmetric positive semidefinite, got smallest eigenvalue {eig[0]:.6g}")
    return arr


def pd(name: str, arr: np.ndarray) -> np.ndarray:
    """Symmetric positive definite."""
    arr = symmetric(name, arr)
    eig = np.linalg.eigvalsh(arr)
    # relative: a weight of 1e-10 is as valid as one of 1e10
    tol = SYM_RTOL * float(np.max(np.abs(eig)))
    if not np.all(np.isfinite(eig)) or eig[0] <= tol or eig[-1] <= 0.0:
        raise DesignError(
            f"{name}: expected symmetric positive definite, got smallest eigenvalue {eig[0]:.6g}")
    return arr


def system(A, B, *, a_name: str = "A", b_name: str = "B") -> tuple[np.ndarray, np.ndarray]:
    """Validate a pair ``(A (n, n), B (n, m))``."""
    A = square(a_name, A)
    B = as_matrix(b_name, B, rows=A.shape[0], cols=1 if np.ndim(B) == 1 else None)
    return A, B


def format_eigs(values, limit: int = 8) -> str:
    vals = np.atleast_1d(values)
    text = ", ".join(f"{complex(v).real:.6g}{complex(v).imag:+.6g}j" for v in vals[:limit])
    return text + (f", ... ({len(vals)} total)" if len(vals) > limit else "")


def uncontrollable_modes(A: np.ndarray, B: np.ndarray, *, discrete: bool = False,
                         rtol: float = 1e-9) -> list[complex]:
    """Eigenvalues of ``A`` failing the PBH test ``rank [A - lambda I, B] = n``.

    Only eigenvalues that matter for stabilizability are tested: ``Re lambda >= -tol``
    (continuous) or ``|lambda| >= 1 - tol`` (discrete).
    """
    n = A.shape[0]
    eig = np.linalg.eigvals(A)
    scale = max(1.0, float(np.linalg.norm(A, 2)), float(np.linalg.norm(B, 2)) if B.size else 0.0)
    bad: list[complex] = []
    seen: list[complex] = []
    for lam in eig:
        critical = abs(lam) >= 1.0 - 1e-9 if discrete else lam.real >= -1e-9 * scale
        if not critical or any(abs(lam - s) <= 1e-8 * scale for s in seen):
            continue
        seen.append(lam)
        pbh = np.hstack([A - lam * np.eye(n), B])
        sv = np.linalg.svd(pbh, compute_uv=False)
        if sv[-1] <= rtol * scale * (1.0 if n else 0.0) or sv.size < n:
            bad.append(complex(lam))
    return bad
