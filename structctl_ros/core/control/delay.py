"""Computation delay: held-input plant augmentation, delay-aware LQR and the delay margin.

With a computation delay ``theta = (d + tau) dt`` (``d`` whole periods, ``0 <= tau < 1``;
see :func:`~structctl_ros.core.control.sampled_verification.delayed_zoh`) the sampled plant
``x_{k+1} = Phi x_k + Gamma0 u_{k-d} + Gamma1 u_{k-d-1}`` is a finite-dimensional system
on the augmented state of the held inputs (q = ceil(d + tau) lags)::

    xi_k = [x_k; u_{k-1}; ...; u_{k-q}],   xi_{k+1} = Phi_a xi_k + Gamma_a u_k

The one-period delay (``d = 1, tau = 0``) is ``x_{k+1} = Phi x_k + Gamma u_{k-1}`` on
``[x_k; u_{k-1}]`` (Franklin, Powell & Workman, sec. 4.3.4). A regulator designed on
``(Phi_a, Gamma_a)`` feeds back the commands still in flight (delay-aware design); the
controller knows them exactly, being the one that computed them.

The delay margin is the largest delay for which the sampled loop stays stable: a scan over
increasing fractional delays of the loop's spectral radius, then bisection of the first
bracket where it reaches the stability bound. A loop designed for a delay ``theta_0`` is
scanned from ``theta_0`` up, and down to 0 (a delay-aware design may need its delay: less
of it can be unstable too).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import DesignError
from . import _checks as chk
from .lqr import dlqr
from .results import LqrResult
from .runtime import LinearForm
from ..sim.plants import delayed_zoh, split_delay
from .registry import loop_timing
from .sampled_verification import SampledController, controller_for, sampled_loop

__all__ = ["HeldInputPlant", "augment_held_input", "DelayAwareLqr", "delay_aware_lqr",
           "DelayMargin", "delay_margin", "design_delay_margin"]


@dataclass(frozen=True, eq=False)
class HeldInputPlant:
    """``xi_{k+1} = Phi xi_k + Gamma u_k`` with ``xi_k = [x_k; u_{k-1}; ...; u_{k-q}]``.

    Attributes
    ----------
    Phi : (n + q m, n + q m); Gamma : (n + q m, m)
    n_plant, n_inputs, n_lags : n, m, q
    delay_periods, dt_s : float
    """

    Phi: np.ndarray
    Gamma: np.ndarray
    n_plant: int
    n_inputs: int
    n_lags: int
    delay_periods: float
    dt_s: float

    @property
    def n_states(self) -> int:
        return self.n_plant + self.n_lags * self.n_inputs


def augment_held_input(A, B, dt_s: float, *, delay_periods: float = 1.0) -> HeldInputPlant:
    """Sample ``x' = A x + B u`` (ZOH, ``dt_s``) with a computation delay and augment the held inputs.

    Parameters
    ----------
    A : (n, n); B : (n, m); dt_s : float (s)
    delay_periods : float >= 0, ``d + tau``; 0 gives the plain ZOH model (no lags)

    Returns
    -------
    HeldInputPlant
    """
    A, B = chk.system(A, B)
    Phi, G0, G1, d = delayed_zoh(A, B, dt_s, delay_periods)
    n, m = B.shape
    q = int(math.ceil(delay_periods))
    N = n + q * m
    Pa = np.zeros((N, N))
    Ga = np.zeros((N, m))
    Pa[:n, :n] = Phi

    def put(lag: int, G: np.ndarray) -> None:      # G multiplies u_{k-lag}
        if lag == 0:
            Ga[:n] += G
        else:
            Pa[:n, n + (lag - 1) * m:n + lag * m] += G

    put(d, G0)
    if np.any(G1):
        put(d + 1, G1)
    if q:
        Ga[n:n + m] = np.eye(m)
        for j in range(1, q):            # u_{k-j} moves to slot j + 1
            Pa[n + j * m:n + (j + 1) * m, n + (j - 1) * m:n + j * m] = np.eye(m)
    for arr in (Pa, Ga):
        arr.setflags(write=False)
    return HeldInputPlant(Phi=Pa, Gamma=Ga, n_plant=n, n_inputs=m, n_lags=q,
                          delay_periods=float(delay_periods), dt_s=float(dt_s))


@dataclass(frozen=True, eq=False)
class DelayAwareLqr:
    """Discrete LQR on the held-input plant: ``u_k = -K_state x_k - K_held [u_{k-1}; ...; u_{k-q}]``.

    Attributes
    ----------
    K : (m, n + q m) ``[K_state, K_held]``; K_state : (m, n); K_held : (m, q m)
    result : LqrResult of the augmented DARE; plant : HeldInputPlant
    """

    K: np.ndarray
    K_state: np.ndarray
    K_held: np.ndarray
    result: LqrResult
    plant: HeldInputPlant

    def controller(self) -> SampledController:
        """The law as a :class:`SampledController` reading the measured state ``y_k = x_k``.

        Its memory holds its own past commands ``e_k = [u_{k-1}; ...; u_{k-q}]``; the plant
        of the loop must output the full state (``C = I``, ``D = 0``).
        """
        n, m, q = self.plant.n_plant, self.plant.n_inputs, self.plant.n_lags
        ne = q * m
        F = np.zeros((ne, ne))
        for j in range(1, q):
            F[j * m:(j + 1) * m, (j - 1) * m:j * m] = np.eye(m)
        Mn = np.zeros((ne, m))
        if q:
            Mn[:m] = np.eye(m)
        H = np.vstack([np.zeros((n, ne)), np.eye(ne)])
        Jy = np.vstack([np.eye(n), np.zeros((ne, n))])
        form = LinearForm(H=H, Jy=Jy, Ju=np.zeros((n + ne, m)), F=F, My=np.zeros((ne, n)),
                          Mu=np.zeros((ne, m)), Mn=Mn)
        return SampledController(form, self.K,
                                 description=f"delay-aware LQR ({self.plant.delay_periods:g} period "
                                             f"delay, measured state + {q} held command(s))")


def delay_aware_lqr(A, B, dt_s: float, Q, R, *, delay_periods: float = 1.0,
                    held_weight: float = 0.0) -> DelayAwareLqr:
    """Discrete LQR (``lqr.dlqr``) on the held-input plant of ``x' = A x + B u``.

    Parameters
    ----------
    A : (n, n); B : (n, m); dt_s : float (s)
    Q : (n, n) PSD weight on ``x_k`` (scalar / (n,) accepted); R : (m, m) PD weight on ``u_k``
    delay_periods : float >= 0, the delay the design compensates
    held_weight : float >= 0, weight on the held commands (0: the cost is the plant's)

    Returns
    -------
    DelayAwareLqr
    """
    A, B = chk.system(A, B)
    n, m = B.shape
    if not (np.isfinite(held_weight) and held_weight >= 0):
        raise DesignError(f"held_weight: expected a finite value >= 0, got {held_weight!r}")
    plant = augment_held_input(A, B, dt_s, delay_periods=delay_periods)
    ns = plant.n_states
    Qa = np.zeros((ns, ns))
    Qa[:n, :n] = chk.weight("Q", Q, n)
    Qa[n:, n:] = held_weight * np.eye(ns - n)
    res = dlqr(plant.Phi, plant.Gamma, Qa, R)
    return DelayAwareLqr(K=res.K, K_state=res.K[:, :n], K_held=res.K[:, n:], result=res, plant=plant)


@dataclass(frozen=True, eq=False)
class DelayMargin:
    """Largest computation delay keeping the sampled loop stable.

    Attributes
    ----------
    margin_periods : float, largest delay verified stable, scanning up from ``start_periods``
        (lower end of the final bracket); ``inf`` if none of the scanned delays up to
        ``max_periods`` is unstable; ``start_periods`` if the loop is unstable there
    margin_s : float, ``margin_periods * dt_s``
    bracket_periods : (2,) the final bracket ``[stable, unstable]`` (``[max, inf]`` if unbounded)
    bounded : bool, an unstable delay was found within ``max_periods``
    stable_at_zero : bool; radius_at_zero : float, the loop without delay
    scan_periods, scan_radius : (k,) the delays scanned upwards and their spectral radii
    stability_bound : float, ``exp(-stability_tol dt)``: stable means radius below it
    dt_s : float; n_evaluations : int
    start_periods : float, the delay the loop was made for (where the scans start)
    lower_periods : float, smallest delay verified stable scanning down from ``start_periods``
        (0 if stable down to no delay)
    stable_at_start : bool
    """

    margin_periods: float
    margin_s: float
    bracket_periods: np.ndarray
    bounded: bool
    stable_at_zero: bool
    radius_at_zero: float
    scan_periods: np.ndarray
    scan_radius: np.ndarray
    stability_bound: float
    dt_s: float
    n_evaluations: int
    start_periods: float = 0.0
    lower_periods: float = 0.0
    stable_at_start: bool = True


def _crossing(radius, grid: np.ndarray, bound: float, tol: float) -> tuple[list[float], float | None, float | None]:
    """Radii along ``grid`` (starting at a stable delay) up to the first ``>= bound``, and the
    bracket ``(stable, unstable)`` of that crossing narrowed to ``tol`` (None, None without one)."""
    radii: list[float] = []
    for theta in grid:
        radii.append(radius(float(theta)))
        if radii[-1] >= bound:
            if len(radii) == 1:
                return radii, None, float(theta)
            good, bad = _narrow(radius, bound, tol, float(grid[len(radii) - 2]), radii[-2] - bound,
                                float(theta), radii[-1] - bound)
            return radii, good, bad
    return radii, None, None


def _narrow(radius, bound: float, tol: float, good: float, f_good: float, bad: float,
            f_bad: float) -> tuple[float, float]:
    """The bracket ``(good, bad)`` (``radius(good) < bound <= radius(bad)``) narrowed to ``tol``.

    Safeguarded false position (the Illinois variant, Dowell & Jarratt 1971): the next delay is
    where the line through the bracket's ends crosses the bound, kept at least ``tol / 2``
    inside the bracket, so that a crossing the line locates to within ``tol`` is closed by the
    next evaluation; a step that fails to halve the bracket makes the next one a bisection.
    The spectral radius is continuous in the delay, so a few evaluations replace bisection's
    ``log2(width / tol)``; each is an eigenvalue problem of the whole loop.
    """
    side = 0
    bisect = False
    while bad - good > tol:
        width = bad - good
        if bisect:      # f_good < 0 <= f_bad throughout: the secant below is always defined
            theta = 0.5 * (good + bad)
        else:
            theta = good + width * (-f_good) / (f_bad - f_good)
            theta = min(max(theta, good + 0.5 * tol), bad - 0.5 * tol)
        f = radius(theta) - bound
        if f < 0:
            good, f_good = theta, f
            f_bad = 0.5 * f_bad if side == -1 else f_bad    # the unstable end kept twice: halve it
            side = -1
        else:
            bad, f_bad = theta, f
            f_good = 0.5 * f_good if side == 1 else f_good
            side = 1
        bisect = not bisect and bad - good > 0.5 * width
    return good, bad


def delay_margin(plant, controller: SampledController, dt_s: float, *, start_periods: float = 0.0,
                 max_periods: float | None = None, scan_step_periods: float = 0.05, tol_periods: float = 1e-6,
                 stability_tol: float = 0.0, start_radius: float | None = None) -> DelayMargin:
    """Delay margin of ``controller`` on ``plant`` (StateSpaceModel) sampled at ``dt_s``.

    Scans ``theta = start, start + h, ...`` (``h = scan_step_periods``) up to ``max_periods``
    (default ``start + 10``) and narrows the first interval whose upper end has spectral radius
    ``>= exp(-stability_tol dt)`` down to ``tol_periods``; then the same downwards to 0 for
    ``lower_periods``. A scan cannot see an unstable window narrower than ``h``.
    ``start_radius``: the loop's spectral radius at ``start_periods`` when already computed (a
    verification of the same loop), which saves that eigenvalue problem.

    Returns
    -------
    DelayMargin
    """
    top = start_periods + 10.0 if max_periods is None else max_periods
    for name, value in (("scan_step_periods", scan_step_periods), ("tol_periods", tol_periods)):
        if not (np.isfinite(value) and value > 0):
            raise DesignError(f"{name}: expected a finite value > 0, got {value!r}")
    if not (np.isfinite(start_periods) and start_periods >= 0):
        raise DesignError(f"start_periods: expected a finite delay >= 0, got {start_periods!r}")
    if not (np.isfinite(top) and top > start_periods):
        raise DesignError(f"max_periods: expected a finite value > start_periods = {start_periods:g}, got {top!r}")
    if not (np.isfinite(stability_tol) and stability_tol >= 0):
        raise DesignError(f"stability_tol: expected a finite value >= 0 (1/s), got {stability_tol!r}")
    bound = math.exp(-stability_tol * dt_s)
    count = 0
    splits: dict[float, tuple] = {}     # the ZOH split depends on the fraction of the delay only

    def radius(theta: float) -> float:
        nonlocal count
        count += 1
        if start_radius is not None and theta == start_periods:
            return float(start_radius)
        d, tau = split_delay(theta)
        key = round(tau, 12)
        if key not in splits:
            splits[key] = delayed_zoh(plant.A, plant.B, dt_s, tau)[:3]
        return sampled_loop(plant, controller, dt_s, delay_periods=theta, zoh=(*splits[key], d)).spectral_radius

    span = top - start_periods
    up = start_periods + np.arange(int(math.ceil(span / scan_step_periods)) + 1) * scan_step_periods
    up[-1] = min(up[-1], top)
    scanned, good, bad = _crossing(radius, up, bound, tol_periods)
    stable_at_start = scanned[0] < bound
    if bad is None:
        margin, bracket, bounded = math.inf, (float(up[-1]), math.inf), False
    elif good is None:
        margin, bracket, bounded = float(start_periods), (float(start_periods),) * 2, True
    else:
        margin, bracket, bounded = good, (good, bad), True
    lower = float(start_periods)
    if stable_at_start and start_periods > 0:
        down = start_periods - np.arange(int(math.ceil(start_periods / scan_step_periods)) + 1) * scan_step_periods
        down[-1] = max(down[-1], 0.0)
        _, low_good, low_bad = _crossing(radius, down, bound, tol_periods)
        lower = 0.0 if low_bad is None else float(low_good)
    r0 = scanned[0] if start_periods == 0 else radius(0.0)
    scan_p = up[:len(scanned)].copy()
    scan_r = np.array(scanned)
    for arr in (scan_p, scan_r):
        arr.setflags(write=False)
    return DelayMargin(margin_periods=margin, margin_s=margin * dt_s, bracket_periods=np.array(bracket),
                       bounded=bounded, stable_at_zero=r0 < bound, radius_at_zero=r0,
                       scan_periods=scan_p, scan_radius=scan_r, stability_bound=bound,
                       dt_s=float(dt_s), n_evaluations=count, start_periods=float(start_periods),
                       lower_periods=lower, stable_at_start=bool(stable_at_start))


def design_delay_margin(plant, design, *, law: str | None = None, max_periods: float | None = None,
                        scan_step_periods: float = 0.05, tol_periods: float = 1e-6,
                        stability_tol: float = 0.0, start_radius: float | None = None) -> DelayMargin:
    """:func:`delay_margin` of ``design`` (law ``law`` or default) as the runtime executes it on
    ``plant``, scanned from the delay the design was made for (``registry.loop_timing``)."""
    return delay_margin(plant, controller_for(design, law), design.dt_s,
                        start_periods=loop_timing(design)[0], max_periods=max_periods,
                        scan_step_periods=scan_step_periods, tol_periods=tol_periods,
                        stability_tol=stability_tol, start_radius=start_radius)
