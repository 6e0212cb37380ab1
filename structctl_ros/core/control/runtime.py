"""Runtime estimators and control laws shared by the ROS nodes and the offline simulator.

All objects preallocate their work arrays in the constructor and compute in float64;
``update`` performs no allocation beyond returning a view of an internal buffer (do
not keep or modify it across calls; copy it if you need to). Identical inputs give
bit-identical outputs (fixed operation order, no threading-dependent reductions for
these small matrices).

Sampling convention (docs/ARCHITECTURE.md): at sample k the estimator receives
``y_k`` and the command ``u_{k-1}`` held since ``t_{k-1}``, returns ``xhat_k``; the law
turns ``xhat_k`` (or ``y_k``) into ``u_k``.
"""
from __future__ import annotations

import numpy as np

from ..model.discretize import zoh_matrices
from ..errors import DesignError
from . import _checks as chk

__all__ = ["KalmanBucyEstimator", "DiscreteKalmanEstimator", "StateFeedbackLaw",
           "OutputFeedbackLaw", "Saturation"]


def _vec(name: str, value, n: int) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.shape != (n,):
        raise DesignError(f"{name}: expected shape ({n},), got {np.shape(value)}")
    return arr


class KalmanBucyEstimator:
    """The continuous filter ``xhat' = A xhat + B u + L (y - C xhat - D u)``, sampled exactly.

    Over ``[t_{k-1}, t_k]`` the filter sees ``u_{k-1}`` and ``y_{k-1}`` held (ZOH), so
    ``xhat_k = Phi xhat_{k-1} + Gu u_{k-1} + Gy y_{k-1}`` with
    ``(Phi, [Gu, Gy]) = zoh(A - L C, [B - L D, L], dt)``. ``update(t_k, y_k, u_{k-1})``
    propagates with the stored ``y_{k-1}`` and stores ``y_k``; the first call after
    ``reset`` returns ``x0`` (nothing to propagate yet).

    Parameters
    ----------
    A : (n, n); B : (n, m); C : (p, n); D : (p, m); L : (n, p); dt_s : float > 0
    x0 : (n,) initial estimate (zeros)
    """

    def __init__(self, A, B, C, D, L, dt_s: float, *, x0=None) -> None:
        A, B = chk.system(A, B)
        n, m = B.shape
        C = chk.as_matrix("C", C, cols=n)
        p = C.shape[0]
        D = chk.as_matrix("D", D, rows=p, cols=m)
        L = chk.as_matrix("L", L, rows=n, cols=p)
        if not (np.isfinite(dt_s) and dt_s > 0):
            raise DesignError(f"dt_s: expected a positive sample time, got {dt_s!r}")
        Phi, G = zoh_matrices(A - L @ C, np.hstack([B - L @ D, L]), dt_s)
        self._Phi = np.ascontiguousarray(Phi)
        self._G = np.ascontiguousarray(G)
        self.n_states, self.n_inputs, self.n_outputs = n, m, p
        self.dt_s = float(dt_s)
        self._x = np.zeros(n)
        self._tmp = np.zeros(n)
        self._tmp2 = np.zeros(n)
        self._v = np.zeros(m + p)          # [u_{k-1}; y_{k-1}]
        self._x0 = np.zeros(n) if x0 is None else _vec("x0", x0, n).copy()
        self._primed = False
        self.reset()

    def reset(self, x0=None) -> None:
        """Restart at ``x0`` (the constructor's ``x0`` when None)."""
        self._x[:] = self._x0 if x0 is None else _vec("x0", x0, self.n_states)
        self._v[:] = 0.0
        self._primed = False

    def update(self, t_s: float, y, u_prev) -> np.ndarray:
        """``xhat_k`` from ``y_k`` (p,) and ``u_{k-1}`` (m,); ``t_s`` is informational."""
        m = self.n_inputs
        if self._primed:
            self._v[:m] = u_prev
            np.matmul(self._Phi, self._x, out=self._tmp)
            np.matmul(self._G, self._v, out=self._tmp2)
            np.add(self._tmp, self._tmp2, out=self._x)
        self._v[m:] = y
        self._primed = True
        return self._x


class DiscreteKalmanEstimator:
    """Current-estimator discrete Kalman filter (steady-state gain).

    ``xm_k = Ad xhat_{k-1} + Bd u_{k-1}``;
    ``xhat_k = xm_k + K (y_k - C xm_k - D u_{k-1})``. The first call after ``reset``
    treats ``x0`` as the prior ``xm_0`` (measurement update only).

    Parameters
    ----------
    Ad : (n, n); Bd : (n, m); C : (p, n); D : (p, m); K : (n, p); x0 : (n,) or None
    """

    def __init__(self, Ad, Bd, C, D, K, *, x0=None) -> None:
        Ad, Bd = chk.system(Ad, Bd, a_name="Ad", b_name="Bd")
        n, m = Bd.shape
        C = chk.as_matrix("C", C, cols=n)
        p = C.shape[0]
        self._Ad = np.ascontiguousarray(Ad)
        self._Bd = np.ascontiguousarray(Bd)
        self._C = np.ascontiguousarray(C)
        self._D = np.ascontiguousarray(chk.as_matrix("D", D, rows=p, cols=m))
        self._K = np.ascontiguousarray(chk.as_matrix("K", K, rows=n, cols=p))
        self.n_states, self.n_inputs, self.n_outputs = n, m, p
        self._x = np.zeros(n)
        self._xm = np.zeros(n)
        self._tmp = np.zeros(n)
        self._e = np.zeros(p)
        self._ep = np.zeros(p)
        self._x0 = np.zeros(n) if x0 is None else _vec("x0", x0, n).copy()
        self._primed = False
        self.reset()

    def reset(self, x0=None) -> None:
        self._x[:] = self._x0 if x0 is None else _vec("x0", x0, self.n_states)
        self._primed = False

    def update(self, t_s: float, y, u_prev) -> np.ndarray:
        """``xhat_k`` from ``y_k`` (p,) and ``u_{k-1}`` (m,)."""
        if self._primed:
            np.matmul(self._Ad, self._x, out=self._xm)
            np.matmul(self._Bd, u_prev, out=self._tmp)
            self._xm += self._tmp
        else:
            self._xm[:] = self._x
        np.matmul(self._C, self._xm, out=self._e)
        np.matmul(self._D, u_prev, out=self._ep)
        self._e += self._ep
        np.subtract(y, self._e, out=self._e)
        np.matmul(self._K, self._e, out=self._tmp)
        np.add(self._xm, self._tmp, out=self._x)
        self._primed = True
        return self._x


class Saturation:
    """Per-actuator limits ``lower <= u <= upper`` applied in place.

    Parameters
    ----------
    upper : (m,) or scalar, > lower; lower : (m,) or scalar (``-upper`` when None)
    """

    def __init__(self, upper, lower=None, *, n_inputs: int | None = None) -> None:
        up = np.atleast_1d(np.asarray(upper, dtype=np.float64))
        m = up.size if n_inputs is None else n_inputs
        self.upper = np.broadcast_to(up, (m,)).copy()
        lo = -self.upper if lower is None else np.broadcast_to(
            np.asarray(lower, dtype=np.float64), (m,)).copy()
        if np.any(np.isnan(self.upper)) or np.any(np.isnan(lo)) or np.any(lo >= self.upper):
            raise DesignError(f"saturation: expected lower < upper per actuator, got lower="
                              f"{lo.tolist()} upper={self.upper.tolist()}")
        self.lower = lo

    def apply(self, u: np.ndarray) -> np.ndarray:
        """Clip ``u`` (m,) in place and return it."""
        return np.clip(u, self.lower, self.upper, out=u)


class _GainLaw:
    signal = "state"

    def __init__(self, name: str, gain, saturation: Saturation | None) -> None:
        self.name = str(name)
        self._G = np.ascontiguousarray(chk.as_matrix(f"law '{name}' gain", gain))
        self.n_inputs, self.n_signal = self._G.shape
        self._u = np.zeros(self.n_inputs)
        self.saturation = saturation
        if saturation is not None and saturation.upper.shape != (self.n_inputs,):
            raise DesignError(f"law '{name}' saturation: expected {self.n_inputs} limits, got "
                              f"{saturation.upper.shape[0]}")

    @property
    def gain(self) -> np.ndarray:
        return self._G

    def update(self, t_s: float, signal) -> np.ndarray:
        np.matmul(self._G, signal, out=self._u)
        np.negative(self._u, out=self._u)
        if self.saturation is not None:
            self.saturation.apply(self._u)
        return self._u


class StateFeedbackLaw(_GainLaw):
    """``u = -K xhat`` (optionally saturated). ``K`` : (m, ns_design)."""

    signal = "state"

    def __init__(self, K, *, name: str = "lqr", saturation: Saturation | None = None) -> None:
        super().__init__(name, K, saturation)


class OutputFeedbackLaw(_GainLaw):
    """``u = -G y`` (optionally saturated). ``G`` : (m, p)."""

    signal = "output"

    def __init__(self, G, *, name: str = "output_feedback", saturation: Saturation | None = None) -> None:
        super().__init__(name, G, saturation)
