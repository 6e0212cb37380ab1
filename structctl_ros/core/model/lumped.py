"""Lumped-parameter models: explicit M/C/K, spring-mass chains, shear buildings.

Meirovitch (1990) sec. 2.7 (Fig. 2.4 two-DOF system) and sec. 4.x (n-DOF chains).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from ..errors import ConfigError
from .structure import StructuralModel

__all__ = ["lumped_model", "spring_mass_chain", "shear_building", "chain_matrix"]


def lumped_model(M, K, C=None, dof_names: Sequence[str] | None = None, *, description: str = "") -> StructuralModel:
    """Model from explicit matrices.

    Parameters
    ----------
    M, K : (n, n) array_like or sparse
        Mass (SPD) and stiffness (PSD) matrices.
    C : (n, n) array_like or sparse, optional
        Damping (PSD); zero if omitted.
    dof_names : sequence of str, optional
        Length n; defaults to ``"q1".."qn"``.
    """
    return StructuralModel(mass=M, stiffness=K, damping=C, dof_names=tuple(dof_names or ()),
                           description=description or "explicit lumped model")


def _positive_vector(values, name: str, *, allow_zero: bool = False) -> np.ndarray:
    try:
        arr = np.atleast_1d(np.asarray(values, dtype=np.float64))
    except (TypeError, ValueError):
        raise ConfigError(name, f"expected a sequence of numbers, got {values!r}", source="argument") from None
    if arr.ndim != 1 or arr.size == 0:
        raise ConfigError(name, f"expected a non-empty 1-D sequence, got shape {arr.shape}", source="argument")
    bad = ~np.isfinite(arr) | ((arr < 0) if allow_zero else (arr <= 0))
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        kind = "non-negative" if allow_zero else "positive"
        raise ConfigError(f"{name}[{i}]", f"expected a {kind} finite value, got {arr[i]!r}", source="argument")
    return arr


def chain_matrix(n: int, values: np.ndarray, *, fixed_left: bool, fixed_right: bool) -> np.ndarray:
    """Assemble the (n, n) matrix of springs (or dashpots) along a chain of n masses.

    ``values`` are ordered left to right: [ground-m1 if fixed_left], m1-m2, ...,
    m(n-1)-mn, [mn-ground if fixed_right].
    """
    mat = np.zeros((n, n))
    nodes = list(range(n))
    left = [-1] + nodes if fixed_left else nodes
    pairs = list(zip(left[:-1], left[1:]))
    if fixed_right:
        pairs.append((n - 1, -1))
    for (i, j), v in zip(pairs, values):
        for a in (i, j):
            if a >= 0:
                mat[a, a] += v
        if i >= 0 and j >= 0:
            mat[i, j] -= v
            mat[j, i] -= v
    return mat


def spring_mass_chain(masses_kg, stiffnesses_n_m, *, dampers_n_s_m=None, fixed_left: bool = True,
                      fixed_right: bool = False, dof_prefix: str = "m") -> StructuralModel:
    """Chain of n point masses joined by springs (and optional dashpots).

    For ``n = 2`` with ``fixed_left=True`` this is Meirovitch's Fig. 2.4 system:
    ``k1`` ground-m1, ``k2`` m1-m2, giving ``K = [[k1+k2, -k2], [-k2, k2]]``.

    Parameters
    ----------
    masses_kg : (n,) array_like, positive
    stiffnesses_n_m : (n - 1 + fixed_left + fixed_right,) array_like, positive
        Ordered left to right (ground-m1 first when ``fixed_left``).
    dampers_n_s_m : same length as ``stiffnesses_n_m``, optional, non-negative
    fixed_left, fixed_right : bool
        Whether the chain is attached to ground at either end. A chain fixed at neither
        end has a rigid-body mode (w = 0).
    dof_prefix : str
        DOF names are ``f"{dof_prefix}{i}"``, i = 1..n.
    """
    m = _positive_vector(masses_kg, "masses_kg")
    n = m.size
    n_springs = n - 1 + int(bool(fixed_left)) + int(bool(fixed_right))
    k = _positive_vector(stiffnesses_n_m, "stiffnesses_n_m")
    if k.size != n_springs:
        raise ConfigError("stiffnesses_n_m", f"expected {n_springs} values for {n} masses "
                          f"(fixed_left={fixed_left}, fixed_right={fixed_right}), got {k.size}", source="argument")
    if n_springs == 0:
        raise ConfigError("stiffnesses_n_m", "expected at least one spring, got none", source="argument")
    kmat = chain_matrix(n, k, fixed_left=fixed_left, fixed_right=fixed_right)
    cmat = None
    if dampers_n_s_m is not None:
        c = _positive_vector(dampers_n_s_m, "dampers_n_s_m", allow_zero=True)
        if c.size != n_springs:
            raise ConfigError("dampers_n_s_m", f"expected {n_springs} values (one per spring), got {c.size}",
                              source="argument")
        cmat = chain_matrix(n, c, fixed_left=fixed_left, fixed_right=fixed_right)
    return StructuralModel(mass=np.diag(m), stiffness=kmat, damping=cmat,
                           dof_names=tuple(f"{dof_prefix}{i + 1}" for i in range(n)),
                           description=f"spring-mass chain, {n} masses")


def shear_building(floor_masses_kg, story_stiffnesses_n_m, *, story_damping_n_s_m=None) -> StructuralModel:
    """n-story shear building (floor i joined to floor i-1 by story i; floor 0 = ground).

    Parameters
    ----------
    floor_masses_kg : (n,) array_like
        Floor 1 (at the ground story) first.
    story_stiffnesses_n_m : (n,) array_like
        Story i lateral stiffness, story 1 connects the ground to floor 1.
    story_damping_n_s_m : (n,) array_like, optional

    Returns
    -------
    StructuralModel
        DOFs ``"floor1".."floorN"`` (lateral floor displacement relative to the ground).
        For uniform m, k: ``w_j = 2 sqrt(k/m) sin((2j-1) pi / (2 (2n+1)))``.
    """
    m = _positive_vector(floor_masses_kg, "floor_masses_kg")
    k = _positive_vector(story_stiffnesses_n_m, "story_stiffnesses_n_m")
    if k.size != m.size:
        raise ConfigError("story_stiffnesses_n_m", f"expected {m.size} values (one per story), got {k.size}",
                          source="argument")
    if story_damping_n_s_m is not None:
        c = _positive_vector(story_damping_n_s_m, "story_damping_n_s_m", allow_zero=True)
        if c.size != m.size:
            raise ConfigError("story_damping_n_s_m", f"expected {m.size} values (one per story), got {c.size}",
                              source="argument")
    model = spring_mass_chain(m, k, dampers_n_s_m=story_damping_n_s_m, fixed_left=True, fixed_right=False,
                              dof_prefix="floor")
    return StructuralModel(mass=model.mass, stiffness=model.stiffness, damping=model.damping,
                           dof_names=model.dof_names, description=f"{m.size}-story shear building")
