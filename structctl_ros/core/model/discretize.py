"""Exact zero-order-hold discretization and the state transition matrix.

For ``x' = A x + B u + E w`` with ``u`` and ``w`` held constant over each sample
interval ``dt`` (ZOH), the sampled state obeys exactly
``x_{k+1} = Ad x_k + Bd u_k + Ed w_k`` with ``Ad = e^{A dt}`` and
``[Bd Ed] = int_0^dt e^{A s} ds [B E]``; both come from one matrix exponential of the
augmented matrix ``[[A, B, E], [0, 0, 0]] dt`` (Meirovitch 1990, sec. 3.x).
:func:`delayed_zoh` samples a plant whose input arrives a (fractional) number of periods
late, the computation delay of the loop as executed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
import scipy.linalg

from ..errors import ConfigError, DesignError, ModelError
from .statespace import StateSpaceBase, StateSpaceModel, dynamics_fields

__all__ = ["DiscreteStateSpace", "discretize_zoh", "transition_matrix", "zoh_matrices", "delayed_zoh",
           "split_delay", "discretize_noise_van_loan", "modal_damping_is_diagonal", "uncoupled_modal_dynamics",
           "modal_block_zoh",
           "MODAL_COUPLING_RTOL"]

#: relative tolerance for "the modes are uncoupled": largest off-diagonal entry of the modal
#: stiffness and damping blocks over the largest entry of the lower half of ``A``
MODAL_COUPLING_RTOL = 1e-12

#: :func:`zoh_matrices` samples an uncoupled modal ``A`` (:func:`uncoupled_modal_dynamics`) of at
#: least this many states mode by mode (O(n) instead of the O(n^3) augmented exponential; equal
#: to it within the coupling tolerance); smaller models keep the one augmented exponential
MODAL_ZOH_MIN_STATES = 64


@dataclass(frozen=True, eq=False)
class DiscreteStateSpace(StateSpaceBase, dynamics_fields("Ad", "Bd", "Ed")):
    """Sampled model ``x_{k+1} = Ad x_k + Bd u_k + Ed w_k``, ``y_k = C x_k + D u + F w_k``.

    Attributes
    ----------
    Ad : (ns, ns) ndarray
    Bd : (ns, m) ndarray
    Ed : (ns, nw) ndarray
    C, D, F, state_names, input_names, disturbance_names, output_names, coordinates, basis
        As in :class:`~.statespace.StateSpaceBase`.
    dt_s : float
        Sample interval (keyword-only).
    continuous : StateSpaceModel or None
        The model this was sampled from.
    method : str
        ``"expm"`` (augmented exponential) or ``"modal"`` (per-mode 2x2 blocks).
    """

    _LABEL: ClassVar[str] = "discrete state space"

    dt_s: float = field(kw_only=True)
    continuous: object = None
    method: str = "expm"

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "dt_s", _check_dt(self.dt_s))


def _check_dt(dt_s) -> float:
    if isinstance(dt_s, bool) or not isinstance(dt_s, (int, float, np.floating, np.integer)) \
            or not np.isfinite(dt_s) or dt_s <= 0:
        raise ConfigError("dt_s", f"expected a positive finite sample interval in s, got {dt_s!r}",
                          source="argument")
    return float(dt_s)


def _square(A, name: str = "A") -> np.ndarray:
    arr = np.asarray(A, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[0] != arr.shape[1]:
        raise ModelError(f"{name}: expected a square (ns, ns) matrix, got shape {arr.shape}")
    return arr


def transition_matrix(A, t_s: float) -> np.ndarray:
    """State transition matrix ``Phi(t) = e^{A t}``.

    Parameters
    ----------
    A : (ns, ns) array_like
    t_s : float
        Time (any sign).

    Returns
    -------
    (ns, ns) ndarray
    """
    arr = _square(A)
    t = float(t_s)
    if not np.isfinite(t):
        raise ConfigError("t_s", f"expected a finite time in s, got {t_s!r}", source="argument")
    return scipy.linalg.expm(arr * t)


def zoh_matrices(A, B, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """``(e^{A dt}, int_0^dt e^{A s} ds B)`` from one augmented matrix exponential.

    Parameters
    ----------
    A : (ns, ns) array_like
    B : (ns, k) array_like

    Returns
    -------
    Ad : (ns, ns) ndarray
    Bd : (ns, k) ndarray
    """
    arr = _square(A)
    b = np.asarray(B, dtype=np.float64).reshape(arr.shape[0], -1)
    ns, k = b.shape
    if ns >= MODAL_ZOH_MIN_STATES:
        pairs = _uncoupled_pairs(arr, b)
        if pairs is not None:
            return _pairwise_zoh(*pairs, b[ns // 2:], _check_dt(dt_s))
    aug = np.zeros((ns + k, ns + k))
    aug[:ns, :ns] = arr
    aug[:ns, ns:] = b
    ex = scipy.linalg.expm(aug * _check_dt(dt_s))
    return ex[:ns, :ns], ex[:ns, ns:]


def split_delay(delay_periods: float) -> tuple[int, float]:
    """``(d, tau)`` with ``delay_periods = d + tau``, ``d`` integer, ``0 <= tau < 1``.

    Raises
    ------
    DesignError
        ``delay_periods`` is not a finite number >= 0.
    """
    if isinstance(delay_periods, bool) or not isinstance(delay_periods, (int, float, np.integer, np.floating)) \
            or not np.isfinite(delay_periods) or delay_periods < 0:
        raise DesignError(f"delay_periods: expected a finite delay >= 0 (in sample periods), got "
                          f"{delay_periods!r}")
    d = int(math.floor(delay_periods))
    return d, float(delay_periods) - d


def delayed_zoh(A, B, dt_s: float, delay_periods: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """ZOH of ``x' = A x + B u`` with the input delayed by ``delay_periods`` sample periods.

    ``x_{k+1} = Phi x_k + Gamma0 u_{k-d} + Gamma1 u_{k-d-1}`` with::

        Gamma0 = int_0^{(1 - tau) dt} e^{A s} ds B
        Gamma1 = e^{A (1 - tau) dt} int_0^{tau dt} e^{A s} ds B

    (Franklin, Powell & Workman, *Digital Control of Dynamic Systems*, sec. 4.3.4).

    Parameters
    ----------
    A : (n, n); B : (n, m); dt_s : sample period (s); delay_periods : ``d + tau >= 0``

    Returns
    -------
    Phi : (n, n) ``e^{A dt}``
    Gamma0 : (n, m) multiplies ``u_{k-d}`` (acting over the last ``(1 - tau) dt``)
    Gamma1 : (n, m) multiplies ``u_{k-d-1}`` (acting over the first ``tau dt``; zero if tau = 0)
    d : int, the whole periods of the delay
    """
    d, tau = split_delay(delay_periods)
    if tau == 0.0:
        Phi, Gamma = zoh_matrices(A, B, dt_s)
        return Phi, Gamma, np.zeros_like(Gamma), d
    Phi_late, Gamma0 = zoh_matrices(A, B, (1.0 - tau) * dt_s)
    Phi_early, Gamma_early = zoh_matrices(A, B, tau * dt_s)
    return Phi_late @ Phi_early, Gamma0, Phi_late @ Gamma_early, d


def uncoupled_modal_dynamics(A, *, rtol: float = MODAL_COUPLING_RTOL) -> tuple[np.ndarray | None, float]:
    """Modal dynamics ``A = [[0, I], [-S, -Z]]`` (n = 2r states ``[eta; eta']``) with the modes
    uncoupled: ``S`` and ``Z`` made diagonal, if their off-diagonal entries are roundoff.

    Parameters
    ----------
    A : (n, n) array_like
    rtol : accepted ``max |off-diagonal entry of S, Z| / max |A[r:]|``

    Returns
    -------
    A_uncoupled : (n, n) ndarray, ``A`` with those entries set to 0; None when ``A`` is not of
        that form (odd n, upper half not exactly ``[0, I]``) or its modes are coupled beyond ``rtol``
    coupling : float, ``max |off-diagonal entry| / max |A[r:]|`` (inf when not of that form)
    """
    arr = _square(A)
    n = arr.shape[0]
    r = n // 2
    if n % 2 or not (np.array_equal(arr[:r, :r], np.zeros((r, r))) and np.array_equal(arr[:r, r:], np.eye(r))):
        return None, math.inf
    lower = arr[r:]
    diagonal = np.hstack([np.diag(np.diag(lower[:, :r])), np.diag(np.diag(lower[:, r:]))])
    off = float(np.max(np.abs(lower - diagonal), initial=0.0))
    scale = max(float(np.max(np.abs(lower))) if lower.size else 0.0, np.finfo(float).tiny)
    if off > rtol * scale:
        return None, off / scale
    out = arr.copy()
    out[r:] = diagonal
    return out, off / scale


def modal_damping_is_diagonal(ss: StateSpaceModel) -> bool:
    """True if ``ss`` is modal with ``A = [[0, I], [-diag, -diag]]`` (uncoupled modes, within
    :data:`MODAL_COUPLING_RTOL`: :func:`uncoupled_modal_dynamics`)."""
    return ss.coordinates == "modal" and uncoupled_modal_dynamics(ss.A)[0] is not None


def _uncoupled_pairs(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """``(stiffness (r,), damping (r,))`` when ``A = [[0, I], [-diag, -diag]]`` with the modes
    uncoupled (:func:`uncoupled_modal_dynamics`) and the inputs enter the velocity rows only
    (``B[:r] = 0``); else None."""
    r = A.shape[0] // 2
    if np.any(B[:r]):
        return None
    uncoupled, _ = uncoupled_modal_dynamics(A)
    if uncoupled is None:
        return None
    idx = np.arange(r)
    return -uncoupled[r + idx, idx], -uncoupled[r + idx, r + idx]


def _mode_exponentials(stiff: np.ndarray, damp: np.ndarray, dt: float) -> np.ndarray:
    """(r, 3, 3) exponentials ``expm([[0, 1, 0], [-stiff, -damp, 1], [0, 0, 0]] dt)``, batched:
    the ZOH of each mode (``[:, :2, :2]``) and its response to a unit force (``[:, :2, 2]``)."""
    blocks = np.zeros((stiff.size, 3, 3))
    blocks[:, 0, 1] = 1.0
    blocks[:, 1, 0] = -stiff
    blocks[:, 1, 1] = -damp
    blocks[:, 1, 2] = 1.0
    return scipy.linalg.expm(blocks * dt)


def modal_block_zoh(stiffness, damping, dt_s: float, *,
                    delay_periods: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """:func:`delayed_zoh` of uncoupled modes ``eta'' + damping eta' + stiffness eta = f``, mode by
    mode: ``[eta_k+1; eta'_k+1] = Phi [eta_k; eta'_k] + gamma0 f_{k-d} + gamma1 f_{k-d-1}``.

    Parameters
    ----------
    stiffness, damping : (r,) the modal ``omega^2`` and ``2 zeta omega``
    dt_s : sample period (s); delay_periods : ``d + tau >= 0``

    Returns
    -------
    Phi : (r, 2, 2); gamma0, gamma1 : (r, 2) per unit modal force; d : int
    """
    stiff = np.asarray(stiffness, dtype=float).ravel()
    damp = np.asarray(damping, dtype=float).ravel()
    dt = _check_dt(dt_s)
    d, tau = split_delay(delay_periods)
    late = _mode_exponentials(stiff, damp, (1.0 - tau) * dt)
    if tau == 0.0:
        return late[:, :2, :2], late[:, :2, 2], np.zeros((stiff.size, 2)), d
    early = _mode_exponentials(stiff, damp, tau * dt)
    Phi_late = late[:, :2, :2]
    return (Phi_late @ early[:, :2, :2], late[:, :2, 2],
            np.einsum("kij,kj->ki", Phi_late, early[:, :2, 2]), d)


def _pairwise_zoh(stiff: np.ndarray, damp: np.ndarray, inputs: np.ndarray,
                  dt: float) -> tuple[np.ndarray, np.ndarray]:
    """ZOH of uncoupled modes ``eta_i'' + damp_i eta_i' + stiff_i eta_i = inputs_i . u``.

    Mode i's input matrix is ``gamma_i (2,) outer inputs_i`` (its inputs enter the velocity
    equation only; :func:`_mode_exponentials`). O(r) for ``[eta; eta']`` states.

    Returns
    -------
    Ad : (2r, 2r); Bd : (2r, k) for ``inputs`` (r, k)
    """
    r = stiff.size
    idx = np.arange(r)
    ex = _mode_exponentials(stiff, damp, dt)
    Ad = np.zeros((2 * r, 2 * r))
    Ad[idx, idx] = ex[:, 0, 0]
    Ad[idx, r + idx] = ex[:, 0, 1]
    Ad[r + idx, idx] = ex[:, 1, 0]
    Ad[r + idx, r + idx] = ex[:, 1, 1]
    return Ad, np.vstack([ex[:, 0, 2, None] * inputs, ex[:, 1, 2, None] * inputs])


def _modal_zoh(ss: StateSpaceModel, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-mode ZOH of a modal model with diagonal modal damping: ``(Ad, [Bd Ed])``, O(r)."""
    r = ss.n_states // 2
    if np.any(ss.B[:r]) or np.any(ss.E[:r]):
        raise ModelError("modal state space: expected zero input rows for the eta block (B[:r], E[:r])")
    idx = np.arange(r)
    return _pairwise_zoh(-ss.A[r + idx, idx], -ss.A[r + idx, r + idx], np.hstack([ss.B, ss.E])[r:], dt)


def discretize_zoh(ss: StateSpaceModel, dt_s: float, *, method: str = "auto") -> DiscreteStateSpace:
    """Exact ZOH sampling of ``ss`` at interval ``dt_s`` (both ``u`` and ``w`` held).

    Parameters
    ----------
    ss : StateSpaceModel
        ns states, m inputs, nw disturbances.
    dt_s : float
    method : {"auto", "expm", "modal"}
        ``"auto"`` uses per-mode 2x2 closed-form blocks (O(r)) when ``ss`` is modal with
        diagonal modal damping, else the augmented exponential of
        ``[[A, B, E], [0, 0, 0]] dt`` (O(ns^3)).

    Returns
    -------
    DiscreteStateSpace
        Ad (ns, ns), Bd (ns, m), Ed (ns, nw); C, D, F copied from ``ss``.
    """
    dt = _check_dt(dt_s)
    if method not in ("auto", "expm", "modal"):
        raise ConfigError("method", f"expected 'auto', 'expm' or 'modal', got {method!r}", source="argument")
    diagonal = modal_damping_is_diagonal(ss)
    if method == "modal" and not diagonal:
        raise ConfigError("method", "'modal' needs a modal model with diagonal modal damping, "
                                    f"got coordinates={ss.coordinates!r} with coupled modes", source="argument")
    use_modal = diagonal if method == "auto" else method == "modal"
    if use_modal:
        Ad, BEd = _modal_zoh(ss, dt)
    else:
        Ad, BEd = zoh_matrices(ss.A, np.hstack([ss.B, ss.E]), dt)
    m = ss.n_inputs
    return DiscreteStateSpace(
        Ad=Ad, Bd=BEd[:, :m], Ed=BEd[:, m:], C=ss.C, D=ss.D, F=ss.F, dt_s=dt,
        state_names=ss.state_names, input_names=ss.input_names, disturbance_names=ss.disturbance_names,
        output_names=ss.output_names, coordinates=ss.coordinates, basis=ss.basis, continuous=ss,
        method="modal" if use_modal else "expm",
    )


def discretize_noise_van_loan(A, G, Qc, dt_s: float) -> np.ndarray:
    """Discrete process-noise covariance by Van Loan's method (1978).

    For ``x' = A x + G w`` with white ``w`` of intensity ``Qc``
    (``E[w(t) w(s)^T] = Qc delta(t - s)``) the sampled noise has covariance
    ``Qd = int_0^dt e^{A s} G Qc G^T e^{A^T s} ds``.

    Parameters
    ----------
    A : (ns, ns) array_like
    G : (ns, q) array_like
    Qc : (q, q) array_like, symmetric PSD
    dt_s : float

    Returns
    -------
    (ns, ns) ndarray, symmetric
    """
    a = _square(A)
    ns = a.shape[0]
    g = np.asarray(G, dtype=np.float64).reshape(ns, -1)
    q = np.atleast_2d(np.asarray(Qc, dtype=np.float64))
    if q.shape != (g.shape[1], g.shape[1]):
        raise ConfigError("Qc", f"expected shape ({g.shape[1]}, {g.shape[1]}) to match G, got {q.shape}",
                          source="argument")
    dt = _check_dt(dt_s)
    # Van Loan's block exponential contains e^{-A dt}, which overflows for stiff, heavily
    # damped modes (e.g. Rayleigh-damped high beam modes with |lambda| dt >> 700). Then
    # evaluate it on a short step h = dt / 2^k (||A|| h <= VAN_LOAN_MAX_NORM) and double
    # exactly: Qd(2h) = Qd(h) + Phi(h) Qd(h) Phi(h)^T, Phi(2h) = Phi(h)^2.
    norm = float(np.linalg.norm(a, 1)) * dt
    doublings = 0 if norm <= VAN_LOAN_MAX_NORM else int(np.ceil(np.log2(norm / VAN_LOAN_MAX_NORM)))
    h = dt / 2.0**doublings
    big = np.zeros((2 * ns, 2 * ns))
    big[:ns, :ns] = -a
    big[:ns, ns:] = g @ q @ g.T
    big[ns:, ns:] = a.T
    ex = scipy.linalg.expm(big * h)
    phi = ex[ns:, ns:].T
    qd = phi @ ex[:ns, ns:]
    for _ in range(doublings):
        qd = qd + phi @ qd @ phi.T
        phi = phi @ phi
    return 0.5 * (qd + qd.T)


#: Largest ||A||_1 * h for which Van Loan's block exponential is evaluated directly.
VAN_LOAN_MAX_NORM = 8.0
