"""Second-order structural model ``M q'' + C q' + K q = f`` (Meirovitch ch. 2-4).

The model is a frozen value object; every constructor in ``lumped``, ``fem`` and
``ritz`` returns one. Matrices are dense ``numpy.ndarray`` or
``scipy.sparse.csr_matrix`` (any scipy sparse input is converted to CSR).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import scipy.linalg
import scipy.sparse

from ..errors import ModelError

__all__ = ["StructuralModel", "as_matrix", "check_symmetric", "check_definite"]

Matrix = "np.ndarray | scipy.sparse.csr_matrix"

#: relative tolerance for symmetry: max|A - A^T| <= SYMMETRY_RTOL * max|A|
SYMMETRY_RTOL = 1e-10
#: relative tolerance for semi-definiteness: eigenvalues > -PSD_RTOL * scale pass
PSD_RTOL = 1e-9
#: bandwidth up to which sparse matrices are checked with a banded Cholesky
_MAX_BAND = 400


def as_matrix(value, name: str):
    """Convert ``value`` to a float64 dense array or a CSR matrix.

    Parameters
    ----------
    value : array_like or scipy.sparse matrix, shape (n, n)
    name : str
        Matrix name used in error messages ("mass", "stiffness", "damping").

    Returns
    -------
    numpy.ndarray or scipy.sparse.csr_matrix, shape (n, n)
    """
    if scipy.sparse.issparse(value):
        mat = scipy.sparse.csr_matrix(value, dtype=np.float64)
        mat.sum_duplicates()
        data = mat.data
    else:
        try:
            mat = np.array(value, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ModelError(f"{name} matrix: expected a numeric (n, n) array, got {type(value).__name__}: {exc}") from exc
        data = mat
    if mat.ndim != 2 or mat.shape[0] != mat.shape[1]:
        raise ModelError(f"{name} matrix: expected a square (n, n) matrix, got shape {mat.shape}")
    if mat.shape[0] == 0:
        raise ModelError(f"{name} matrix: expected at least one degree of freedom, got shape {mat.shape}")
    if not np.all(np.isfinite(data)):
        raise ModelError(f"{name} matrix: expected finite entries, found NaN or inf")
    if isinstance(mat, np.ndarray):
        mat.setflags(write=False)
    return mat


def _max_abs(mat) -> float:
    if scipy.sparse.issparse(mat):
        return float(abs(mat).max()) if mat.nnz else 0.0
    return float(np.max(np.abs(mat)))


def check_symmetric(mat, name: str) -> None:
    """Raise :class:`ModelError` unless ``mat`` is symmetric to ``SYMMETRY_RTOL``."""
    scale = _max_abs(mat)
    asym = _max_abs(mat - mat.T)
    if asym > SYMMETRY_RTOL * scale:
        raise ModelError(
            f"{name} matrix: expected symmetric, found max|A - A^T| = {asym:.3e} "
            f"(max|A| = {scale:.3e}, tolerance {SYMMETRY_RTOL:g} relative)"
        )


def _diagonal(mat) -> np.ndarray:
    return np.asarray(mat.diagonal(), dtype=np.float64)


def _bandwidth(mat) -> int:
    coo = mat.tocoo()
    return int(np.max(np.abs(coo.row - coo.col))) if coo.nnz else 0


def _is_positive_definite(mat) -> bool:
    """Cholesky test; banded Cholesky for narrow-band sparse matrices."""
    try:
        if scipy.sparse.issparse(mat):
            bw = _bandwidth(mat)
            n = mat.shape[0]
            if bw <= _MAX_BAND:
                # upper banded storage: ab[bw + i - j, j] = a[i, j] for i <= j
                ab = np.zeros((bw + 1, n))
                for k in range(bw + 1):
                    ab[bw - k, k:] = mat.diagonal(k)
                scipy.linalg.cholesky_banded(ab, lower=False, check_finite=False)
                return True
            mat = mat.toarray()
        scipy.linalg.cholesky(mat, lower=True, check_finite=False)
        return True
    except np.linalg.LinAlgError:
        return False


def check_definite(mat, name: str, *, semi: bool, reference=None) -> None:
    """Raise :class:`ModelError` unless ``mat`` is positive (semi-)definite.

    Parameters
    ----------
    mat : (n, n) symmetric matrix
    name : str
    semi : bool
        If True, positive *semi*-definite is required: ``mat + delta * reference``
        must be positive definite with ``delta = PSD_RTOL * max(diag(mat)/diag(reference))``.
    reference : (n, n) positive definite matrix, optional
        Scaling matrix for the shift (the mass matrix); identity if omitted.
    """
    if not semi:
        diag = _diagonal(mat)
        if np.any(diag <= 0.0) or not _is_positive_definite(mat):
            bad = np.flatnonzero(diag <= 0.0)
            found = (f"non-positive diagonal entry {diag[bad[0]]:.3e} at index {bad[0]}" if bad.size
                     else "Cholesky factorization failed")
            raise ModelError(f"{name} matrix: expected symmetric positive definite, {found}")
        return
    n = mat.shape[0]
    if reference is None:
        reference = scipy.sparse.identity(n, format="csr") if scipy.sparse.issparse(mat) else np.eye(n)
    diag = _diagonal(mat)
    ref_diag = _diagonal(reference)
    scale = float(np.max(np.abs(diag) / ref_diag)) if np.any(diag != 0.0) else 0.0
    if scale == 0.0:
        if _max_abs(mat) == 0.0:
            return  # the zero matrix is positive semi-definite
        raise ModelError(f"{name} matrix: expected positive semi-definite, found a zero diagonal "
                         "with non-zero off-diagonal entries (indefinite)")
    if np.any(diag < -PSD_RTOL * scale * ref_diag):
        bad = int(np.argmin(diag / ref_diag))
        raise ModelError(f"{name} matrix: expected positive semi-definite, found negative diagonal "
                         f"entry {diag[bad]:.3e} at index {bad}")
    delta = PSD_RTOL * scale
    if scipy.sparse.issparse(mat) and not scipy.sparse.issparse(reference):
        shifted = mat.toarray() + delta * reference
    elif scipy.sparse.issparse(reference) and not scipy.sparse.issparse(mat):
        shifted = mat + delta * reference.toarray()
    else:
        shifted = mat + delta * reference
    if not _is_positive_definite(shifted):
        raise ModelError(f"{name} matrix: expected positive semi-definite, found a negative eigenvalue "
                         f"below -{delta:.3e} (Cholesky of {name} + {delta:.3e} * mass failed)")


@dataclass(frozen=True, eq=False)
class StructuralModel:
    """Linear structure ``M q'' + C q' + K q = f`` with ``n`` generalized coordinates.

    Parameters
    ----------
    mass : (n, n) ndarray or csr_matrix
        Symmetric positive definite mass matrix (kg, kg m^2 ...).
    stiffness : (n, n) ndarray or csr_matrix
        Symmetric positive semi-definite stiffness matrix (N/m ...).
    damping : (n, n) ndarray or csr_matrix or None
        Symmetric positive semi-definite viscous damping matrix (N s/m ...);
        ``None`` means undamped (a zero matrix of the mass matrix's format is stored).
    dof_names : tuple of str, length n
        Unique names of the generalized coordinates.
    point_interpolation : callable, optional
        For 1-D structures: ``x_m -> (n,)`` row giving the transverse (beam) or axial
        (rod) displacement at position ``x_m`` through the element shape functions.
    length_m : float, optional
        Length of a 1-D structure.
    description : str
        Free text, e.g. how the model was built.

    Raises
    ------
    ModelError
        If a matrix is not square, sizes differ, a matrix is not symmetric, the mass
        matrix is not positive definite or the stiffness/damping matrix is not positive
        semi-definite, or ``dof_names`` has the wrong length or duplicates.
    """

    mass: object
    stiffness: object
    damping: object = None
    dof_names: tuple = field(default=())
    point_interpolation: Callable[[float], np.ndarray] | None = None
    length_m: float | None = None
    description: str = ""

    def __post_init__(self) -> None:
        mass = as_matrix(self.mass, "mass")
        n = mass.shape[0]
        stiffness = as_matrix(self.stiffness, "stiffness")
        if self.damping is None:
            damping = scipy.sparse.csr_matrix((n, n)) if scipy.sparse.issparse(mass) else _frozen_zeros(n)
        else:
            damping = as_matrix(self.damping, "damping")
        for name, mat in (("stiffness", stiffness), ("damping", damping)):
            if mat.shape != mass.shape:
                raise ModelError(f"{name} matrix: expected shape {mass.shape} (same as mass), got {mat.shape}")
        names = tuple(self.dof_names) if self.dof_names else tuple(f"q{i + 1}" for i in range(n))
        if len(names) != n:
            raise ModelError(f"dof_names: expected {n} names (one per DOF), got {len(names)}")
        if not all(isinstance(s, str) and s for s in names):
            raise ModelError(f"dof_names: expected non-empty strings, got {names[:5]!r}...")
        if len(set(names)) != n:
            dup = sorted({s for s in names if names.count(s) > 1})
            raise ModelError(f"dof_names: expected unique names, found duplicates {dup[:5]!r}")
        for name, mat in (("mass", mass), ("stiffness", stiffness), ("damping", damping)):
            check_symmetric(mat, name)
        check_definite(mass, "mass", semi=False)
        check_definite(stiffness, "stiffness", semi=True, reference=mass)
        check_definite(damping, "damping", semi=True, reference=mass)
        if self.length_m is not None and not (np.isfinite(self.length_m) and self.length_m > 0):
            raise ModelError(f"length_m: expected a positive finite length, got {self.length_m!r}")
        object.__setattr__(self, "mass", mass)
        object.__setattr__(self, "stiffness", stiffness)
        object.__setattr__(self, "damping", damping)
        object.__setattr__(self, "dof_names", names)
        if self.length_m is not None:
            object.__setattr__(self, "length_m", float(self.length_m))

    @property
    def n_dof(self) -> int:
        """Number of generalized coordinates ``n``."""
        return int(self.mass.shape[0])

    @property
    def is_sparse(self) -> bool:
        """True if the mass or stiffness matrix is stored sparse (CSR)."""
        return scipy.sparse.issparse(self.mass) or scipy.sparse.issparse(self.stiffness)

    def dense(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return ``(M, C, K)`` as dense (n, n) float64 arrays (copies)."""
        return tuple(_to_dense(a) for a in (self.mass, self.damping, self.stiffness))

    def with_damping(self, damping) -> "StructuralModel":
        """Return a copy with damping matrix ``damping`` (n, n), validated."""
        return StructuralModel(
            mass=self.mass, stiffness=self.stiffness, damping=damping, dof_names=self.dof_names,
            point_interpolation=self.point_interpolation, length_m=self.length_m,
            description=self.description,
        )

    def dof_index(self, name: str) -> int:
        """Index of the DOF called ``name``; :class:`ModelError` if unknown."""
        try:
            return self.dof_names.index(name)
        except ValueError:
            raise ModelError(f"dof name: expected one of {self.dof_names[:6]!r}..., got {name!r}") from None


def _frozen_zeros(n: int) -> np.ndarray:
    z = np.zeros((n, n))
    z.setflags(write=False)
    return z


def _to_dense(mat) -> np.ndarray:
    return mat.toarray() if scipy.sparse.issparse(mat) else np.array(mat, dtype=np.float64)
