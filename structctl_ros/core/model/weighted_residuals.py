"""Weighted-residual solutions of the beam and rod eigenproblems (Meirovitch 1990, sec. 8.6-8.7).

Uniform Euler-Bernoulli beam ``EI w'''' = lambda rhoA w`` and axial rod
``-EA u'' = lambda rhoA u`` (``lambda = omega^2``), approximated by ``w = sum_j a_j phi_j(x)``:

* **Galerkin, strong form** (weights = trial functions): ``K_ij = int phi_i L[phi_j] dx``.
  The trial functions must be *comparison* functions (all boundary conditions); the operator
  is then self-adjoint in them and the method coincides with Rayleigh-Ritz.
* **Galerkin, weak form**: the energy inner product ``K_ij = int EI phi_i'' phi_j'' dx``
  (rod: ``EA phi_i' phi_j'``), which needs only *admissible* functions (geometric boundary
  conditions) and *is* the Rayleigh-Ritz method (upper bounds, monotone in nested spaces).
* **Collocation**: the residual vanishes at ``n`` points, ``EI phi_j''''(x_i) a = lambda rhoA
  phi_j(x_i) a``; comparison functions required; the matrices are not symmetric.

Trial functions are any callable ``(x_m (k,), n_terms, derivative) -> (k, n_terms)`` values of
``d^derivative phi_j / dx^derivative`` (1/m^derivative), or the built-in families
:func:`sine_family` and :func:`polynomial_family`. Each solve checks the boundary
conditions numerically and classifies the functions as admissible or comparison.
:func:`rayleigh_ritz` delegates to :func:`structctl_ros.core.model.ritz.rayleigh_ritz_beam`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
import scipy.linalg
from numpy.polynomial import legendre as npleg

from ..errors import ConfigError, ModelError
from .fem import _BEAM_BCS, _ROD_BCS, _check_bc, _check_positive
from .ritz import rayleigh_ritz_beam

__all__ = ["BeamProblem", "RodProblem", "TrialFamily", "WeightedResidualResult", "Convergence",
           "sine_family", "polynomial_family", "galerkin", "collocation", "rayleigh_ritz",
           "frequency_convergence"]

#: a boundary value below this fraction of the function's largest derivative counts as zero
_BC_RTOL = 1e-8
#: (derivative, geometric?) conditions at one end
_BEAM_CONDITIONS = {"clamped": ((0, True), (1, True)), "pinned": ((0, True), (2, False)),
                    "free": ((2, False), (3, False))}
_ROD_CONDITIONS = {"clamped": ((0, True),), "free": ((1, False),)}


@dataclass(frozen=True)
class BeamProblem:
    """Uniform Euler-Bernoulli beam: length (m), EI (N m^2), rhoA (kg/m), end conditions
    ``left``/``right`` in {"clamped", "pinned", "free"}."""

    length_m: float
    EI_n_m2: float
    rho_A_kg_m: float
    left: str = "clamped"
    right: str = "free"

    def __post_init__(self) -> None:
        for name in ("length_m", "EI_n_m2", "rho_A_kg_m"):
            object.__setattr__(self, name, _check_positive(getattr(self, name), name))
        _check_bc(self.left, "left", _BEAM_BCS)
        _check_bc(self.right, "right", _BEAM_BCS)

    order = 4
    energy_order = 2

    @property
    def rigidity(self) -> float:
        return self.EI_n_m2

    @property
    def conditions(self) -> tuple:
        """((x_m, derivative, geometric), ...) at both ends."""
        return tuple((0.0, d, g) for d, g in _BEAM_CONDITIONS[self.left]) + tuple(
            (self.length_m, d, g) for d, g in _BEAM_CONDITIONS[self.right])


@dataclass(frozen=True)
class RodProblem:
    """Uniform axial rod: length (m), EA (N), rhoA (kg/m), ends in {"clamped", "free"}."""

    length_m: float
    EA_n: float
    rho_A_kg_m: float
    left: str = "clamped"
    right: str = "free"

    def __post_init__(self) -> None:
        for name in ("length_m", "EA_n", "rho_A_kg_m"):
            object.__setattr__(self, name, _check_positive(getattr(self, name), name))
        _check_bc(self.left, "left", _ROD_BCS)
        _check_bc(self.right, "right", _ROD_BCS)

    order = 2
    energy_order = 1

    @property
    def rigidity(self) -> float:
        return self.EA_n

    @property
    def conditions(self) -> tuple:
        return tuple((0.0, d, g) for d, g in _ROD_CONDITIONS[self.left]) + tuple(
            (self.length_m, d, g) for d, g in _ROD_CONDITIONS[self.right])


@dataclass(frozen=True, eq=False)
class TrialFamily:
    """Named trial functions: ``evaluate(x_m (k,), n_terms, derivative) -> (k, n_terms)``."""

    evaluate: Callable[[np.ndarray, int, int], np.ndarray]
    name: str = "user"

    def __call__(self, x_m, n_terms: int, derivative: int = 0) -> np.ndarray:
        x = np.atleast_1d(np.asarray(x_m, dtype=np.float64))
        vals = np.asarray(self.evaluate(x, int(n_terms), int(derivative)), dtype=np.float64)
        if vals.shape != (x.size, n_terms) or not np.all(np.isfinite(vals)):
            raise ConfigError("trial", f"expected finite values of shape ({x.size}, {n_terms}) for derivative "
                              f"{derivative}, got shape {vals.shape}", source="argument")
        return vals


@dataclass(frozen=True, eq=False)
class WeightedResidualResult:
    """Approximate eigensolution with ``n_terms`` trial functions.

    Attributes
    ----------
    method : "galerkin-strong" | "galerkin-weak" | "collocation" | "rayleigh-ritz"
    n_terms : int
    eigenvalues : (n,) real parts of lambda = omega^2 (rad^2/s^2), ascending
    frequencies_rad_s : (n,) ``sqrt(max(lambda, 0))``
    coefficients : (n, n) column j = trial-function coefficients of mode j
    trial_class : "comparison" | "admissible"
    max_imaginary : float, ``max |Im lambda| / max |lambda|`` (0 for symmetric solves)
    asymmetry : float, ``max |K - K^T| / max |K|`` of the discrete operator
    stiffness, mass : (n, n) discrete matrices (``K a = lambda M a``)
    interpolation : callable ``x_m -> (n,)`` row of the trial functions at ``x_m``
    """

    method: str
    n_terms: int
    eigenvalues: np.ndarray
    frequencies_rad_s: np.ndarray
    coefficients: np.ndarray
    trial_class: str
    max_imaginary: float
    asymmetry: float
    stiffness: np.ndarray
    mass: np.ndarray
    interpolation: Callable[[float], np.ndarray]

    def mode_shape(self, x_m, mode: int) -> np.ndarray:
        """Mode ``mode`` (0-based) at the positions ``x_m`` (k,) -> (k,)."""
        rows = np.array([self.interpolation(float(x)) for x in np.atleast_1d(x_m)])
        return rows @ self.coefficients[:, mode]


@dataclass(frozen=True, eq=False)
class Convergence:
    """Lowest ``n_modes`` frequencies (rad/s) vs number of terms; nan where ``n < n_modes``.

    Attributes
    ----------
    method : str; n_terms : (k,) int; frequencies_rad_s : (k, n_modes)
    """

    method: str
    n_terms: np.ndarray
    frequencies_rad_s: np.ndarray


def sine_family(length_m: float) -> TrialFamily:
    """``phi_j = sin(j pi x / L)``, j = 1..n (comparison functions of a pinned-pinned beam)."""
    L = _check_positive(length_m, "length_m")

    def evaluate(x, n, d):
        k = np.pi * np.arange(1, n + 1) / L
        return k ** d * np.sin(np.outer(x, k) + 0.5 * d * np.pi)

    return TrialFamily(evaluate=evaluate, name="sine")


def polynomial_family(problem, *, kind: str = "comparison") -> TrialFamily:
    """Polynomials satisfying the problem's boundary conditions.

    ``n`` terms span ``{p : deg p < n + r, p satisfies the r conditions}`` with the geometric
    conditions only (``kind="admissible"``) or all of them (``kind="comparison"``); the spaces
    are nested in ``n``. The basis is an orthonormal null-space basis in Legendre coefficients.
    """
    if kind not in ("comparison", "admissible"):
        raise ConfigError("kind", f"expected 'comparison' or 'admissible', got {kind!r}", source="argument")
    L = problem.length_m
    conds = [(x / L, d) for x, d, geometric in problem.conditions if geometric or kind == "comparison"]
    cache: dict[int, np.ndarray] = {}

    def constraint_rows(p: int) -> np.ndarray:
        eye = np.eye(p)
        rows = np.array([npleg.legval(2 * xi - 1, npleg.legder(eye, d, scl=2.0)) for xi, d in conds])
        rows = rows.reshape(len(conds), p)
        return rows / np.maximum(np.linalg.norm(rows, axis=1, keepdims=True), np.finfo(float).tiny)

    def coefficients(n: int) -> np.ndarray:
        """(p, n) Legendre coefficients with p - rank(conditions on P_0..P_{p-1}) = n."""
        if n not in cache:
            for p in range(n, n + len(conds) + 1):
                _, sv, vt = np.linalg.svd(constraint_rows(p))
                rank = int(np.sum(sv > 1e-12 * sv.max())) if sv.size else 0
                if p - rank == n:
                    cache[n] = vt[rank:].T
                    break
        return cache[n]

    def evaluate(x, n, d):
        coef = npleg.legder(coefficients(n), d, scl=2.0 / L)
        return np.atleast_2d(npleg.legval(2.0 * x / L - 1.0, coef)).reshape(n, x.size).T

    return TrialFamily(evaluate=evaluate, name=f"polynomial-{kind}")


def _family(trial) -> TrialFamily:
    if isinstance(trial, TrialFamily):
        return trial
    if callable(trial):
        return TrialFamily(evaluate=trial)
    raise ConfigError("trial", f"expected a TrialFamily or a callable (x_m, n, d) -> (k, n), got {trial!r}",
                      source="argument")


def _check_terms(n_terms) -> int:
    if isinstance(n_terms, bool) or not isinstance(n_terms, (int, np.integer)) or not 1 <= n_terms <= 60:
        raise ConfigError("n_terms", f"expected an integer in 1..60, got {n_terms!r}", source="argument")
    return int(n_terms)


def _classify(problem, family: TrialFamily, n: int, x_q: np.ndarray) -> str:
    """"comparison" or "admissible"; ConfigError if a geometric condition is violated."""
    trial_class = "comparison"
    names = {0: "w", 1: "w'", 2: "w''", 3: "w'''"} if problem.order == 4 else {0: "u", 1: "u'"}
    for x, d, geometric in problem.conditions:
        scale = np.max(np.abs(family(x_q, n, d)), axis=0)
        value = family(np.array([x]), n, d)[0]
        bad = np.abs(value) > _BC_RTOL * np.maximum(scale, np.finfo(float).tiny)
        if np.any(bad):
            j = int(np.flatnonzero(bad)[0])
            if geometric:
                raise ConfigError("trial", f"expected admissible functions ({names[d]}({x:g}) = 0), got "
                                  f"{names[d]}({x:g}) = {value[j]:.3e} for function {j + 1} of {family.name!r}",
                                  source="argument")
            trial_class = "admissible"
    return trial_class


def _solve(method: str, label: str, n: int, k: np.ndarray, m: np.ndarray, trial_class: str, symmetric: bool,
           interpolation: Callable[[float], np.ndarray]) -> WeightedResidualResult:
    scale = max(float(np.max(np.abs(k))), np.finfo(float).tiny)
    asym = float(np.max(np.abs(k - k.T))) / scale
    if symmetric:
        try:
            lam, vec = scipy.linalg.eigh(0.5 * (k + k.T), 0.5 * (m + m.T))
        except np.linalg.LinAlgError as exc:
            raise ModelError(f"{method}: the {n} trial functions of {label!r} are linearly dependent "
                             f"(Gram matrix not positive definite): {exc}") from None
        imag = 0.0
    else:
        lam_c, vec = scipy.linalg.eig(k, m)
        finite = np.isfinite(lam_c)
        if not np.all(finite):
            raise ModelError(f"{method}: singular mass matrix with {n} terms of {label!r} "
                             f"({int(np.sum(~finite))} infinite eigenvalues)")
        order = np.argsort(lam_c.real, kind="stable")
        lam_c, vec = lam_c[order], vec[:, order]
        imag = float(np.max(np.abs(lam_c.imag)) / max(float(np.max(np.abs(lam_c))), np.finfo(float).tiny))
        lam = lam_c.real
        vec = vec.real if not np.any(vec.imag) else vec
    omega = np.sqrt(np.clip(lam, 0.0, None))
    arrays = [np.array(lam), omega, np.array(vec)]
    for a in arrays + [k, m]:
        a.setflags(write=False)
    return WeightedResidualResult(method=method, n_terms=n, eigenvalues=arrays[0], frequencies_rad_s=omega,
                                  coefficients=arrays[2], trial_class=trial_class, max_imaginary=imag,
                                  asymmetry=asym, stiffness=k, mass=m,
                                  interpolation=interpolation)


def _row(family: TrialFamily, n: int) -> Callable[[float], np.ndarray]:
    return lambda x_m: family(np.array([float(x_m)]), n, 0)[0]


def galerkin(problem, trial, *, n_terms: int, form: str = "strong",
             n_quadrature: int | None = None) -> WeightedResidualResult:
    """Galerkin solution with ``n_terms`` trial functions.

    Parameters
    ----------
    problem : BeamProblem or RodProblem
    trial : TrialFamily or callable ``(x_m, n, d) -> (k, n)``
    n_terms : int (1..60)
    form : {"strong", "weak"}
        "strong" needs comparison functions; "weak" (energy form = Rayleigh-Ritz) admissible ones.
    n_quadrature : int, optional
        Gauss-Legendre points on [0, L] (default ``4 n + 48``).

    Raises
    ------
    ConfigError
        For functions violating a geometric condition, or non-comparison functions in the strong form.
    """
    n = _check_terms(n_terms)
    family = _family(trial)
    if form not in ("strong", "weak"):
        raise ConfigError("form", f"expected 'strong' or 'weak', got {form!r}", source="argument")
    nq = 4 * n + 48 if n_quadrature is None else int(n_quadrature)
    L = problem.length_m
    xg, wg = npleg.leggauss(nq)
    x, w = 0.5 * L * (xg + 1.0), 0.5 * L * wg
    trial_class = _classify(problem, family, n, x)
    if form == "strong" and trial_class != "comparison":
        raise ConfigError("trial", f"expected comparison functions for the strong form, got admissible ones "
                          f"({family.name!r} violates a natural boundary condition); use form='weak'",
                          source="argument")
    phi = family(x, n, 0)
    m = problem.rho_A_kg_m * (phi.T * w) @ phi
    if form == "strong":
        sign = 1.0 if problem.order == 4 else -1.0
        k = sign * problem.rigidity * (phi.T * w) @ family(x, n, problem.order)
    else:
        d = family(x, n, problem.energy_order)
        k = problem.rigidity * (d.T * w) @ d
    return _solve(f"galerkin-{form}", family.name, n, k, m, trial_class, form == "weak", _row(family, n))


def collocation(problem, trial, *, n_terms: int, points_m: Sequence[float] | None = None
                ) -> WeightedResidualResult:
    """Collocation solution: the residual vanishes at ``n_terms`` points.

    Parameters
    ----------
    problem : BeamProblem or RodProblem
    trial : comparison functions (TrialFamily or callable)
    n_terms : int (1..60)
    points_m : (n_terms,) positions in (0, L), optional
        Default: the ``n_terms`` Gauss-Legendre nodes mapped to (0, L).
    """
    n = _check_terms(n_terms)
    family = _family(trial)
    L = problem.length_m
    if points_m is None:
        points = 0.5 * L * (npleg.leggauss(n)[0] + 1.0)
    else:
        points = np.asarray(points_m, dtype=np.float64).ravel()
        if points.size != n or not np.all(np.isfinite(points)) or np.any((points <= 0) | (points >= L)):
            raise ConfigError("points_m", f"expected {n} positions in (0, {L:g}) m, got {points_m!r}",
                              source="argument")
    x_q = 0.5 * L * (npleg.leggauss(4 * n + 48)[0] + 1.0)
    trial_class = _classify(problem, family, n, x_q)
    if trial_class != "comparison":
        raise ConfigError("trial", f"expected comparison functions for collocation, got admissible ones "
                          f"({family.name!r} violates a natural boundary condition)", source="argument")
    sign = 1.0 if problem.order == 4 else -1.0
    k = sign * problem.rigidity * family(points, n, problem.order)
    m = problem.rho_A_kg_m * family(points, n, 0)
    return _solve("collocation", family.name, n, k, m, trial_class, False, _row(family, n))


def rayleigh_ritz(problem: BeamProblem, *, n_terms: int) -> WeightedResidualResult:
    """Rayleigh-Ritz beam solution of :mod:`structctl_ros.core.model.ritz` (Legendre admissible functions).

    ``coefficients`` refer to the Ritz model's M-orthonormal basis (``interpolation`` is the
    model's ``point_interpolation``).
    """
    if not isinstance(problem, BeamProblem):
        raise ConfigError("problem", f"expected a BeamProblem (ritz.py models beams), got "
                          f"{type(problem).__name__}", source="argument")
    n = _check_terms(n_terms)
    model = rayleigh_ritz_beam(length_m=problem.length_m, EI_n_m2=problem.EI_n_m2,
                               rho_A_kg_m=problem.rho_A_kg_m, left=problem.left, right=problem.right,
                               n_functions=n)
    m, _, k = model.dense()
    return _solve("rayleigh-ritz", "ritz-legendre", n, k, m, "admissible", True, model.point_interpolation)


def frequency_convergence(problem, *, method: str, n_terms: Sequence[int], n_modes: int, trial=None,
                          **options) -> Convergence:
    """Lowest ``n_modes`` frequencies for each number of terms in ``n_terms``.

    Parameters
    ----------
    method : {"galerkin", "collocation", "rayleigh-ritz"}
    trial : trial functions (not used by "rayleigh-ritz")
    options : passed on (``form``, ``n_quadrature`` for Galerkin)
    """
    solvers = {"galerkin": lambda n: galerkin(problem, trial, n_terms=n, **options),
               "collocation": lambda n: collocation(problem, trial, n_terms=n, **options),
               "rayleigh-ritz": lambda n: rayleigh_ritz(problem, n_terms=n, **options)}
    if method not in solvers:
        raise ConfigError("method", f"expected one of {sorted(solvers)}, got {method!r}", source="argument")
    if isinstance(n_modes, bool) or not isinstance(n_modes, (int, np.integer)) or n_modes < 1:
        raise ConfigError("n_modes", f"expected an integer >= 1, got {n_modes!r}", source="argument")
    terms = np.array([_check_terms(n) for n in n_terms], dtype=np.int64)
    freqs = np.full((terms.size, int(n_modes)), np.nan)
    for i, n in enumerate(terms):
        w = solvers[method](int(n)).frequencies_rad_s[:n_modes]
        freqs[i, :w.size] = w
    for a in (terms, freqs):
        a.setflags(write=False)
    return Convergence(method=method, n_terms=terms, frequencies_rad_s=freqs)
