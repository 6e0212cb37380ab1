"""Closed-form peak gains of sampled residual modes against a brute-force evaluation on the circle."""
from __future__ import annotations

import math

import numpy as np
import pytest

from structctl_ros.core.control.residual_gain import residual_mode_gains
from structctl_ros.core.errors import DesignError
from structctl_ros.core.model.discretize import delayed_zoh
from types import SimpleNamespace


def _ss(A, B, C, D):
    """What residual_mode_gains reads of a plant: A, B, C, D."""
    return SimpleNamespace(A=A, B=B, C=C, D=D)


def _plant(N: int, seed: int, *, zeta_min: float = 0.005, p: int = 3, m: int = 2):
    rng = np.random.default_rng(seed)
    w = np.sort(rng.uniform(2.0, 4000.0, N))
    z = rng.uniform(zeta_min, 1.6, N)          # lightly damped to overdamped; some aliased (w dt > pi)
    A = np.zeros((2 * N, 2 * N))
    A[:N, N:] = np.eye(N)
    A[N:, :N] = -np.diag(w**2)
    A[N:, N:] = -np.diag(2 * z * w)
    B = np.vstack([np.zeros((N, m)), rng.normal(size=(N, m))])
    C = np.hstack([rng.normal(size=(p, N)), rng.normal(size=(p, N)) * 1e-2])   # displacement + velocity
    return _ss(A, B, C, np.zeros((p, m)))


def _brute_peak(plant, i: int, dt: float, delay: float, rho: float, n_grid: int = 20001) -> float:
    """max over a grid refined around the coarse maximum of ||P_i(z)||_2 on |z| = rho."""
    N = plant.A.shape[0] // 2
    sel = [i, N + i]
    Phi, G0, G1, d = delayed_zoh(plant.A[np.ix_(sel, sel)], plant.B[sel], dt, delay)
    Ci = plant.C[:, sel]

    def gain(theta):
        z = rho * np.exp(1j * theta)
        X = np.linalg.solve(z[:, None, None] * np.eye(2) - Phi, G0 + G1 / z[:, None, None])
        return np.linalg.norm(Ci @ X * (z ** (-d))[:, None, None], ord=2, axis=(1, 2))

    pole = np.linalg.eigvals(Phi)[0]
    width = max(rho - abs(pole), 1e-15)
    theta = np.concatenate([np.linspace(0.0, np.pi, n_grid),       # and densely about the pole's angle
                            np.clip(abs(np.angle(pole)) + width * np.linspace(-20, 20, 40001), 0.0, np.pi)])
    g = gain(theta)
    j = int(np.argmax(g))
    fine = theta[j] + (theta[1] - theta[0] if j < n_grid else width * 1e-3) * np.linspace(-1, 1, 2001)
    return float(max(g.max(), gain(np.clip(fine, 0.0, np.pi)).max()))


@pytest.mark.parametrize("delay,tol", [(0.0, 0.0), (0.35, 0.0), (1.6, 0.0), (0.0, 0.5)])
def test_closed_form_peaks_equal_the_brute_force_maximum_on_the_circle(delay, tol):
    plant = _plant(12, seed=7)
    dt = 1e-3
    res = residual_mode_gains(plant, np.arange(12), dt, delay_periods=delay, stability_tol=tol)
    rho = math.exp(-tol * dt)
    assert res.rho == rho
    for i in range(12):
        brute = _brute_peak(plant, i, dt, delay, rho)
        # the closed form is the supremum: never below a sampled value, and equal to a fine one
        assert res.peak_gain[i] >= brute * (1 - 1e-9)
        assert res.peak_gain[i] == pytest.approx(brute, rel=1e-6)
    assert res.total == pytest.approx(float(np.sum(res.peak_gain)))


@pytest.mark.parametrize("w_dt,zeta", [(1e-3, 1e-4), (np.pi - 1e-3, 1e-4), (np.pi + 2e-3, 2e-4), (2.0, 0.999)])
def test_extreme_modes_near_z_1_near_nyquist_aliased_and_critically_damped(w_dt, zeta):
    dt = 1e-3
    w = w_dt / dt
    A = np.array([[0.0, 1.0], [-w * w, -2 * zeta * w]])
    plant = _ss(A, np.array([[0.0], [1.5]]), np.array([[2.0, 1e-3], [-1.0, 0.0]]), np.zeros((2, 1)))
    for delay in (0.0, 0.5):
        res = residual_mode_gains(plant, [0], dt, delay_periods=delay)
        assert res.peak_gain[0] == pytest.approx(_brute_peak(plant, 0, dt, delay, 1.0), rel=1e-6)


def test_a_lightly_damped_low_mode_peaks_at_its_resonance_as_the_continuous_mode_does():
    # one mode, w dt << 1: the sampled peak is close to the continuous one, |c b| / (2 zeta w^2)
    w, zeta, dt = 10.0, 0.01, 1e-4
    A = np.array([[0.0, 1.0], [-w * w, -2 * zeta * w]])
    plant = _ss(A, np.array([[0.0], [2.0]]), np.array([[3.0, 0.0]]), np.zeros((1, 1)))
    res = residual_mode_gains(plant, [0], dt)
    continuous = 3.0 * 2.0 / (w * w * 2 * zeta * math.sqrt(1 - zeta**2))
    assert res.peak_gain[0] == pytest.approx(continuous, rel=2e-3)


def test_no_residual_modes_bound_nothing():
    res = residual_mode_gains(_plant(4, seed=1), [], 1e-3)
    assert res.total == 0.0 and res.peak_gain.size == 0


def test_refusals_name_what_is_wrong():
    plant = _plant(4, seed=1)
    with pytest.raises(DesignError, match="modes: expected indices in 0..3"):
        residual_mode_gains(plant, [4], 1e-3)
    undamped = _plant(4, seed=1)
    A = undamped.A.copy()
    A[4, 4] = 0.0                                   # mode 0 without damping: its poles on |z| = 1
    with pytest.raises(DesignError, match=r"modes \[0\]"):
        residual_mode_gains(_ss(A, undamped.B, undamped.C, undamped.D),
                            [0, 1], 1e-3)
    with pytest.raises(DesignError, match="D = 0"):
        residual_mode_gains(_ss(plant.A, plant.B, plant.C, np.ones((3, 2))),
                            [0], 1e-3)
    coupled = plant.A.copy()
    coupled[4, 5] = -50.0
    with pytest.raises(DesignError, match="uncoupled"):
        residual_mode_gains(_ss(coupled, plant.B, plant.C, plant.D),
                            [0], 1e-3)
