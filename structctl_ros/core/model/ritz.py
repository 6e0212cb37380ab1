"""Rayleigh-Ritz discretization of a uniform Euler-Bernoulli beam (Meirovitch 1990, sec. 8.5).

Admissible functions (they satisfy the geometric boundary conditions only)::

    phi_i(xi) = xi^a (1 - xi)^b P_i(2 xi - 1),   xi = x / L,   i = 0..N-1

with P_i the Legendre polynomials and a (b) = 2 for a clamped, 1 for a pinned and 0
for a free left (right) end. The spaces are nested in N, so by the inclusion principle
the Ritz frequencies decrease monotonically towards the exact ones as N grows.
M and K are integrated with Gauss-Legendre quadrature (exact for these polynomials)
and then expressed in an M-orthonormal basis of the same space (Cholesky), so the
returned model has ``M = I`` and is well conditioned for N ~ 10-20.
"""
from __future__ import annotations

import numpy as np
import scipy.linalg
from numpy.polynomial import legendre as npleg

from ..errors import ConfigError, ModelError
from .fem import _BEAM_BCS, _check_bc, _check_positive
from .structure import StructuralModel

__all__ = ["rayleigh_ritz_beam", "RitzInterpolation"]

_BC_POWER = {"clamped": 2, "pinned": 1, "free": 0}


def _basis_values(xi: np.ndarray, n: int, a: int, b: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Values and first/second xi-derivatives of the N admissible functions, each (len(xi), N)."""
    xi = np.asarray(xi, dtype=np.float64)
    s = 2.0 * xi - 1.0
    eye = np.eye(n)
    p = np.stack([npleg.legval(s, eye[i]) for i in range(n)], axis=1)
    dp = np.stack([2.0 * npleg.legval(s, npleg.legder(eye[i], 1)) for i in range(n)], axis=1)
    d2p = np.stack([4.0 * npleg.legval(s, npleg.legder(eye[i], 2)) for i in range(n)], axis=1)
    # boundary factor g = xi^a (1 - xi)^b and its derivatives
    g_poly = np.polynomial.Polynomial([1.0])
    g_poly = g_poly * np.polynomial.Polynomial([0.0, 1.0]) ** a * np.polynomial.Polynomial([1.0, -1.0]) ** b
    g, dg, d2g = (g_poly.deriv(k)(xi)[:, None] for k in range(3))
    f = g * p
    df = dg * p + g * dp
    d2f = d2g * p + 2.0 * dg * dp + g * d2p
    return f, df, d2f


class RitzInterpolation:
    """``x_m -> (N,)`` row giving the transverse displacement of a Ritz beam model."""

    def __init__(self, length_m: float, n_functions: int, a: int, b: int, transform: np.ndarray) -> None:
        self.length_m = float(length_m)
        self._n, self._a, self._b = n_functions, a, b
        self._t = transform

    def _check(self, x_m) -> float:
        try:
            x = float(x_m)
        except (TypeError, ValueError):
            raise ConfigError("x_m", f"expected a position in [0, {self.length_m}] m, got {x_m!r}",
                              source="argument") from None
        if not (np.isfinite(x) and -1e-12 * self.length_m <= x <= self.length_m * (1 + 1e-12)):
            raise ConfigError("x_m", f"expected a position in [0, {self.length_m}] m, got {x_m!r}", source="argument")
        return min(max(x / self.length_m, 0.0), 1.0)

    def __call__(self, x_m: float) -> np.ndarray:
        f, _, _ = _basis_values(np.array([self._check(x_m)]), self._n, self._a, self._b)
        return f[0] @ self._t

    def slope(self, x_m: float) -> np.ndarray:
        """(N,) row giving dw/dx at ``x_m``."""
        _, df, _ = _basis_values(np.array([self._check(x_m)]), self._n, self._a, self._b)
        return (df[0] @ self._t) / self.length_m


def rayleigh_ritz_beam(*, length_m: float, EI_n_m2: float, rho_A_kg_m: float, left: str = "clamped",
                       right: str = "free", n_functions: int) -> StructuralModel:
    """Rayleigh-Ritz model of a uniform Euler-Bernoulli beam.

    Parameters
    ----------
    length_m, EI_n_m2, rho_A_kg_m : float
        Length, bending stiffness and mass per unit length.
    left, right : {"clamped", "pinned", "free"}
    n_functions : int
        Number N of admissible functions (1..40).

    Returns
    -------
    StructuralModel
        N generalized coordinates ``"ritz1".."ritzN"`` in an M-orthonormal basis
        (``M = I`` (N, N), ``K`` (N, N)); ``point_interpolation(x)`` gives the (N,) row.
    """
    L = _check_positive(length_m, "length_m")
    EI = _check_positive(EI_n_m2, "EI_n_m2")
    rhoA = _check_positive(rho_A_kg_m, "rho_A_kg_m")
    _check_bc(left, "left", _BEAM_BCS)
    _check_bc(right, "right", _BEAM_BCS)
    n = n_functions
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 1 <= n <= 40:
        raise ConfigError("n_functions", f"expected an integer in 1..40, got {n_functions!r}", source="argument")
    n = int(n)
    a, b = _BC_POWER[left], _BC_POWER[right]
    xg, wg = npleg.leggauss(n + a + b + 2)  # exact for polynomial degree <= 2 (n - 1 + a + b) + 3
    xi = 0.5 * (xg + 1.0)
    wq = 0.5 * wg
    f, _, d2f = _basis_values(xi, n, a, b)
    m0 = rhoA * L * (f.T * wq) @ f
    k0 = EI / L**3 * (d2f.T * wq) @ d2f
    try:
        chol = scipy.linalg.cholesky(0.5 * (m0 + m0.T), lower=True)
    except np.linalg.LinAlgError as exc:  # pragma: no cover - admissible functions are independent
        raise ModelError(f"rayleigh_ritz_beam: mass matrix of {n} admissible functions is singular") from exc
    t = scipy.linalg.solve_triangular(chol, np.eye(n), lower=True).T  # T^T M0 T = I
    k = t.T @ k0 @ t
    k = 0.5 * (k + k.T)
    return StructuralModel(
        mass=np.eye(n), stiffness=k, damping=None, dof_names=tuple(f"ritz{i + 1}" for i in range(n)),
        point_interpolation=RitzInterpolation(L, n, a, b, t), length_m=L,
        description=f"Rayleigh-Ritz beam {left}-{right}, {n} Legendre-based admissible functions",
    )
