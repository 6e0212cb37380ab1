"""Devices: the Bouc-Wen MR damper of Dyke et al. (1996) with clipped-optimal control, and
the Den Hartog tuned mass damper -- both against their closed-form limits."""
from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
import scipy.signal

from structctl_ros.core.devices import mr_damper as mr
from structctl_ros.core.devices import tmd
from structctl_ros.core.errors import ConfigError
from structctl_ros.core.model.lumped import shear_building

FREQ_HZ, AMP_M = 2.5, 0.015   # Dyke et al. (1996) test input: 2.5 Hz, 1.5 cm sinusoid


def test_published_parameters_converted_to_si():
    p = mr.BoucWenParameters.dyke_1996()
    # N s/cm -> x 100 N s/m; N/cm -> x 100 N/m; z is a length, so cm^-2 -> x 1e4 m^-2
    assert (p.c0_a_n_s_m, p.c0_b_n_s_m_v) == (2100.0, 350.0)
    assert (p.alpha_a_n_m, p.alpha_b_n_m_v) == (14000.0, 69500.0)
    assert p.gamma_m2 == p.beta_m2 == pytest.approx(3.63e6, rel=1e-15)
    assert (p.a, p.n, p.eta_1_s, p.v_max_v) == (301.0, 2.0, 190.0, 2.25)
    # plastic limit (A / (gamma + beta))^(1/n) = sqrt(301 / 726) cm
    assert p.z_max_m == pytest.approx(math.sqrt(301.0 / 726.0) / 100.0, rel=1e-14)


def _cycle(voltage: float, dt: float):
    """Three cycles of x = X sin(w t) from rest at 0 V command -> (x, xdot, f) of the last cycle."""
    p = mr.BoucWenParameters.dyke_1996()
    damper = mr.MRDamper(p, dt_s=dt)
    w = 2 * np.pi * FREQ_HZ
    n_cycle = int(round(1 / FREQ_HZ / dt))
    t = np.arange(3 * n_cycle + 1) * dt
    vel = AMP_M * w * np.cos(w * t)
    force = np.empty_like(t)
    force[0] = damper.force(vel[0])
    for k in range(t.size - 1):
        force[k + 1] = damper.step(vel[k], voltage, velocity_end_m_s=vel[k + 1])
    last = slice(2 * n_cycle, None)
    return p, AMP_M * np.sin(w * t[last]), vel[last], force[last], damper


@pytest.mark.parametrize("voltage", [0.0, 2.25])
def test_hysteresis_loop_matches_the_plastic_limit(voltage):
    """At large stroke z saturates at z_max (it approaches z_max exponentially in the stroke, with
    rate 4 gamma z_max ~ 935 per cm, so after 3 cm of travel it is there to machine precision):

    * at x = 0 (peak velocity X w): f = c0 X w + alpha z_max;
    * at x = X (velocity 0): f = alpha z_max;
    * loop area ~ pi c0 w X^2 + 4 alpha z_max X, rigid-plastic up to the elastic branch of
      relative size ~ z_max / (A X) ~ 0.15 %.

    dt = 1 ms is a plant rate; the damper sub-steps internally (RK4)."""
    p, x, vel, f, damper = _cycle(voltage, dt=1e-3)
    w = 2 * np.pi * FREQ_HZ
    c0, alpha = p.c0(voltage), p.alpha(voltage)
    assert damper.state.u_v == pytest.approx(voltage, abs=1e-12)        # filter settled
    assert f[0] == pytest.approx(c0 * AMP_M * w + alpha * p.z_max_m, rel=1e-4)
    quarter = int(round(0.25 / FREQ_HZ / 1e-3))
    assert x[quarter] == pytest.approx(AMP_M, rel=1e-12)
    assert f[quarter] == pytest.approx(alpha * p.z_max_m, rel=1e-4)
    assert f[2 * quarter] == pytest.approx(-(c0 * AMP_M * w + alpha * p.z_max_m), rel=1e-4)
    area = np.trapezoid(f, x)
    assert area == pytest.approx(math.pi * c0 * w * AMP_M ** 2 + 4 * alpha * p.z_max_m * AMP_M, rel=5e-3)
    assert damper.last_substeps > 10  # sub-stepping was needed at this rate
    assert np.max(f) == pytest.approx(f[0], rel=1e-3)  # the loop peaks at peak velocity


def test_voltage_filter_is_first_order_exact():
    p = mr.BoucWenParameters.dyke_1996()
    damper = mr.MRDamper(p, dt_s=2e-3)
    for k in range(1, 21):
        damper.step(0.0, 1.5)
        assert damper.state.u_v == pytest.approx(1.5 * (1 - math.exp(-p.eta_1_s * 2e-3 * k)), rel=1e-13)
    damper.step(0.0, 9.0)                       # command saturates at V_max
    assert damper.state.u_v < p.v_max_v
    damper.reset()
    assert damper.state == mr.MRDamperState(0.0, 0.0)


def test_clipped_optimal_commands_only_zero_or_vmax():
    rng = np.random.default_rng(11)
    fc = np.concatenate([rng.normal(0, 1e3, 2000), [0.0, 5.0, -5.0, 0.0]])
    f = np.concatenate([rng.normal(0, 1e3, 2000), [0.0, 5.0, 0.0, 3.0]])
    v = mr.clipped_optimal_voltage(fc, f, v_max_v=2.25)
    assert set(np.unique(v)) == {0.0, 2.25}
    # v = V_max H((fc - f) f): raise the force only when the damper must push harder the same way
    cases = [(2.0, 1.0, 2.25), (0.5, 1.0, 0.0), (-1.0, 1.0, 0.0), (-2.0, -1.0, 2.25), (-0.5, -1.0, 0.0),
             (1.0, 0.0, 0.0), (1.0, 1.0, 0.0)]
    for desired, measured, expected in cases:
        assert mr.clipped_optimal_voltage(desired, measured, v_max_v=2.25) == expected
    with pytest.raises(ConfigError):
        mr.clipped_optimal_voltage(1.0, 1.0, v_max_v=0.0)


def test_bad_damper_parameters_name_the_field():
    good = mr.BoucWenParameters.dyke_1996()
    with pytest.raises(ConfigError) as exc:
        mr.BoucWenParameters(**{**good.__dict__, "eta_1_s": -1.0})
    assert exc.value.field == "mr_damper.eta_1_s"
    with pytest.raises(ConfigError) as exc:
        mr.MRDamper(good, dt_s=0.0)
    assert exc.value.field == "mr_damper.dt_s"


# ----------------------------------------------------------------------------- TMD
MU = 0.05


def _receptance(model, omega, dof=0):
    """|X_dof| per unit harmonic force on DOF 0."""
    m, c, k = model.dense()
    force = np.zeros(model.n_dof)
    force[0] = 1.0
    return np.array([abs(np.linalg.solve(k - w * w * m + 1j * w * c, force)[dof]) for w in np.atleast_1d(omega)])


def test_den_hartog_fixed_points_are_equal_and_damping_independent():
    """Den Hartog: for f = 1/(1+mu), every damping curve passes through the fixed points
    g^2 = (1 -+ sqrt(mu/(2+mu))) / (1+mu), both at height sqrt(1 + 2/mu) x static."""
    k_s = 4.0e5
    primary = shear_building([1000.0], [k_s])
    w_s = math.sqrt(k_s / 1000.0)
    g = np.sqrt((1 + np.array([-1, 1]) * math.sqrt(MU / (2 + MU))) / (1 + MU))
    height = math.sqrt(1 + 2 / MU)
    for zeta in (0.02, None, 0.5):
        design = tmd.add_tmd(primary, mass_ratio=MU, damping_ratio=zeta)
        amp = _receptance(design.model, g * w_s) * k_s
        assert amp == pytest.approx([height, height], rel=1e-9)
    # a mistuned absorber breaks the equality (the test can tell tunings apart)
    off = tmd.add_tmd(primary, mass_ratio=MU, frequency_ratio=1.0, damping_ratio=0.1)
    amp = _receptance(off.model, g * w_s) * k_s
    assert abs(amp[0] - amp[1]) > 0.1 * height


def test_den_hartog_optimum_gives_two_nearly_equal_peaks():
    """zeta_opt averages the dampings that flatten the curve at P and at Q, so each peak sits
    just above its fixed point; for mu = 0.05 both within 1 % of sqrt(1 + 2/mu)."""
    k_s = 4.0e5
    design = tmd.add_tmd(shear_building([1000.0], [k_s]), mass_ratio=MU)
    w_s = design.modal_frequency_rad_s
    assert design.frequency_ratio == pytest.approx(1 / (1 + MU), rel=1e-15)
    assert design.damping_ratio == pytest.approx(math.sqrt(3 * MU / (8 * (1 + MU) ** 3)), rel=1e-15)
    omega = np.linspace(0.7, 1.3, 6001) * w_s
    amp = _receptance(design.model, omega) * k_s
    peaks = amp[scipy.signal.argrelmax(amp)[0]]
    height = math.sqrt(1 + 2 / MU)
    assert peaks.size == 2
    assert np.all(peaks >= height * (1 - 1e-6)) and np.all(peaks <= 1.01 * height)
    assert peaks.max() / peaks.min() < 1.01


def test_tmd_on_a_building_is_tuned_to_the_modal_mass_and_frequency():
    building = shear_building([2.0e5, 2.0e5, 1.8e5], [2.4e8, 2.2e8, 2.0e8], story_damping_n_s_m=[4e5, 4e5, 3e5])
    design = tmd.add_tmd(building, mass_ratio=0.03, floor="floor3")
    m, _, k = building.dense()
    evals, evecs = scipy.linalg.eigh(k, m)
    phi = evecs[:, 0] / evecs[2, 0]
    assert design.modal_frequency_rad_s == pytest.approx(math.sqrt(evals[0]), rel=1e-12)
    assert design.mass_kg == pytest.approx(0.03 * phi @ m @ phi, rel=1e-12)
    assert design.frequency_rad_s == pytest.approx(math.sqrt(evals[0]) / 1.03, rel=1e-12)
    mm, cc, kk = design.model.dense()
    assert design.model.dof_names[-1] == "tmd" and design.attached_dof == 2
    assert kk[3, 3] == pytest.approx(design.stiffness_n_m) and kk[2, 3] == pytest.approx(-design.stiffness_n_m)
    assert cc[3, 3] == pytest.approx(2 * design.damping_ratio * design.mass_kg * design.frequency_rad_s)
    # a rigid translation (all DOFs relative to the ground) stretches story 1 only, not the absorber
    assert kk @ np.ones(4) == pytest.approx([2.4e8, 0, 0, 0], abs=1e-6 * 2.4e8)
    # the tuned absorber splits the first mode around w1
    w_aug = np.sqrt(scipy.linalg.eigh(kk, mm, eigvals_only=True))
    assert w_aug[0] < math.sqrt(evals[0]) < w_aug[1]
    for kwargs, field in (({"mass_ratio": -0.1}, "tmd.mass_ratio"), ({"mass_ratio": 0.02, "floor": 7}, "tmd.floor"),
                          ({"mass_ratio": 0.02, "mode": 4}, "tmd.mode"),
                          ({"mass_ratio": 0.02, "damping_ratio": -1.0}, "tmd.damping_ratio")):
        with pytest.raises(ConfigError) as exc:
            tmd.add_tmd(building, **kwargs)
        assert exc.value.field == field
