"""Nonlinear fixed-step plant: energy conservation, agreement with the linearization, stiffness."""
from __future__ import annotations


import numpy as np
import pytest
import scipy.linalg

from structctl_ros.core.errors import ConfigError, SimulationError
from structctl_ros.core.lagrange import derive_equations, lagrangian_from_dict, linearize, load_lagrangian
from structctl_ros.core.nonlinear import NonlinearPlant, simulate_nonlinear

from _paths import REPO

CONFIG = REPO / "config"


@pytest.fixture(scope="module")
def double_pendulum():
    return derive_equations(load_lagrangian(CONFIG / "double_pendulum.yaml"))


def relative_drift(eom, energy):
    """max |E - E0| relative to the energy above the stable (down-down) equilibrium,
    so the datum of V does not matter."""
    e_min = eom.numeric().energy([0.0, 0.0], [0.0, 0.0])
    return np.max(np.abs(energy - energy[0])) / (energy[0] - e_min)


X0_LARGE = np.array([2.0, -1.5, 0.0, 0.0])   # ~115 deg and ~-86 deg: chaotic large motion


def test_rk4_conserves_energy_large_amplitude(double_pendulum):
    """10 s at 1 kHz. RK4's energy error is O(dt^4): at dt = 1 ms it is ~1e-9 (measured
    ~3e-9), so the bound 1e-6 leaves a factor ~300 while a 2nd-order (or wrong) integrator
    gives ~1e-5..1e-4 here and fails."""
    x, _, energy = simulate_nonlinear(double_pendulum, dt_s=1e-3, n_steps=10_000, x0=X0_LARGE, method="rk4")
    assert np.max(np.abs(x[:, 0])) > 1.5          # really large amplitude
    assert relative_drift(double_pendulum, energy) < 1e-6


def test_implicit_midpoint_conserves_energy_second_order(double_pendulum):
    """Implicit midpoint is 2nd order: energy error O(dt^2), measured ~3e-5 over 10 s at
    1 kHz, bound 1e-3 (factor ~30). Its order is checked too: halving dt over 2 s divides
    the drift by ~4 (accepted 3..5.5)."""
    _, _, energy = simulate_nonlinear(double_pendulum, dt_s=1e-3, n_steps=10_000, x0=X0_LARGE,
                                      method="implicit_midpoint")
    assert relative_drift(double_pendulum, energy) < 1e-3
    drifts = []
    for dt in (4e-3, 2e-3):
        _, _, e = simulate_nonlinear(double_pendulum, dt_s=dt, n_steps=int(round(2.0 / dt)), x0=X0_LARGE,
                                     method="implicit_midpoint")
        drifts.append(relative_drift(double_pendulum, e))
    assert 3.0 < drifts[0] / drifts[1] < 5.5


def test_trapezoidal_runs_and_is_close_to_rk4(double_pendulum):
    x_rk, _, _ = simulate_nonlinear(double_pendulum, dt_s=1e-3, n_steps=500, x0=X0_LARGE, method="rk4")
    x_tr, _, _ = simulate_nonlinear(double_pendulum, dt_s=1e-3, n_steps=500, x0=X0_LARGE, method="trapezoidal")
    assert np.max(np.abs(x_tr - x_rk)) < 1e-3


def test_small_amplitude_matches_linearization(double_pendulum):
    """The nonlinear terms are O(amplitude^3) (sin q = q - q^3/6), so the relative error of
    the linear response is O(amplitude^2): checked as err < amplitude^2 and by the ratio
    of errors for amplitudes 0.02 and 0.01 (~4)."""
    lin = linearize(double_pendulum, [0.0, 0.0])
    dt, n = 1e-3, 2000
    ad = scipy.linalg.expm(lin.A * dt)
    errors = []
    for amp in (0.02, 0.01):
        x0 = amp * np.array([1.0, 0.5, 0.0, 0.0])
        x, _, _ = simulate_nonlinear(double_pendulum, dt_s=dt, n_steps=n, x0=x0, method="rk4")
        xl = np.empty_like(x)
        xl[0] = x0
        for k in range(n):
            xl[k + 1] = ad @ xl[k]
        err = np.max(np.abs(x[:, :2] - xl[:, :2])) / np.max(np.abs(xl[:, :2]))
        assert err < amp**2
        errors.append(err)
    assert 3.5 < errors[0] / errors[1] < 4.5


def test_forced_response_matches_linearization_input_matrix(double_pendulum):
    lin = linearize(double_pendulum, [0.0, 0.0])
    dt, n, f = 1e-3, 300, 0.01
    x, _, _ = simulate_nonlinear(double_pendulum, dt_s=dt, n_steps=n, u=np.full((n, 1), f), method="rk4")
    ad, bd = (scipy.linalg.expm(np.block([[lin.A, lin.B], [np.zeros((1, 5))]]) * dt)[:4, i] for i in
              (slice(0, 4), slice(4, 5)))
    xl = np.zeros(4)
    for _ in range(n):
        xl = ad @ xl + bd[:, 0] * f
    assert np.allclose(x[-1], xl, atol=1e-4 * np.max(np.abs(xl)) + 1e-12, rtol=1e-3)


def test_stiff_chain_implicit_stable_where_rk4_diverges():
    """Two unit masses, k = 1e6 N/m: omega_max ~ 1.7e3 rad/s, omega dt ~ 17 at 100 Hz, far
    outside RK4's stability region. Implicit midpoint preserves the quadratic energy of
    a linear system exactly (Cayley transform): drift at round-off level."""
    eom = derive_equations(lagrangian_from_dict({
        "coordinates": ["q1", "q2"], "parameters": {"k": 1e6, "m": 1.0},
        "kinetic": "m/2*(q1_dot**2 + q2_dot**2)", "potential": "k/2*(q1**2 + (q2 - q1)**2)"}))
    x0 = [1e-3, 0.0, 0.0, 0.0]
    plant = NonlinearPlant(eom, dt_s=1e-2, x0=x0)            # method "auto"
    assert plant.method == "implicit_midpoint"
    _, _, energy = simulate_nonlinear(eom, dt_s=1e-2, n_steps=200, x0=x0, method="implicit_midpoint")
    assert np.max(np.abs(energy - energy[0])) / energy[0] < 1e-9
    with pytest.raises(SimulationError, match="diverged"):
        simulate_nonlinear(eom, dt_s=1e-2, n_steps=200, x0=x0, method="rk4")
    assert NonlinearPlant(eom, dt_s=1e-5, x0=x0).method == "rk4"


def test_plant_interface_outputs_and_sampling(double_pendulum):
    plant = NonlinearPlant(double_pendulum, dt_s=1e-3, method="rk4", x0=[0.1, 0.2, 0.0, 0.0])
    assert plant.output_names == ("theta1", "theta2", "tip_x")
    y = plant.output(None, None)
    assert np.allclose(y, [0.1, 0.2, np.sin(0.1) + np.sin(0.2)])
    sel = NonlinearPlant(double_pendulum, dt_s=1e-3, method="rk4", x0=[0.1, 0.2, 0.3, 0.0],
                         outputs=["theta2", "theta1_dot", "tip_x"])
    assert np.allclose(sel.output(), [0.2, 0.3, np.sin(0.1) + np.sin(0.2)])
    plant.step([0.5])
    assert plant.k == 1 and plant.t_s == pytest.approx(1e-3)
    with pytest.raises(SimulationError, match="shape"):
        plant.step([0.5, 1.0])
    with pytest.raises(ConfigError) as info:
        NonlinearPlant(double_pendulum, dt_s=1e-3, outputs=["theta3"])
    assert info.value.field == "outputs[0]"
    with pytest.raises(ConfigError) as info:
        NonlinearPlant(double_pendulum, dt_s=0.0)
    assert info.value.field == "dt_s"
    with pytest.raises(ConfigError) as info:
        NonlinearPlant(double_pendulum, dt_s=1e-3, method="euler")
    assert info.value.field == "method"
    with pytest.raises(ConfigError) as info:
        simulate_nonlinear(double_pendulum, dt_s=1e-3, n_steps=3, u=np.zeros((2, 1)))
    assert info.value.field == "u"
