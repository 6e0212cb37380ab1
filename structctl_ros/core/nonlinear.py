"""Fixed-step integration of nonlinear equations of motion at a plant rate.

The integrators advance ``x' = f(x, u, w)`` over one sample ``dt`` with ``u`` and ``w`` held
(zero-order hold, the sampling convention of :mod:`structctl_ros.core.sim.plants`):

* ``"rk4"``: classic 4th-order Runge-Kutta, explicit. Accurate and cheap for non-stiff
  models; stable only while ``|lambda| dt`` stays inside its stability region
  (about 2.8 on the imaginary axis).
* ``"implicit_midpoint"``: ``x+ = x + dt f((x + x+)/2)``, 2nd order, A-stable and symmetric;
  for a linear undamped system it preserves the energy exactly (a Cayley transform), so a
  stiff spring far beyond the RK4 limit is still integrated stably.
* ``"trapezoidal"``: ``x+ = x + dt/2 (f(x) + f(x+))``, 2nd order, A-stable.
* ``"auto"``: ``"rk4"`` if ``rho(df/dx) dt <= 1`` at the initial state, else ``"implicit_midpoint"``.

The implicit methods solve their stage equation by Newton's method with the exact
Jacobian ``df/dx`` of :meth:`NumericDynamics.state_jacobian` (or a finite-difference
Jacobian for a plain callable), to a relative tolerance ``newton_tol``.
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np

from .errors import ConfigError, SimulationError
from .lagrange import EquationsOfMotion, NumericDynamics
from .sim.plants import PlantStepper

__all__ = ["METHODS", "rk4_step", "implicit_midpoint_step", "trapezoidal_step",
           "finite_difference_jacobian", "choose_method", "NonlinearPlant", "simulate_nonlinear"]

METHODS = ("rk4", "implicit_midpoint", "trapezoidal", "auto")
Rhs = Callable[..., np.ndarray]


def rk4_step(f: Rhs, x: np.ndarray, dt: float, *args) -> np.ndarray:
    """One classic Runge-Kutta step of ``x' = f(x, *args)`` (args held)."""
    k1 = f(x, *args)
    k2 = f(x + 0.5 * dt * k1, *args)
    k3 = f(x + 0.5 * dt * k2, *args)
    k4 = f(x + dt * k3, *args)
    return x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def finite_difference_jacobian(f: Rhs, x: np.ndarray, *args) -> np.ndarray:
    """Central-difference ``df/dx`` (ns, ns), step ``eps^(1/3) (1 + |x_i|)``."""
    x = np.asarray(x, dtype=np.float64)
    jac = np.empty((x.size, x.size))
    for i in range(x.size):
        h = np.cbrt(np.finfo(float).eps) * (1.0 + abs(x[i]))
        e = np.zeros_like(x)
        e[i] = h
        jac[:, i] = (f(x + e, *args) - f(x - e, *args)) / (2.0 * h)
    return jac


def _newton(residual, jac_of, z: np.ndarray, tol: float, max_iter: int, what: str) -> np.ndarray:
    eye = np.eye(z.size)
    for _ in range(max_iter):
        dz = np.linalg.solve(eye - jac_of(z), -residual(z))
        z = z + dz
        if not np.all(np.isfinite(z)):
            break
        if np.max(np.abs(dz)) <= tol * (1.0 + np.max(np.abs(z))):
            return z
    raise SimulationError(f"{what}: Newton iteration did not converge in {max_iter} iterations "
                          f"(last correction {np.max(np.abs(dz)):.3e}); reduce dt_s")


def implicit_midpoint_step(f: Rhs, x: np.ndarray, dt: float, *args, jacobian: Rhs | None = None,
                           tol: float = 1e-12, max_iter: int = 20) -> np.ndarray:
    """One implicit-midpoint step ``x+ = x + dt f((x + x+)/2, *args)`` (Newton).

    Parameters
    ----------
    jacobian : callable ``(x, *args) -> (ns, ns)``, optional
        ``df/dx``; central differences if omitted.
    tol : float
        Relative Newton tolerance on the correction.
    """
    jac = jacobian or (lambda xx, *a: finite_difference_jacobian(f, xx, *a))

    def residual(z):
        return z - x - dt * f(0.5 * (x + z), *args)

    def jac_of(z):
        return 0.5 * dt * jac(0.5 * (x + z), *args)

    return _newton(residual, jac_of, x + dt * f(x, *args), tol, max_iter, "implicit midpoint")


def trapezoidal_step(f: Rhs, x: np.ndarray, dt: float, *args, jacobian: Rhs | None = None,
                     tol: float = 1e-12, max_iter: int = 20) -> np.ndarray:
    """One trapezoidal step ``x+ = x + dt/2 (f(x) + f(x+))`` (Newton); see :func:`implicit_midpoint_step`."""
    jac = jacobian or (lambda xx, *a: finite_difference_jacobian(f, xx, *a))
    fx = f(x, *args)

    def residual(z):
        return z - x - 0.5 * dt * (fx + f(z, *args))

    def jac_of(z):
        return 0.5 * dt * jac(z, *args)

    return _newton(residual, jac_of, x + dt * fx, tol, max_iter, "trapezoidal")


def choose_method(dynamics: NumericDynamics, x: np.ndarray, dt_s: float, u=None, w=None) -> str:
    """``"rk4"`` if the spectral radius of ``df/dx`` at ``x`` times ``dt_s`` is <= 1, else
    ``"implicit_midpoint"`` (the stiffness at hand decides)."""
    rho = float(np.max(np.abs(np.linalg.eigvals(dynamics.state_jacobian(x, u, w)))))
    return "rk4" if rho * dt_s <= 1.0 else "implicit_midpoint"


def _dynamics(obj) -> NumericDynamics:
    if isinstance(obj, NumericDynamics):
        return obj
    if isinstance(obj, EquationsOfMotion):
        return obj.numeric()
    raise ConfigError("dynamics", f"expected NumericDynamics or EquationsOfMotion, got {type(obj).__name__}",
                      source="argument")


def _select_outputs(dyn: NumericDynamics, outputs) -> tuple[tuple[str, ...], Callable]:
    """Output names and ``(q, qd) -> y``: the model's outputs, or a selection of
    coordinates (``"theta1"``), rates (``"theta1_dot"``) and model output channels."""
    if outputs is None:
        return dyn.output_names, dyn.outputs
    model = dyn.eom.model
    n = model.n_dof
    picks = []
    for i, name in enumerate(outputs):
        if name in model.coordinates:
            picks.append(("x", model.coordinates.index(name)))
        elif isinstance(name, str) and name.endswith("_dot") and name[:-4] in model.coordinates:
            picks.append(("x", n + model.coordinates.index(name[:-4])))
        elif name in dyn.output_names:
            picks.append(("y", dyn.output_names.index(name)))
        else:
            raise ConfigError(f"outputs[{i}]", f"expected a coordinate, '<coordinate>_dot' or an output of "
                                               f"{model.name!r} {list(dyn.output_names)}, got {name!r}",
                              source="argument")
    need_y = any(kind == "y" for kind, _ in picks)

    def read(q, qd):
        x = np.concatenate((q, qd))
        y = dyn.outputs(q, qd) if need_y else None
        return np.array([x[j] if kind == "x" else y[j] for kind, j in picks])

    return tuple(outputs), read


class NonlinearPlant(PlantStepper):
    """Sampled nonlinear plant with the interface of :class:`~structctl_ros.core.sim.plants.DiscretePlant`.

    Parameters
    ----------
    dynamics : NumericDynamics or EquationsOfMotion
        State ``x = [q; q']`` (2n,), inputs u (m,), disturbances w (nw,).
    dt_s : float
        Plant sample time (1 / rate_hz).
    method : {"rk4", "implicit_midpoint", "trapezoidal", "auto"}
    outputs : sequence of str, optional
        Sensor channels: coordinates, ``<q>_dot`` rates or model outputs (default: the
        model's ``outputs``, i.e. the coordinates unless configured).
    x0 : (2n,) array_like, optional
    substeps : int
        Integrator steps per sample (u, w held).
    newton_tol : float
        Relative Newton tolerance of the implicit methods.
    """

    def __init__(self, dynamics, *, dt_s: float, method: str = "auto", outputs=None, x0=None,
                 substeps: int = 1, newton_tol: float = 1e-12, max_newton: int = 20) -> None:
        self.dynamics = dyn = _dynamics(dynamics)
        if isinstance(dt_s, bool) or not isinstance(dt_s, (int, float)) or not (math.isfinite(dt_s) and dt_s > 0):
            raise ConfigError("dt_s", f"expected a positive finite sample time, got {dt_s!r}", source="argument")
        if method not in METHODS:
            raise ConfigError("method", f"expected one of {list(METHODS)}, got {method!r}", source="argument")
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise ConfigError("substeps", f"expected a positive integer, got {substeps!r}", source="argument")
        self.dt_s = float(dt_s)
        self.substeps = substeps
        self._h = self.dt_s / substeps
        self._tol, self._max_newton = float(newton_tol), int(max_newton)
        self.output_names, self._read = _select_outputs(dyn, outputs)
        self._n = dyn.n_dof
        self._x = np.zeros(dyn.n_states)
        self._view = self._x.view()
        self._view.flags.writeable = False
        self._zero_u, self._zero_w = np.zeros(dyn.n_inputs), np.zeros(dyn.n_disturbances)
        self.k = 0
        self.reset(x0)
        self.method = choose_method(dyn, self._x, self._h) if method == "auto" else method

    @property
    def state(self) -> np.ndarray:
        """(2n,) current state ``x_k = [q; q']`` (read-only view)."""
        return self._view

    @property
    def t_s(self) -> float:
        """Time of the current sample ``k dt``."""
        return self.k * self.dt_s

    def output(self, u_held=None, w=None) -> np.ndarray:
        """``y_k = y(q_k, q'_k)`` (p,); ``u_held`` and ``w`` are checked only (no feedthrough)."""
        self._vec(u_held, self._zero_u, "u_held")
        self._vec(w, self._zero_w, "w")
        return self._read(self._x[:self._n], self._x[self._n:])

    def energy(self) -> float:
        """``E = T + V`` at the current state."""
        return self.dynamics.energy(self._x[:self._n], self._x[self._n:])

    def step(self, u=None, w=None) -> None:
        """Advance one sample with ``u``, ``w`` held.

        Raises
        ------
        SimulationError
            Wrong input shape, Newton failure or a non-finite state.
        """
        uu = self._vec(u, self._zero_u, "u")
        ww = self._vec(w, self._zero_w, "w")
        f, x = self.dynamics, self._x.copy()
        for _ in range(self.substeps):
            if self.method == "rk4":
                x = rk4_step(f, x, self._h, uu, ww)
            else:
                stepper = implicit_midpoint_step if self.method == "implicit_midpoint" else trapezoidal_step
                x = stepper(f, x, self._h, uu, ww, jacobian=f.state_jacobian, tol=self._tol,
                            max_iter=self._max_newton)
            if not np.all(np.isfinite(x)) or np.max(np.abs(x)) > 1e150:
                raise SimulationError(f"nonlinear plant step {self.k}: state became non-finite "
                                      f"(diverged; method {self.method!r}, dt {self._h:g} s)")
        self._x[:] = x
        self.k += 1


def _samples(value, n_steps: int, width: int, name: str) -> np.ndarray | None:
    if value is None:
        return None
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 1 and width == 1:
        arr = arr[:, None]
    if arr.shape != (n_steps, width) or not np.all(np.isfinite(arr)):
        raise ConfigError(name, f"expected finite samples of shape ({n_steps}, {width}), got {arr.shape}",
                          source="argument")
    return arr


def simulate_nonlinear(dynamics, *, dt_s: float, n_steps: int, u=None, w=None, x0=None,
                       method: str = "auto", outputs=None, substeps: int = 1):
    """Open-loop run of a :class:`NonlinearPlant` under the sampling convention.

    Parameters
    ----------
    u : (N, m) array_like, optional
    w : (N, nw) array_like, optional

    Returns
    -------
    x : (N + 1, 2n) ndarray
    y : (N, p) ndarray
    energy : (N + 1,) ndarray
        ``T + V`` at each sample.
    """
    plant = NonlinearPlant(dynamics, dt_s=dt_s, method=method, outputs=outputs, x0=x0, substeps=substeps)
    if isinstance(n_steps, bool) or not isinstance(n_steps, int) or n_steps < 0:
        raise ConfigError("n_steps", f"expected a non-negative integer, got {n_steps!r}", source="argument")
    uu = _samples(u, n_steps, plant.dynamics.n_inputs, "u")
    ww = _samples(w, n_steps, plant.dynamics.n_disturbances, "w")
    x = np.empty((n_steps + 1, plant.state.size))
    y = np.empty((n_steps, len(plant.output_names)))
    energy = np.empty(n_steps + 1)
    x[0], energy[0] = plant.state, plant.energy()
    u_prev = None
    for k in range(n_steps):
        uk = None if uu is None else uu[k]
        wk = None if ww is None else ww[k]
        y[k] = plant.output(u_prev, wk)
        plant.step(uk, wk)
        x[k + 1], energy[k + 1] = plant.state, plant.energy()
        u_prev = uk
    return x, y, energy
