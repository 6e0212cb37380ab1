"""Craig-Bampton component-mode synthesis (Meirovitch 1990, sec. 7.6-7.7).

A component is a structure ``(M, K)`` whose DOFs split into interior ``i`` and boundary
``b`` (the DOFs it shares with other components). Its displacements are approximated by::

    u_i = Phi_k eta + Psi u_b,   Psi = -K_ii^{-1} K_ib

``Phi_k`` (n_i, k) are the lowest ``k`` *fixed-interface* normal modes (``u_b = 0``,
``K_ii phi = w^2 M_ii phi``, mass-normalized) and ``Psi`` (n_i, n_b) the static
*constraint* modes (unit displacement of one boundary DOF, the others held, no interior
load). In the coordinates ``[eta; u_b]`` the reduced component matrices are
``T^T M T`` and ``T^T K T = diag(w_k^2, K_bb + K_bi Psi)``.

Components are joined by identifying their boundary DOFs with global interface DOFs
(primal assembly): the reduced structure has coordinates ``[eta_1, ..., eta_c, u_interface]``.
The synthesis is a Rayleigh-Ritz method on the full assembled structure with the
admissible subspace spanned by the columns of the global transformation, so its
frequencies are upper bounds that decrease monotonically as component modes are added,
and equal the full model's when every fixed-interface mode is kept.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import scipy.linalg

from ..errors import ConfigError, ModelError
from .modal import modal_analysis
from .structure import StructuralModel

__all__ = ["Component", "ReducedComponent", "ReductionError", "ComponentModeSynthesis",
           "craig_bampton_component", "craig_bampton", "assemble_components"]

#: a Cholesky pivot of K_ii below this fraction of its diagonal entry means K_ii is singular
#: (round-off gives ~1e-16; a restrained chain of n beam elements gives ~1 / (8 n^3))
_PIVOT_RTOL = 1e-12


@dataclass(frozen=True, eq=False)
class Component:
    """One substructure: mass and stiffness with its boundary (interface) DOFs.

    Parameters
    ----------
    mass, stiffness : (n, n) array_like or sparse
        Validated like a :class:`StructuralModel` (M SPD, K PSD, both symmetric); stored dense.
    boundary : sequence of int
        Local indices of the boundary DOFs (at least one, not all); the order matters for
        the interface map of :func:`craig_bampton`.
    name : str
        Used in the reduced DOF names (``"<name>.eta1"``).
    """

    mass: object
    stiffness: object
    boundary: tuple = ()
    name: str = "component"

    def __post_init__(self) -> None:
        model = StructuralModel(mass=self.mass, stiffness=self.stiffness)
        m, _, k = model.dense()
        n = model.n_dof
        bnd = np.atleast_1d(np.asarray(self.boundary))
        if (bnd.ndim != 1 or bnd.size == 0 or bnd.dtype.kind not in "iu" or np.any((bnd < 0) | (bnd >= n))
                or np.unique(bnd).size != bnd.size or bnd.size >= n):
            raise ConfigError(f"{self.name}.boundary", f"expected 1..{n - 1} distinct DOF indices in 0..{n - 1}, "
                              f"got {self.boundary!r}", source="argument")
        for a in (m, k):
            a.setflags(write=False)
        object.__setattr__(self, "mass", m)
        object.__setattr__(self, "stiffness", k)
        object.__setattr__(self, "boundary", tuple(int(b) for b in bnd))

    @classmethod
    def from_model(cls, model: StructuralModel, boundary: Sequence, *, name: str = "component") -> "Component":
        """Component from a model; ``boundary`` holds DOF indices or DOF names."""
        idx = [model.dof_index(b) if isinstance(b, str) else b for b in boundary]
        return cls(mass=model.mass, stiffness=model.stiffness, boundary=tuple(idx), name=name)

    @property
    def n_dof(self) -> int:
        return int(self.mass.shape[0])

    @property
    def interior(self) -> tuple:
        """Local indices of the interior DOFs, ascending."""
        return tuple(int(i) for i in np.setdiff1d(np.arange(self.n_dof), self.boundary))


@dataclass(frozen=True, eq=False)
class ReducedComponent:
    """Craig-Bampton reduction of one :class:`Component`.

    Attributes
    ----------
    name : str
    interior, boundary : tuple of int, local DOF indices (n_i and n_b of them)
    fixed_interface_frequencies_rad_s : (k,) kept fixed-interface natural frequencies
    fixed_interface_modes : (n_i, k) ``Phi_k``, ``Phi_k^T M_ii Phi_k = I``
    constraint_modes : (n_i, n_b) ``Psi = -K_ii^{-1} K_ib``
    transformation : (n, k + n_b), local DOFs ``u = T [eta; u_b]`` (original DOF order)
    mass, stiffness : (k + n_b, k + n_b) reduced matrices ``T^T M T``, ``T^T K T``
    """

    name: str
    interior: tuple
    boundary: tuple
    fixed_interface_frequencies_rad_s: np.ndarray
    fixed_interface_modes: np.ndarray
    constraint_modes: np.ndarray
    transformation: np.ndarray
    mass: np.ndarray
    stiffness: np.ndarray

    @property
    def n_modes(self) -> int:
        return int(self.fixed_interface_modes.shape[1])


@dataclass(frozen=True, eq=False)
class ReductionError:
    """Lowest natural frequencies of a reduced model against the full model.

    Attributes
    ----------
    frequencies_full_rad_s, frequencies_reduced_rad_s : (r,)
    relative_error : (r,) ``(w_reduced - w_full) / w_full`` (>= 0 up to round-off: Rayleigh)
    max_relative_error : float, largest ``|relative_error|``
    """

    frequencies_full_rad_s: np.ndarray
    frequencies_reduced_rad_s: np.ndarray
    relative_error: np.ndarray
    max_relative_error: float


@dataclass(frozen=True, eq=False)
class ComponentModeSynthesis:
    """Assembled Craig-Bampton model of several components.

    Attributes
    ----------
    model : StructuralModel
        Reduced structure, coordinates ``[eta_1, ..., eta_c, u_interface]`` (names
        ``"<component>.eta<j>"`` and the interface names).
    components : tuple of ReducedComponent
    interface_maps : tuple of (n_b,) int arrays, global interface DOF of each boundary DOF
    transformation : (n_full, n_reduced)
        ``u_full = T q_reduced`` with the full coordinates ordered as in
        :func:`assemble_components`: interior DOFs of component 1, ..., component c, then the
        interface DOFs; ``T^T M_full T = model.mass``.
    """

    model: StructuralModel
    components: tuple
    interface_maps: tuple
    transformation: np.ndarray

    @property
    def n_interface(self) -> int:
        return int(max(int(m.max()) for m in self.interface_maps) + 1)

    def reduction_error(self, full_model: StructuralModel, *, n_modes: int | None = None) -> ReductionError:
        """Relative errors of the lowest ``n_modes`` frequencies (default: all the reduced model
        has, at most the full model's DOF count) against ``full_model``."""
        r_max = min(self.model.n_dof, full_model.n_dof)
        r = r_max if n_modes is None else n_modes
        if isinstance(r, bool) or not isinstance(r, (int, np.integer)) or not 1 <= r <= r_max:
            raise ConfigError("n_modes", f"expected an integer in 1..{r_max}, got {n_modes!r}", source="argument")
        w_full = modal_analysis(full_model, n_modes=int(r)).frequencies_rad_s
        w_red = modal_analysis(self.model, n_modes=int(r)).frequencies_rad_s
        rel = (w_red - w_full) / np.where(w_full > 0.0, w_full, 1.0)
        for a in (w_full, w_red, rel):
            a.setflags(write=False)
        return ReductionError(frequencies_full_rad_s=w_full, frequencies_reduced_rad_s=w_red,
                              relative_error=rel, max_relative_error=float(np.max(np.abs(rel))))


def craig_bampton_component(component: Component, *, n_modes: int) -> ReducedComponent:
    """Fixed-interface modes and constraint modes of one component.

    Parameters
    ----------
    component : Component
    n_modes : int
        Fixed-interface modes kept, ``0 <= n_modes <= n_i`` (0 is Guyan static condensation).

    Raises
    ------
    ModelError
        If ``K_ii`` is singular (the boundary does not restrain the component's rigid-body motion).
    """
    ii, bb = np.array(component.interior), np.array(component.boundary)
    ni, nb = ii.size, bb.size
    if isinstance(n_modes, bool) or not isinstance(n_modes, (int, np.integer)) or not 0 <= n_modes <= ni:
        raise ConfigError(f"{component.name}.n_modes", f"expected an integer in 0..{ni} (interior DOFs), "
                          f"got {n_modes!r}", source="argument")
    m, k = component.mass, component.stiffness
    k_ii = k[np.ix_(ii, ii)]
    try:
        chol = scipy.linalg.cho_factor(k_ii)
        pivot = float(np.min(np.diag(chol[0]) ** 2 / np.diag(k_ii)))
    except np.linalg.LinAlgError:
        pivot = 0.0
    if pivot <= _PIVOT_RTOL:
        raise ModelError(f"component '{component.name}': expected a positive definite interior stiffness K_ii "
                         "(boundary DOFs must restrain every rigid-body motion), got a Cholesky pivot "
                         f"{pivot:.1e} of its diagonal (limit {_PIVOT_RTOL:g})")
    psi = -scipy.linalg.cho_solve(chol, k[np.ix_(ii, bb)])
    if n_modes:
        basis = modal_analysis(StructuralModel(mass=m[np.ix_(ii, ii)], stiffness=k_ii), n_modes=int(n_modes),
                               method="dense")
        w, phi = basis.frequencies_rad_s.copy(), basis.shapes.copy()
    else:
        w, phi = np.zeros(0), np.zeros((ni, 0))
    t = np.zeros((ni + nb, int(n_modes) + nb))
    t[ii, :n_modes] = phi
    t[ii, n_modes:] = psi
    t[bb, n_modes:] = np.eye(nb)
    m_r, k_r = t.T @ m @ t, t.T @ k @ t
    parts = [w, phi, psi, t, 0.5 * (m_r + m_r.T), 0.5 * (k_r + k_r.T)]
    for a in parts:
        a.setflags(write=False)
    return ReducedComponent(component.name, component.interior, component.boundary, *parts)


def _interface_maps(components: Sequence[Component], interface_maps) -> tuple[np.ndarray, ...]:
    if len(interface_maps) != len(components):
        raise ConfigError("interface_maps", f"expected one map per component ({len(components)}), "
                          f"got {len(interface_maps)}", source="argument")
    maps = []
    for c, (comp, raw) in enumerate(zip(components, interface_maps)):
        mp = np.atleast_1d(np.asarray(raw))
        if (mp.shape != (len(comp.boundary),) or mp.dtype.kind not in "iu" or np.any(mp < 0)
                or np.unique(mp).size != mp.size):
            raise ConfigError(f"interface_maps[{c}]", f"expected {len(comp.boundary)} distinct non-negative "
                              f"interface indices (one per boundary DOF of '{comp.name}'), got {raw!r}",
                              source="argument")
        maps.append(mp.astype(np.int64))
    used = np.unique(np.concatenate(maps))
    if used.size != used[-1] + 1:
        missing = sorted(set(range(int(used[-1]) + 1)) - set(used.tolist()))
        raise ConfigError("interface_maps", f"expected interface indices 0..{int(used[-1])} all used, "
                          f"missing {missing[:5]}", source="argument")
    return tuple(maps)


def _check_components(components) -> tuple:
    comps = tuple(components)
    if not comps or not all(isinstance(c, Component) for c in comps):
        raise ConfigError("components", f"expected a non-empty sequence of Component, got {components!r}",
                          source="argument")
    names = [c.name for c in comps]
    if len(set(names)) != len(names):
        raise ConfigError("components", f"expected unique component names, got {names}", source="argument")
    return comps


def _full_indices(components, maps) -> tuple[list[np.ndarray], int]:
    """Global full-model index of each local DOF of each component, and the full size."""
    n_int = sum(len(c.interior) for c in components)
    out, offset = [], 0
    for comp, mp in zip(components, maps):
        idx = np.empty(comp.n_dof, dtype=np.int64)
        idx[list(comp.interior)] = offset + np.arange(len(comp.interior))
        idx[list(comp.boundary)] = n_int + mp
        offset += len(comp.interior)
        out.append(idx)
    return out, n_int + int(max(int(m.max()) for m in maps) + 1)


def assemble_components(components: Sequence[Component], interface_maps: Sequence[Sequence[int]], *,
                        description: str = "") -> StructuralModel:
    """Unreduced primal assembly of the components (the reference for the synthesis).

    Coordinates: interior DOFs of component 1, ..., component c (in local order), then
    the interface DOFs ``0..n_interface-1``; names ``"<component>.i<local index>"`` and
    ``"interface<j>"`` (1-based j).
    """
    comps = _check_components(components)
    maps = _interface_maps(comps, interface_maps)
    idx, n = _full_indices(comps, maps)
    m, k = np.zeros((n, n)), np.zeros((n, n))
    names = [f"{c.name}.i{i}" for c in comps for i in c.interior]
    names += [f"interface{j + 1}" for j in range(n - len(names))]
    for comp, ix in zip(comps, idx):
        m[np.ix_(ix, ix)] += comp.mass
        k[np.ix_(ix, ix)] += comp.stiffness
    return StructuralModel(mass=m, stiffness=k, dof_names=tuple(names),
                           description=description or f"primal assembly of {len(comps)} components")


def craig_bampton(components: Sequence[Component], interface_maps: Sequence[Sequence[int]], *,
                  n_modes, interface_names: Sequence[str] | None = None) -> ComponentModeSynthesis:
    """Craig-Bampton synthesis of components sharing interface DOFs.

    Parameters
    ----------
    components : sequence of Component (c of them, unique names)
    interface_maps : sequence of c int sequences
        ``interface_maps[c][j]`` is the global interface DOF of boundary DOF
        ``components[c].boundary[j]``; the global indices must cover ``0..n_interface-1``.
        Boundary DOFs of different components mapped to the same index are joined.
    n_modes : int or sequence of c ints
        Fixed-interface modes kept per component.
    interface_names : sequence of str, optional
        Names of the interface DOFs in the reduced model (default ``"interface1"``...).

    Returns
    -------
    ComponentModeSynthesis
    """
    comps = _check_components(components)
    maps = _interface_maps(comps, interface_maps)
    counts = [n_modes] * len(comps) if np.ndim(n_modes) == 0 else list(n_modes)
    if len(counts) != len(comps):
        raise ConfigError("n_modes", f"expected an int or one int per component ({len(comps)}), got {n_modes!r}",
                          source="argument")
    reduced = tuple(craig_bampton_component(c, n_modes=k) for c, k in zip(comps, counts))
    n_if = int(max(int(m.max()) for m in maps) + 1)
    names_if = tuple(interface_names) if interface_names is not None else tuple(
        f"interface{j + 1}" for j in range(n_if))
    if len(names_if) != n_if:
        raise ConfigError("interface_names", f"expected {n_if} names, got {len(names_if)}", source="argument")
    n_eta = sum(r.n_modes for r in reduced)
    n_red = n_eta + n_if
    full_idx, n_full = _full_indices(comps, maps)
    m, k = np.zeros((n_red, n_red)), np.zeros((n_red, n_red))
    t = np.zeros((n_full, n_red))
    t[n_full - n_if:, n_eta:] = np.eye(n_if)
    offset = 0
    for r, mp, fidx in zip(reduced, maps, full_idx):
        loc = np.concatenate([offset + np.arange(r.n_modes), n_eta + mp])
        m[np.ix_(loc, loc)] += r.mass
        k[np.ix_(loc, loc)] += r.stiffness
        rows = fidx[list(r.interior)]
        t[np.ix_(rows, loc)] = r.transformation[list(r.interior)]
        offset += r.n_modes
    names = [f"{r.name}.eta{j + 1}" for r in reduced for j in range(r.n_modes)] + list(names_if)
    model = StructuralModel(mass=m, stiffness=k, dof_names=tuple(names),
                            description=f"Craig-Bampton synthesis of {len(comps)} components, fixed-interface "
                                        f"modes {[r.n_modes for r in reduced]}, {n_if} interface DOFs")
    t.setflags(write=False)
    return ComponentModeSynthesis(model=model, components=reduced, interface_maps=maps, transformation=t)
