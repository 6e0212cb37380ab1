"""Exact rigid-body modes of free-free trusses and frames (Meirovitch 1990, sec. 4.9).

A rigid motion with translation ``t`` and small rotation ``omega`` about the centroid
``r_c`` of the nodes moves node ``r`` by ``t + omega x (r - r_c)`` and turns it by
``omega``: 3 modes in 2-D (``t_x, t_y, omega_z``), 6 in 3-D. For a free structure they span
the null space of K. :func:`split_rigid_modes` uses them to deflate the eigenproblem:
``R`` is mass-orthonormalized, and the elastic modes are computed from ``(K, M)`` restricted
to the M-orthogonal complement of ``R`` (``R^T M q = 0``), so the rigid frequencies are
exactly 0.0 and the elastic ones are not polluted by the near-singular K.
"""
from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg

from ..errors import ConfigError, ModelError
from .modal import ModalBasis, _basis, _sparse_shift, m_orthonormalize, modal_analysis, normalize_shapes
from .structure import StructuralModel
from .truss import MemberGeometry

__all__ = ["rigid_body_modes", "split_rigid_modes"]

#: K R must vanish to this fraction of max|K| * max|R| for R to be rigid-body modes of the model
_NULL_RTOL = 1e-9
#: sparse models above this size use shift-invert Lanczos on the complement (else dense)
_SPARSE_N = 400


def rigid_body_modes(model: StructuralModel, geometry: MemberGeometry) -> np.ndarray:
    """(n, 3) (2-D) or (n, 6) (3-D) rigid-body displacement fields, one column per mode.

    Columns: unit translations along x, y (, z), then unit rotations about the axes through
    the node centroid (2-D: about z only). Rotation DOFs ``"n{i}.rz"`` (``rx, ry`` in 3-D)
    take the rotation itself; DOFs removed by supports are simply absent.

    Raises
    ------
    ModelError
        If a DOF name does not follow the ``"n{i}.{label}"`` scheme of the truss and frame
        builders or names a node outside ``geometry``.
    """
    d = geometry.dim
    rel = geometry.nodes_m - geometry.nodes_m.mean(axis=0)
    axes = ("x", "y", "z")
    n_rot = 1 if d == 2 else 3
    modes = np.zeros((model.n_dof, d + n_rot))
    for k, name in enumerate(model.dof_names):
        node, label = _parse(name, geometry.n_nodes)
        if label in axes[:d]:
            a = axes.index(label)
            modes[k, a] = 1.0
            r3 = np.append(rel[node], 0.0) if d == 2 else rel[node]
            for j in range(n_rot):
                axis = np.zeros(3)
                axis[2 if d == 2 else j] = 1.0
                modes[k, d + j] = np.cross(axis, r3)[a]
        elif label in ("rx", "ry", "rz") and (d == 3 or label == "rz"):
            modes[k, d + (0 if d == 2 else axes.index(label[1]))] = 1.0
        else:
            raise ModelError(f"rigid_body_modes: DOF {name!r} is not a {d}-D translation or rotation label")
    return modes


def _parse(name: str, n_nodes: int) -> tuple[int, str]:
    head, _, label = name.partition(".")
    if not (head.startswith("n") and head[1:].isdigit() and label):
        raise ModelError(f"rigid_body_modes: expected DOF names like 'n3.x', got {name!r}")
    node = int(head[1:])
    if node >= n_nodes:
        raise ModelError(f"rigid_body_modes: DOF {name!r} names node {node}, geometry has {n_nodes} nodes")
    return node, label


def split_rigid_modes(model: StructuralModel, rigid_shapes: np.ndarray, *,
                      n_modes: int | None = None) -> ModalBasis:
    """Modes of a free structure with rigid-body frequencies exactly 0.0.

    Parameters
    ----------
    model : StructuralModel
        n DOFs, free (unsupported) in the directions spanned by ``rigid_shapes``.
    rigid_shapes : (n, k) array_like
        Rigid-body modes, e.g. :func:`rigid_body_modes`; must satisfy ``K R = 0``.
    n_modes : int, optional
        Total number of modes r (k <= r <= n), rigid ones included; default n.

    Returns
    -------
    ModalBasis
        The k rigid modes first (frequency 0.0, M-orthonormal combinations of the columns of
        ``rigid_shapes``), then the r - k lowest elastic modes, all with ``Phi^T M Phi = I``.

    Raises
    ------
    ModelError
        If ``K R`` does not vanish (the structure is supported or R is not rigid motion).
    ConfigError
        For an invalid ``n_modes`` or a wrongly sized ``rigid_shapes``.
    """
    n = model.n_dof
    rigid = np.asarray(rigid_shapes, dtype=np.float64)
    if rigid.ndim != 2 or rigid.shape[0] != n or not 1 <= rigid.shape[1] < n:
        raise ConfigError("rigid_shapes", f"expected an ({n}, k) array with 1 <= k < {n}, got shape {rigid.shape}",
                          source="argument")
    k = rigid.shape[1]
    r = n if n_modes is None else n_modes
    if isinstance(r, bool) or not isinstance(r, (int, np.integer)) or not k <= r <= n:
        raise ConfigError("n_modes", f"expected an integer in {k}..{n} (rigid modes..DOFs), got {n_modes!r}",
                          source="argument")
    residual = float(np.abs(np.asarray(model.stiffness @ rigid)).max())
    scale = float(abs(model.stiffness).max()) * float(np.abs(rigid).max())
    if residual > _NULL_RTOL * scale:
        raise ModelError(f"rigid_shapes: expected K @ R = 0 (rigid-body modes of a free structure), got "
                         f"max|K R| = {residual:.3e} = {residual / scale:.1e} * max|K| max|R| "
                         f"(tolerance {_NULL_RTOL:g})")
    rigid = normalize_shapes(m_orthonormalize(rigid, model.mass), model.mass)
    r_el = int(r) - k
    if r_el == 0:
        phi_el, lam = np.zeros((n, 0)), np.zeros(0)
    elif model.is_sparse and n > _SPARSE_N and r_el < n / 4:
        lam, phi_el = _sparse_complement_eig(model, rigid, r_el)
    else:
        lam, phi_el = _dense_complement_eig(model, rigid, r_el)
    omega = np.concatenate([np.zeros(k), np.sqrt(np.clip(lam, 0.0, None))])
    shapes = np.hstack([rigid, normalize_shapes(phi_el, model.mass) if r_el else phi_el])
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


def _sparse_complement_eig(model: StructuralModel, rigid: np.ndarray, r: int) -> tuple[np.ndarray, np.ndarray]:
    """Shift-invert Lanczos with the operator ``P (K - sigma M)^-1 M``, ``P = I - R R^T M``.

    Since ``K R = 0``, ``(K - sigma M)^-1 M`` maps span R to itself; P removes it, so the
    operator is M-symmetric with the rigid eigenvalues sent to 0 and the elastic ones kept.
    """
    k = scipy.sparse.csc_matrix(model.stiffness)
    m = scipy.sparse.csc_matrix(model.mass)
    n = model.n_dof
    m_rigid = np.asarray(m @ rigid)
    sigma = _sparse_shift(model)
    lu = scipy.sparse.linalg.splu((k - sigma * m).tocsc())

    def project(x: np.ndarray) -> np.ndarray:
        return x - rigid @ (m_rigid.T @ x)

    op = scipy.sparse.linalg.LinearOperator((n, n), matvec=lambda x: project(lu.solve(np.asarray(x).ravel())),
                                            dtype=np.float64)
    v0 = project(np.ones(n) / np.sqrt(n))  # deterministic start vector in the complement
    ncv = min(n, max(2 * r + 1, r + 20))
    try:
        lam, phi = scipy.sparse.linalg.eigsh(k, k=r, M=m, sigma=sigma, which="LM", OPinv=op, ncv=ncv, v0=v0,
                                             tol=0.0)
    except (scipy.sparse.linalg.ArpackNoConvergence, RuntimeError) as exc:  # pragma: no cover
        raise ModelError(f"split_rigid_modes: sparse eigensolver failed for {r} elastic modes of {n} DOF: "
                         f"{exc}") from exc
    order = np.argsort(lam)
    return lam[order], project(phi[:, order])
