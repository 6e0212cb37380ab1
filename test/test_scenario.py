"""Scenario building: physics of the built models, disturbance/noise signals, determinism."""
from __future__ import annotations

import copy

import numpy as np
import pytest

from structctl_ros.core import ground_motion
from structctl_ros.core.config import load_config, validate_config
from structctl_ros.core.scenario import build_scenario, load_scenario
from structctl_ros.core.errors import ConfigError

from _paths import REPO

CONFIG_DIR = REPO / "config"


def shear(n=4, **extra) -> dict:
    raw = {"structure": {"type": "shear_building", "floors": n, "mass_kg": 1.0e3, "stiffness_n_m": 1.0e6},
           "simulation": {"duration_s": 2.0, "rate_hz": 500.0, "seed": 5}}
    raw.update(copy.deepcopy(extra))
    return raw


def build(raw):
    return build_scenario(validate_config(raw))


def continuous_frequencies(scenario) -> np.ndarray:
    """Undamped-model check: |eigenvalues| of A (pairs) sorted, for lightly damped models."""
    lam = np.linalg.eigvals(scenario.continuous.A)
    return np.sort(np.abs(lam))[::2]


# ----------------------------------------------------------------------------- physics of the examples
def test_two_mass_frequencies_are_roots_of_characteristic_polynomial():
    cfg = load_config(CONFIG_DIR / "two_mass.yaml")
    s = cfg["structure"]
    (m1, m2), (k1, k2) = s["masses_kg"], s["stiffnesses_n_m"]
    # det(K - w^2 M) = m1 m2 w^4 - (m1 k2 + m2 (k1 + k2)) w^2 + k1 k2
    w2 = np.sort(np.roots([m1 * m2, -(m1 * k2 + m2 * (k1 + k2)), k1 * k2]).real)
    scenario = load_scenario(CONFIG_DIR / "two_mass.yaml")
    from structctl_ros.core.model.modal import modal_analysis
    basis = modal_analysis(scenario.structure)
    np.testing.assert_allclose(basis.frequencies_rad_s, np.sqrt(w2), rtol=1e-10)
    # m1 = 2m, m2 = m, k1 = 2k, k2 = k: 2 m^2 w^4 - 5 m k w^2 + 2 k^2 = 0 -> w^2 = (k/m) {1/2, 2}
    m, k = m2, k2
    assert (m1, k1) == (2 * m, 2 * k)
    np.testing.assert_allclose(w2, k / m * np.array([0.5, 2.0]), rtol=1e-12)
    # and the state-space model carries them (2 % modal damping: |lambda| = w)
    np.testing.assert_allclose(continuous_frequencies(scenario), np.sqrt(w2), rtol=1e-9)


def test_yang_8_story_units_and_first_frequency():
    scenario = load_scenario(CONFIG_DIR / "yang_8_story.yaml")
    M, C, K = scenario.structure.dense()
    m, k, c, n = 345.6e3, 3.404e8, 2.937e6, 8  # 345.6 t, 3.404e5 kN/m, 2937 kN s/m in SI
    np.testing.assert_allclose(np.diag(M), m)
    np.testing.assert_allclose(K[0, :2], [2 * k, -k])
    np.testing.assert_allclose(C[0, :2], [2 * c, -c])
    from structctl_ros.core.model.modal import modal_analysis
    omega = modal_analysis(scenario.structure).frequencies_rad_s
    j = np.arange(1, n + 1)
    closed = 2 * np.sqrt(k / m) * np.sin((2 * j - 1) * np.pi / (2 * (2 * n + 1)))
    np.testing.assert_allclose(omega, closed, rtol=1e-10)
    assert omega[0] == pytest.approx(5.79, abs=0.01)  # Yang et al. report ~5.79 rad/s


def test_ten_story_realistic_numbers():
    scenario = load_scenario(CONFIG_DIR / "ten_story_el_centro.yaml")
    from structctl_ros.core.model.modal import modal_analysis
    basis = modal_analysis(scenario.structure)
    assert 0.5 < basis.frequencies_hz[0] < 2.0
    np.testing.assert_allclose(basis.damping_ratios, 0.02, rtol=1e-8)
    assert scenario.discrete.dt_s == 1.0 / scenario.config["simulation"]["rate_hz"] == 5e-3
    assert scenario.discrete.disturbance_names == ("ground",)


def test_beam_modal_model_matches_cantilever_closed_form():
    scenario = load_scenario(CONFIG_DIR / "cantilever_beam_20.yaml")
    s = scenario.config["structure"]
    beta_l = np.array([1.875104069, 4.694091133])
    closed = beta_l ** 2 * np.sqrt(s["EI_n_m2"] / (s["rho_A_kg_m"] * s["length_m"] ** 4))
    assert scenario.continuous.coordinates == "modal"
    assert scenario.discrete.n_states == 2 * scenario.config["model"]["n_modes"]
    np.testing.assert_allclose(scenario.basis.frequencies_rad_s[:2], closed, rtol=1e-4)
    # Rayleigh coefficients from the two ratios: exactly zeta at modes 1 and 2
    np.testing.assert_allclose(scenario.basis.damping_ratios[:2], 0.01, rtol=1e-8)


# ----------------------------------------------------------------------------- disturbance columns
def test_ground_and_force_columns_of_E():
    raw = shear(3, disturbance=[{"type": "step", "dof": 2, "amplitude_n": 5.0},
                                {"type": "ground_motion", "record": "el_centro_1940"}])
    sc = build(raw)
    assert sc.discrete.disturbance_names == ("ground", "step0")  # ground columns first
    E = sc.continuous.E
    n = 3
    np.testing.assert_allclose(E[:n], 0.0)
    np.testing.assert_allclose(E[n:, 0], -1.0)                      # -r
    np.testing.assert_allclose(E[n:, 1], [0.0, 0.0, 1.0 / 1.0e3])   # M^-1 e_3
    np.testing.assert_allclose(sc.disturbance[:, 1], 5.0)
    assert np.max(np.abs(sc.disturbance[:, 0])) > 0


def test_force_signals_follow_their_formulas():
    dt = 1.0 / 500.0
    raw = shear(disturbance=[
        {"type": "impulse", "dof": 0, "amplitude_n": 3.0, "start_s": 0.1, "width_s": 0.01},
        {"type": "step", "dof": 1, "amplitude_n": -2.0, "start_s": 0.5},
        {"type": "harmonic", "dof": 2, "amplitude_n": 4.0, "frequency_hz": 2.0, "start_s": 0.2,
         "phase_rad": 0.3},
        {"type": "impulse", "dof": 3, "amplitude_n": 7.0},
    ])
    w = build(raw).disturbance
    t = np.arange(w.shape[0]) * dt
    k = np.arange(w.shape[0])
    np.testing.assert_array_equal(w[:, 0], np.where((k >= 50) & (k < 55), 3.0, 0.0))
    np.testing.assert_array_equal(w[:, 1], np.where(k >= 250, -2.0, 0.0))
    expected = np.where(k >= 100, 4.0 * np.sin(2 * np.pi * 2.0 * (t - 0.2) + 0.3), 0.0)
    np.testing.assert_allclose(w[:, 2], expected, atol=1e-12)
    assert w[0, 3] == 7.0 and np.count_nonzero(w[:, 3]) == 1  # one-sample pulse by default


def test_el_centro_resampled_to_1khz_keeps_pga_and_scales():
    gm = ground_motion.builtin("el_centro_1940")
    base = shear(disturbance={"type": "ground_motion", "record": "el_centro_1940", "start_s": 0.5},
                 simulation={"rate_hz": 1000.0, "duration_s": 60.0})
    w = build(base).disturbance[:, 0]
    assert np.max(np.abs(w)) == pytest.approx(gm.pga_m_s2, rel=1e-12)
    np.testing.assert_array_equal(w[:500], 0.0)            # nothing before start_s
    # record samples fall on the 1 kHz grid (dt_record = 20 ms or a divisor of it)
    step = int(round(gm.dt_s / 1e-3))
    np.testing.assert_allclose(w[500:500 + step * 100:step], gm.acceleration_m_s2[:100], rtol=1e-12, atol=1e-15)
    # after the record ends the ground is at rest
    n_rec = int(np.floor(gm.duration_s / 1e-3 + 1e-9)) + 1
    np.testing.assert_array_equal(w[500 + n_rec:], 0.0)
    scaled = copy.deepcopy(base)
    scaled["disturbance"]["scale"] = 2.0
    np.testing.assert_allclose(build(scaled).disturbance[:, 0], 2.0 * w, rtol=1e-15)
    target = copy.deepcopy(base)
    del target["disturbance"]["start_s"]
    target["disturbance"]["pga_m_s2"] = 0.25 * 9.80665
    assert np.max(np.abs(build(target).disturbance)) == pytest.approx(0.25 * 9.80665, rel=1e-12)


def test_at2_path_is_relative_to_the_config_file(tmp_path):
    (tmp_path / "rec").mkdir()
    (tmp_path / "rec" / "tiny.AT2").write_text(
        "PEER NGA STRONG MOTION DATABASE RECORD\nTiny test record\n"
        "ACCELERATION TIME SERIES IN UNITS OF G\nNPTS=    6, DT=   .0100 SEC\n"
        "  0.0  0.1  -0.2  0.3  0.0  0.0\n")
    cfg = tmp_path / "s.yaml"
    cfg.write_text("structure: {type: shear_building, floors: 2, mass_kg: 1000.0, stiffness_n_m: 1.0e6}\n"
                   "disturbance: {type: ground_motion, record: rec/tiny.AT2}\n"
                   "simulation: {rate_hz: 200, duration_s: 0.2}\n")
    w = load_scenario(cfg).disturbance[:, 0]
    np.testing.assert_allclose(w[[0, 2, 4, 6]], np.array([0.0, 0.1, -0.2, 0.3]) * 9.80665, rtol=1e-12)
    np.testing.assert_allclose(w[1], 0.05 * 9.80665, rtol=1e-12)  # linear interpolation
    missing = tmp_path / "m.yaml"
    missing.write_text(cfg.read_text().replace("rec/tiny.AT2", "rec/none.AT2"))
    with pytest.raises(ConfigError) as info:
        load_scenario(missing)
    assert info.value.field.startswith("disturbance")


# ----------------------------------------------------------------------------- determinism
def noisy(seed, *, extra_sensor=False):
    sensors = [{"name": "s1", "dof": 0, "noise_std": 0.01}, {"name": "s2", "dof": 3, "kind": "velocity"}]
    if extra_sensor:
        sensors.append({"name": "s3", "dof": 1, "noise_std": 0.5})
    return build(shear(sensors=sensors, simulation={"duration_s": 4.0, "rate_hz": 1000.0, "seed": seed},
                       disturbance=[{"type": "noise", "dof": 1, "std_n": 2.0, "start_s": 1.0},
                                    {"type": "ground_motion", "record": "kanai_tajimi"}]))


def test_disturbance_and_noise_are_deterministic_per_seed():
    a, b, c = noisy(1), noisy(1), noisy(2)
    np.testing.assert_array_equal(a.disturbance, b.disturbance)
    np.testing.assert_array_equal(a.sensor_noise, b.sensor_noise)
    assert a.config_sha256 == b.config_sha256 != c.config_sha256
    assert not np.array_equal(a.disturbance[:, 1], c.disturbance[:, 1])
    assert not np.array_equal(a.disturbance[:, 0], c.disturbance[:, 0])
    assert not np.array_equal(a.sensor_noise, c.sensor_noise)


def test_noise_statistics_and_streams():
    a = noisy(3)
    names = a.discrete.disturbance_names
    kt, force = a.disturbance[:, names.index("ground")], a.disturbance[:, names.index("noise0")]
    np.testing.assert_array_equal(force[:1000], 0.0)
    assert np.std(force[1000:]) == pytest.approx(2.0, rel=0.05)
    assert np.std(a.sensor_noise[:, 0]) == pytest.approx(0.01, rel=0.05)
    np.testing.assert_array_equal(a.sensor_noise[:, 1], 0.0)  # noise_std = 0 -> exact zeros
    np.testing.assert_array_equal(a.sensor_noise_std, [0.01, 0.0])
    assert np.std(kt) > 0
    # adding a sensor leaves the disturbance streams untouched
    b = noisy(3, extra_sensor=True)
    np.testing.assert_array_equal(a.disturbance, b.disturbance)


def test_sha256_is_canonical():
    raw = shear()
    s1 = build(raw)
    reordered = dict(reversed(list(raw.items())))
    assert build(reordered).config_sha256 == s1.config_sha256
    assert len(s1.config_sha256) == 64


def test_saturation_and_design_sections_pass_through():
    sc = build(shear(actuators=[{"name": "a", "dof": 0, "limit_n": 10.0}, {"name": "b", "dof": 1}],
                     controller={"method": "lqr", "control_weight": 1e-6}, estimator={"method": "kalman_bucy"}))
    np.testing.assert_array_equal(sc.saturation_n, [10.0, np.inf])
    assert sc.controller_config == {"method": "lqr", "control_weight": 1e-6}
    assert sc.estimator_config == {"method": "kalman_bucy"}
    assert sc.n_steps == 1000 and sc.dt_s == pytest.approx(1 / 500)


def test_modal_and_physical_coordinates_agree():
    base = shear(5, damping={"type": "modal", "ratio": 0.03})
    phys = build(base)
    modal = build({**base, "model": {"coordinates": "modal"}})
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(phys.continuous.A)),
                               np.sort_complex(np.linalg.eigvals(modal.continuous.A)), rtol=1e-9)
    truncated = build({**base, "model": {"coordinates": "modal", "n_modes": 2}})
    assert truncated.discrete.n_states == 4


def test_builder_errors_become_config_errors():
    with pytest.raises(ConfigError) as info:
        build({"structure": {"type": "beam", "length_m": 1.0, "n_elements": 2, "EI_n_m2": 1.0,
                             "rho_A_kg_m": 1.0, "left": "free", "right": "free"},
               "damping": {"type": "rayleigh_ratios", "zeta": 0.02, "modes": [1, 2]}})
    assert info.value.field.startswith("damping")
