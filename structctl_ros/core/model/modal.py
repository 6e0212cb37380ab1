"""Modal analysis: the generalized symmetric eigenproblem ``K phi = w^2 M phi``.

Meirovitch (1990) sec. 4.6-4.8. Dense models use LAPACK (``scipy.linalg.eigh``
with ``subset_by_index``); large sparse models use ARPACK shift-invert
(``scipy.sparse.linalg.eigsh``) about a small negative shift so that free-free
(rigid-body, w = 0) modes are found too.

Known rigid-body modes (sec. 4.9) are deflated exactly: a model that carries them
(``rigid_body_shapes``, e.g. a free :class:`~structctl_ros.core.model.truss.NodalModel`) or
an explicit ``rigid_shapes`` argument gives ``R``, M-orthonormalized; the elastic modes are
those of ``(K, M)`` restricted to the M-orthogonal complement of ``R`` (``R^T M q = 0``), so
the rigid frequencies are exactly 0.0, their count is exact and the elastic modes are not
polluted by the singular K.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg

from ..errors import ConfigError, ModelError
from .structure import StructuralModel

__all__ = ["ModalBasis", "modal_analysis", "participation_factors", "truncate", "normalize_shapes",
           "m_orthonormalize", "basis_from_shapes", "known_rigid_shapes", "check_rigid_shapes"]

#: "auto" uses the sparse solver when n > _AUTO_SPARSE_N and n_modes < n / 4
_AUTO_SPARSE_N = 400
#: frequencies below this fraction of the largest computed one count as rigid-body (w = 0)
_RIGID_RTOL = 1e-6
#: eigenvalues with |lambda| below this fraction of max(diag K / diag M) (a lower bound on the
#: largest eigenvalue) are rigid-body candidates: round-off leaves the rigid-body eigenvalues
#: of free-free beams, trusses and frames at <= ~1e-16 of it
_RIGID_EIG_RTOL = 1e-15
#: ... and are snapped to 0 only if they also lie below this fraction of the lowest computed
#: eigenvalue above the threshold (protects the first mode of a very fine constrained mesh)
_RIGID_GAP = 1e-2
#: given rigid shapes R must satisfy max|K R| <= this fraction of max|K| max|R|
_NULL_RTOL = 1e-9


@dataclass(frozen=True, eq=False)
class ModalBasis:
    """Retained natural modes of a structure.

    Attributes
    ----------
    frequencies_rad_s : (r,) ndarray
        Undamped natural frequencies, ascending, >= 0.
    shapes : (n, r) ndarray
        Mass-normalized mode shapes, ``Phi^T M Phi = I``; each column's
        largest-magnitude component is positive.
    damping_ratios : (r,) ndarray
        ``diag(Phi^T C Phi) / (2 w)``. For rigid-body modes (w = 0) the ratio is 0 if
        the modal damping is 0 (below 1e-12 of max|Phi^T C Phi|), else ``inf``.
    modal_damping : (r, r) ndarray
        Full ``Phi^T C Phi``; non-zero off-diagonals reveal non-proportional damping.
    """

    frequencies_rad_s: np.ndarray
    shapes: np.ndarray
    damping_ratios: np.ndarray
    modal_damping: np.ndarray

    @property
    def frequencies_hz(self) -> np.ndarray:
        """(r,) natural frequencies in Hz."""
        return self.frequencies_rad_s / (2.0 * np.pi)

    @property
    def n_modes(self) -> int:
        """Number of retained modes ``r``."""
        return int(self.frequencies_rad_s.shape[0])

    @property
    def is_proportionally_damped(self) -> bool:
        """True if ``Phi^T C Phi`` is diagonal (relative tolerance 1e-8)."""
        off = self.modal_damping - np.diag(np.diag(self.modal_damping))
        scale = max(float(np.max(np.abs(self.modal_damping))), np.finfo(float).tiny)
        return float(np.max(np.abs(off))) <= 1e-8 * scale


def normalize_shapes(shapes: np.ndarray, mass) -> np.ndarray:
    """Mass-normalize columns and apply the sign convention.

    Parameters
    ----------
    shapes : (n, r) ndarray
    mass : (n, n) ndarray or sparse matrix

    Returns
    -------
    (n, r) ndarray
        Columns scaled so ``phi^T M phi = 1`` and the first component whose magnitude is
        within 1e-8 (relative) of the column's largest magnitude is positive.
    """
    phi = np.array(shapes, dtype=np.float64)
    m_phi = mass @ phi
    norms = np.sqrt(np.einsum("ij,ij->j", phi, np.asarray(m_phi)))
    phi /= norms
    mag = np.abs(phi)
    big = mag >= (1.0 - 1e-8) * mag.max(axis=0, keepdims=True)
    idx = np.argmax(big, axis=0)
    signs = np.sign(phi[idx, np.arange(phi.shape[1])])
    signs[signs == 0] = 1.0
    return phi * signs


def _frequencies(eigvals: np.ndarray) -> np.ndarray:
    lam = np.asarray(eigvals, dtype=np.float64)
    scale = max(float(np.max(np.abs(lam))), np.finfo(float).tiny)
    if np.any(lam < -1e-8 * scale):
        raise ModelError(f"stiffness matrix: eigenproblem gave negative eigenvalue {lam.min():.3e} "
                         "(expected positive semi-definite K)")
    return np.sqrt(np.clip(lam, 0.0, None))


def _dense_eig(model: StructuralModel, r: int) -> tuple[np.ndarray, np.ndarray]:
    """Lowest r eigenpairs of (K, M), solved as the inverted pencil ``M phi = nu (K - sigma M) phi``.

    ``nu = 1 / (lambda - sigma)``: LAPACK's absolute accuracy ``eps * nu_max`` then gives the
    *low* modes to relative accuracy ~eps instead of ``eps * lambda_max / lambda_1`` (which is
    ~1e-6 for a few-hundred-element beam). Modes far up the spectrum (nu < 1e-6 nu_max) get
    their eigenvalue from the Rayleigh quotient, which is accurate there.
    """
    m, _, k = model.dense()
    n = model.n_dof
    sigma = _sparse_shift(model)
    nu, phi = scipy.linalg.eigh(m, k - sigma * m, subset_by_index=[n - r, n - 1], check_finite=False)
    nu, phi = nu[::-1], phi[:, ::-1]
    lam = np.empty(r)
    far = nu < 1e-6 * nu[0]
    lam[~far] = 1.0 / nu[~far] + sigma
    if np.any(far):
        lam[far], phi[:, far] = _far_modes_rayleigh_ritz(m, k, phi[:, ~far], phi[:, far])
    order = np.argsort(lam, kind="stable")
    return lam[order], phi[:, order]


def _far_modes_rayleigh_ritz(m: np.ndarray, k: np.ndarray, near: np.ndarray,
                             far: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenpairs far up the spectrum, where the inverted pencil's eigenvalues ``nu`` cluster
    near 0 and LAPACK returns vectors that are only approximately M-orthogonal (~1e-5 for the
    top modes of a 1000-mode beam): M-orthogonalize them against the accurate low modes, then
    Rayleigh-Ritz within their span. Returns ``(lambda (f,), shapes (n, f))``.
    """
    near_n = near / np.sqrt(np.einsum("ij,ij->j", near, m @ near))
    far = far - near_n @ (near_n.T @ (m @ far))
    m_r = far.T @ (m @ far)
    k_r = far.T @ (k @ far)
    lam, z = scipy.linalg.eigh(0.5 * (k_r + k_r.T), 0.5 * (m_r + m_r.T))
    return lam, far @ z


def _lambda_scale(model: StructuralModel) -> float:
    """``max(diag K / diag M)``: Rayleigh quotients of unit vectors, a crude lambda_max (lower bound)."""
    kd = np.asarray(model.stiffness.diagonal(), dtype=np.float64)
    md = np.asarray(model.mass.diagonal(), dtype=np.float64)
    return float(np.max(np.abs(kd) / md))


def _sparse_shift(model: StructuralModel) -> float:
    """Small negative shift ``-1e-12 * max(diag K / diag M)`` (the ratio is a crude lambda_max),
    so that ``K - sigma M`` is positive definite even with rigid-body modes."""
    lam_scale = _lambda_scale(model)
    return -1e-12 * lam_scale if lam_scale > 0.0 else -1.0


def m_orthonormalize(block: np.ndarray, mass) -> np.ndarray:
    """(n, k) columns spanning the same space with ``B^T M B = I`` (Cholesky of the Gram matrix).

    Raises :class:`ModelError` if the columns are linearly dependent.
    """
    gram = block.T @ np.asarray(mass @ block)
    try:
        chol = scipy.linalg.cholesky(0.5 * (gram + gram.T), lower=False)
    except np.linalg.LinAlgError:
        raise ModelError(f"shapes: expected {block.shape[1]} linearly independent columns, "
                         "got a rank-deficient set") from None
    return scipy.linalg.solve_triangular(chol, block.T, trans="T").T


def _rigid_mask(model: StructuralModel, lam: np.ndarray) -> np.ndarray:
    """Which eigenvalues (ascending) are rigid-body ones: ``|lambda| <= 1e-15 max(diag K /
    diag M)`` and, together, below ``_RIGID_GAP`` of the lowest other one (the first mode of a
    very fine constrained mesh can fall under the first bound; it is elastic)."""
    rigid = np.abs(lam) <= _RIGID_EIG_RTOL * _lambda_scale(model)
    above = lam[~rigid]
    if np.any(rigid) and above.size and np.max(np.abs(lam[rigid])) > _RIGID_GAP * above.min():
        return np.zeros_like(rigid)
    return rigid


def _snap_rigid(model: StructuralModel, lam: np.ndarray, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rigid-body eigenvalues (ascending ``lam``) set to exactly 0 and their shapes, a basis of
    the now degenerate eigenspace, M-orthonormalized; other modes unchanged."""
    rigid = _rigid_mask(model, lam)
    if not np.any(rigid):
        return lam, phi
    lam, phi = lam.copy(), phi.copy()
    lam[rigid] = 0.0
    phi[:, rigid] = m_orthonormalize(phi[:, rigid], model.mass)
    return lam, phi


def _elastic_shift(lam: np.ndarray, model: StructuralModel) -> float | None:
    """Half the lowest clearly elastic eigenvalue, negated: the shift of a second pass when the
    first, at the tiny :func:`_sparse_shift`, factored a nearly singular ``K - sigma M`` (a free
    structure: cond ~ lambda_max / |sigma|, residuals up to ~0.1 on a 4000-DOF truss).
    None when K is not singular (no rigid-body eigenvalue among ``lam``)."""
    rigid = _rigid_mask(model, lam)
    if not np.any(rigid) or np.all(rigid):
        return None
    return -0.5 * float(np.min(lam[~rigid]))


def _sparse_eig(model: StructuralModel, r: int, sigma: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    k = scipy.sparse.csc_matrix(model.stiffness)
    m = scipy.sparse.csc_matrix(model.mass)
    n = model.n_dof
    first = sigma is None
    sigma = _sparse_shift(model) if first else sigma
    ncv = min(n, max(2 * r + 1, r + 20))
    v0 = np.ones(n) / np.sqrt(n)  # deterministic start vector
    try:
        lam, phi = scipy.sparse.linalg.eigsh(k, k=r, M=m, sigma=sigma, which="LM", ncv=ncv, v0=v0, tol=0.0)
    except (scipy.sparse.linalg.ArpackNoConvergence, RuntimeError) as exc:  # pragma: no cover
        raise ModelError(f"modal analysis: sparse eigensolver failed for {r} modes of {n} DOF: {exc}") from exc
    order = np.argsort(lam)
    lam, phi = lam[order], phi[:, order]
    refined = _elastic_shift(lam, model) if first else None
    return (lam, phi) if refined is None else _sparse_eig(model, r, refined)


def modal_analysis(model: StructuralModel, *, n_modes: int | None = None, method: str = "auto",
                   rigid_shapes=None) -> ModalBasis:
    """Lowest ``n_modes`` natural modes of ``model``.

    Parameters
    ----------
    model : StructuralModel
        n DOFs.
    n_modes : int, optional
        Number of modes ``r`` (1 <= r <= n); all ``n`` if omitted.
    method : {"auto", "dense", "sparse"}
        ``"auto"`` uses the sparse shift-invert solver when ``n > 400`` and ``r < n/4``.
        ``"sparse"`` requires ``r < n`` (ARPACK restriction).
    rigid_shapes : (n, k) array_like, optional
        Rigid-body modes to deflate exactly (``K R = 0`` required); default: the model's own
        ``rigid_body_shapes`` (:func:`known_rigid_shapes`), if any.

    Returns
    -------
    ModalBasis
        ``frequencies_rad_s`` (r,), ``shapes`` (n, r) with ``Phi^T M Phi = I``. Deflated
        rigid-body modes come first with frequency 0.0 (M-orthonormal combinations of R; the
        first r of them if r < k). Otherwise rigid-body modes (``|lambda| <= 1e-15 max(diag
        K / diag M)`` and below 1e-2 of the next computed eigenvalue) are reported with
        frequency exactly 0.0.

    Raises
    ------
    ConfigError
        For an invalid ``n_modes``, ``method`` or ``rigid_shapes`` shape.
    ModelError
        If ``rigid_shapes`` are not rigid-body modes of the model (``K R != 0``).
    """
    n = model.n_dof
    r = n if n_modes is None else n_modes
    if isinstance(r, bool) or not isinstance(r, (int, np.integer)) or not 1 <= r <= n:
        raise ConfigError("n_modes", f"expected an integer in 1..{n} (number of DOFs), got {n_modes!r}",
                          source="argument")
    r = int(r)
    if method not in ("auto", "dense", "sparse"):
        raise ConfigError("method", f"expected 'auto', 'dense' or 'sparse', got {method!r}", source="argument")
    if method == "auto":
        method = "sparse" if (n > _AUTO_SPARSE_N and r < n / 4) else "dense"
    if method == "sparse" and r >= n:
        raise ConfigError("n_modes", f"sparse method needs n_modes < n = {n}, got {r}", source="argument")
    rigid = known_rigid_shapes(model) if rigid_shapes is None else check_rigid_shapes(model, rigid_shapes)
    if rigid is not None:
        return _deflated(model, rigid, r, method)
    lam, phi = _sparse_eig(model, r) if method == "sparse" else _dense_eig(model, r)
    lam, phi = _snap_rigid(model, lam, phi)
    omega = _frequencies(lam)
    phi = normalize_shapes(phi, model.mass)
    return _basis(model, omega, phi)


def known_rigid_shapes(model) -> np.ndarray | None:
    """(n, k) rigid-body modes a model carries (``NodalModel.rigid_body_shapes``), or None."""
    shapes = getattr(model, "rigid_body_shapes", None)
    return None if shapes is None else np.asarray(shapes, dtype=np.float64)


def check_rigid_shapes(model: StructuralModel, rigid_shapes) -> np.ndarray:
    """(n, k) ``rigid_shapes`` validated: 1 <= k < n columns with ``K R = 0``.

    Raises
    ------
    ConfigError
        A wrongly sized array.
    ModelError
        ``max|K R| > 1e-9 max|K| max|R|`` (the structure is supported or R is not rigid motion).
    """
    n = model.n_dof
    rigid = np.asarray(rigid_shapes, dtype=np.float64)
    if rigid.ndim != 2 or rigid.shape[0] != n or not 1 <= rigid.shape[1] < n:
        raise ConfigError("rigid_shapes", f"expected an ({n}, k) array with 1 <= k < {n}, got shape {rigid.shape}",
                          source="argument")
    residual = float(np.abs(np.asarray(model.stiffness @ rigid)).max())
    scale = float(abs(model.stiffness).max()) * float(np.abs(rigid).max())
    if residual > _NULL_RTOL * scale:
        raise ModelError(f"rigid_shapes: expected K @ R = 0 (rigid-body modes of a free structure), got "
                         f"max|K R| = {residual:.3e} = {residual / scale:.1e} * max|K| max|R| "
                         f"(tolerance {_NULL_RTOL:g})")
    return rigid


def _deflated(model: StructuralModel, rigid: np.ndarray, r: int, method: str) -> ModalBasis:
    """The k rigid modes (frequency 0.0) then the r - k lowest elastic modes on the complement."""
    n, k = model.n_dof, rigid.shape[1]
    rigid = normalize_shapes(m_orthonormalize(rigid, model.mass), model.mass)
    r_el = max(r - k, 0)
    if r_el == 0:
        lam, phi_el = np.zeros(0), np.zeros((n, 0))
    elif method == "sparse" and r_el < n - k - 1:
        lam, phi_el = _sparse_complement_eig(model, rigid, r_el)
    else:
        lam, phi_el = _dense_complement_eig(model, rigid, r_el)
    kept = rigid[:, :min(r, k)]
    omega = np.concatenate([np.zeros(kept.shape[1]), _frequencies(lam) if r_el else np.zeros(0)])
    shapes = np.hstack([kept, normalize_shapes(phi_el, model.mass) if r_el else phi_el])
    return _basis(model, omega, shapes)


def _dense_complement_eig(model: StructuralModel, rigid: np.ndarray, r: int) -> tuple[np.ndarray, np.ndarray]:
    """Lowest r eigenpairs on ``span Q``, Q an orthonormal basis of ``null(R^T M)``."""
    m, _, kk = model.dense()
    q_full, _ = scipy.linalg.qr(m @ rigid, mode="full")
    q = q_full[:, rigid.shape[1]:]
    k_q, m_q = q.T @ kk @ q, q.T @ m @ q
    reduced = StructuralModel(mass=0.5 * (m_q + m_q.T), stiffness=0.5 * (k_q + k_q.T),
                              description="elastic complement of the rigid-body modes")
    basis = modal_analysis(reduced, n_modes=r, method="dense")
    return basis.frequencies_rad_s**2, q @ basis.shapes


#: modes the first pass of :func:`_sparse_complement_eig` computes to locate the lowest elastic one
_FIRST_PASS_MODES = 4


def _sparse_complement_eig(model: StructuralModel, rigid: np.ndarray, r: int,
                           sigma: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Shift-invert Lanczos with the operator ``P (K - sigma M)^-1 M``, ``P = I - R R^T M``.

    Since ``K R = 0``, ``(K - sigma M)^-1 M`` maps span R to itself; P removes it, so the
    operator is M-symmetric with the rigid eigenvalues sent to 0 and the elastic ones kept.
    A first pass at the tiny :func:`_sparse_shift` locates the lowest elastic eigenvalue (a few
    modes only: its eigenvectors are not kept); the second, at half of it, factors a
    well-conditioned ``K - sigma M`` (see :func:`_elastic_shift`) and computes all ``r``.
    """
    k = scipy.sparse.csc_matrix(model.stiffness)
    m = scipy.sparse.csc_matrix(model.mass)
    n = model.n_dof
    m_rigid = np.asarray(m @ rigid)
    first = sigma is None
    sigma = _sparse_shift(model) if first else sigma
    lu = scipy.sparse.linalg.splu((k - sigma * m).tocsc())

    def project(x: np.ndarray) -> np.ndarray:
        return x - rigid @ (m_rigid.T @ x)

    op = scipy.sparse.linalg.LinearOperator((n, n), matvec=lambda x: project(lu.solve(np.asarray(x).ravel())),
                                            dtype=np.float64)
    v0 = project(np.ones(n) / np.sqrt(n))  # deterministic start vector in the complement
    count = min(r, _FIRST_PASS_MODES) if first else r
    ncv = min(n, max(2 * count + 1, count + 20))
    try:
        lam, phi = scipy.sparse.linalg.eigsh(k, k=count, M=m, sigma=sigma, which="LM", OPinv=op, ncv=ncv, v0=v0,
                                             tol=0.0)
    except (scipy.sparse.linalg.ArpackNoConvergence, RuntimeError) as exc:  # pragma: no cover
        raise ModelError(f"modal analysis: sparse eigensolver failed for {r} elastic modes of {n} DOF: "
                         f"{exc}") from exc
    order = np.argsort(lam)
    if first and lam.size and lam[order[0]] > 0.0:
        return _sparse_complement_eig(model, rigid, r, -0.5 * float(lam[order[0]]))
    if count < r:       # no elastic eigenvalue to shift to: all r modes at the first shift
        return _sparse_complement_eig(model, rigid, r, sigma)
    return lam[order], project(phi[:, order])


def basis_from_shapes(model: StructuralModel, frequencies_rad_s, shapes) -> ModalBasis:
    """A :class:`ModalBasis` of given (mass-normalized) shapes of ``model``: the modal damping
    ``Phi^T C Phi`` and the damping ratios are computed as in :func:`modal_analysis`."""
    omega = np.array(frequencies_rad_s, dtype=np.float64)
    phi = np.array(shapes, dtype=np.float64)
    if phi.ndim != 2 or phi.shape != (model.n_dof, omega.size):
        raise ConfigError("shapes", f"expected shape ({model.n_dof}, {omega.size}), got {phi.shape}",
                          source="argument")
    return _basis(model, omega, phi)


def _basis(model: StructuralModel, omega: np.ndarray, phi: np.ndarray) -> ModalBasis:
    modal_c = np.asarray(phi.T @ (model.damping @ phi))
    modal_c = 0.5 * (modal_c + modal_c.T)
    diag = np.diag(modal_c).copy()
    rigid = omega <= _RIGID_RTOL * max(float(omega.max()), np.finfo(float).tiny)
    zeta = np.empty_like(omega)
    zeta[~rigid] = diag[~rigid] / (2.0 * omega[~rigid])
    # round-off of Phi^T C Phi (e.g. modal damping built from the elastic modes) is no damping
    floor = 1e-12 * max(float(np.max(np.abs(modal_c))) if modal_c.size else 0.0, np.finfo(float).tiny)
    zeta[rigid] = np.where(np.abs(diag[rigid]) > floor, np.inf, 0.0)
    for a in (omega, phi, zeta, modal_c):
        a.setflags(write=False)
    return ModalBasis(frequencies_rad_s=omega, shapes=phi, damping_ratios=zeta, modal_damping=modal_c)


def participation_factors(model: StructuralModel, basis: ModalBasis, influence) -> np.ndarray:
    """Modal participation factors ``Gamma = Phi^T M r``.

    Parameters
    ----------
    model : StructuralModel
        n DOFs.
    basis : ModalBasis
        r modes, shapes (n, r).
    influence : (n,) or (n, k) array_like
        Influence vector(s) ``r`` (e.g. ones for uniform ground motion of a shear building).

    Returns
    -------
    (r,) or (r, k) ndarray
    """
    vec = np.asarray(influence, dtype=np.float64)
    if vec.ndim not in (1, 2) or vec.shape[0] != model.n_dof:
        raise ConfigError("influence", f"expected shape ({model.n_dof},) or ({model.n_dof}, k), got {vec.shape}",
                          source="argument")
    if basis.shapes.shape[0] != model.n_dof:
        raise ModelError(f"basis: shapes have {basis.shapes.shape[0]} rows, model has {model.n_dof} DOFs")
    return np.asarray(basis.shapes.T @ (model.mass @ vec))


def truncate(basis: ModalBasis, n_modes: int) -> ModalBasis:
    """Keep the lowest ``n_modes`` modes of ``basis`` (1 <= n_modes <= r)."""
    r = basis.n_modes
    if isinstance(n_modes, bool) or not isinstance(n_modes, (int, np.integer)) or not 1 <= n_modes <= r:
        raise ConfigError("n_modes", f"expected an integer in 1..{r} (modes in basis), got {n_modes!r}",
                          source="argument")
    k = int(n_modes)
    parts = (basis.frequencies_rad_s[:k].copy(), basis.shapes[:, :k].copy(),
             basis.damping_ratios[:k].copy(), basis.modal_damping[:k, :k].copy())
    for a in parts:
        a.setflags(write=False)
    return ModalBasis(*parts)
