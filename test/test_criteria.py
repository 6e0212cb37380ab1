"""Benchmark evaluation criteria (Ohtori et al. 2004) against a 2-DOF harmonic steady state.

The 2-story shear building under ``a_g = A sin(W t)`` has the closed-form steady state
``q = Im(Q e^{iWt})`` with ``(K - W^2 M + i W C) Q = -M r A``; the "controlled" building
adds a viscous damper ``c_a`` across story 1 (force ``c_a q1'``, stroke ``q1``). Sampling an
integer number of periods makes the trapezoidal RMS exact (a trigonometric polynomial), and
4000 samples per period put every sampled peak within ``1 - cos(pi/4000) ~ 3e-7`` of the
amplitude, hence the 1e-6 tolerance on peaks.
"""
from __future__ import annotations

import numpy as np
import pytest

from structctl_ros.core.errors import ConfigError
from structctl_ros.core.evaluation import criteria as cr
from structctl_ros.core.model.lumped import shear_building

G = 9.80665
M1, M2 = 2000.0, 1500.0
K1, K2 = 3.0e6, 2.0e6
C1, C2 = 4.0e3, 3.0e3
H = np.array([3.5, 3.0])
C_A = 2.0e4
A_G = 1.5
PEAK_RTOL = 1e-6

MASS = np.diag([M1, M2])
STIFF = np.array([[K1 + K2, -K2], [-K2, K2]])
DAMP = np.array([[C1 + C2, -C2], [-C2, C2]])
R = np.ones(2)


def _steady(omega: float, extra_c: float) -> np.ndarray:
    """Complex displacement amplitudes Q (2,) for a_g = A_G sin(omega t)."""
    damp = DAMP + extra_c * np.diag([1.0, 0.0])
    return np.linalg.solve(STIFF - omega ** 2 * MASS + 1j * omega * damp, -MASS @ R * A_G)


def _history(omega: float, controlled: bool, *, n_periods: int = 20, per_period: int = 4000,
             name: str = "harmonic") -> tuple[cr.ResponseHistory, np.ndarray]:
    q_amp = _steady(omega, C_A if controlled else 0.0)
    t = np.arange(n_periods * per_period + 1) * (2 * np.pi / omega / per_period)
    phase = np.exp(1j * omega * t)[:, None]
    q = np.imag(q_amp * phase)
    qd = np.imag(1j * omega * q_amp * phase)
    a_g = A_G * np.sin(omega * t)
    a_abs = np.imag(-omega ** 2 * q_amp * phase) + a_g[:, None]
    devices = {}
    if controlled:
        devices = dict(device_force_n=C_A * qd[:, 0], device_stroke_m=q[:, 0], device_velocity_m_s=qd[:, 0],
                       n_sensors=2)
    hist = cr.ResponseHistory(time_s=t, displacement_m=q, absolute_acceleration_m_s2=a_abs, story_heights_m=H,
                              floor_masses_kg=[M1, M2], ground_acceleration_m_s2=a_g, velocity_m_s=qd,
                              name=name, **devices)
    return hist, q_amp


def _hand(omega: float) -> dict[str, float]:
    """Criteria from the complex amplitudes alone."""
    qu, qc = _steady(omega, 0.0), _steady(omega, C_A)

    def drift(q):
        return np.max(np.abs(np.array([q[0], q[1] - q[0]])) / H)

    def acc(q):
        return -omega ** 2 * q + R * A_G

    def shear(q):
        return abs(np.array([M1, M2]) @ acc(q))

    w = G * (M1 + M2)
    xdot_max = omega * np.max(np.abs(qu))
    peak_power = C_A * omega ** 2 * abs(qc[0]) ** 2
    return {"J1_peak_interstory_drift": drift(qc) / drift(qu),
            "J2_peak_floor_acceleration": np.max(np.abs(acc(qc))) / np.max(np.abs(acc(qu))),
            "J3_peak_base_shear": shear(qc) / shear(qu),
            "J4_rms_interstory_drift": drift(qc) / drift(qu),
            "J5_rms_floor_acceleration": np.max(np.abs(acc(qc))) / np.max(np.abs(acc(qu))),
            "J6_rms_base_shear": shear(qc) / shear(qu),
            "J11_peak_control_force": C_A * omega * abs(qc[0]) / w,
            "J12_peak_device_stroke": abs(qc[0]) / np.max(np.abs(qu)),
            "J13_peak_control_power": peak_power / (xdot_max * w),
            "J14_total_control_power": 0.5 * peak_power / (xdot_max * w),
            "J15_n_devices": 1, "J16_n_sensors": 2,
            "peak_floor_displacement": np.max(np.abs(qc)) / np.max(np.abs(qu)),
            "_rms_drift_u": drift(qu) / np.sqrt(2.0), "_rms_shear_c": shear(qc) / np.sqrt(2.0)}


@pytest.mark.parametrize("ratio", [0.7, 1.0, 1.6])
def test_criteria_match_the_harmonic_steady_state(ratio):
    w1 = np.sqrt(np.min(np.linalg.eigvals(np.linalg.solve(MASS, STIFF)).real))
    omega = ratio * w1
    unc, _ = _history(omega, controlled=False)
    ctl, _ = _history(omega, controlled=True)
    got = cr.evaluate(ctl, unc)
    hand = _hand(omega)
    table = got.as_dict()
    assert tuple(table) == cr.CRITERIA_NAMES
    for name in cr.CRITERIA_NAMES:
        rtol = 1e-10 if name.startswith(("J4", "J5", "J6")) else 3 * PEAK_RTOL  # RMS ratios: exact
        assert table[name] == pytest.approx(hand[name], rel=rtol), name
    # the damper must actually help near resonance and the criteria must see it
    if ratio == 1.0:
        assert got.j1_peak_interstory_drift < 0.5 and got.j11_peak_control_force > 0
    # diagnostics carry the un-normalized measures
    assert got.reference["rms_drift_ratio"] == pytest.approx(hand["_rms_drift_u"], rel=1e-10)
    assert got.raw["rms_base_shear_n"] == pytest.approx(hand["_rms_shear_c"], rel=1e-10)
    assert got.raw["seismic_weight_n"] == pytest.approx(G * (M1 + M2), rel=1e-15)


def test_uncontrolled_run_scores_exactly_one():
    unc, _ = _history(9.0, controlled=False)
    got = cr.evaluate(unc, unc).as_dict()
    for name in ("J1_peak_interstory_drift", "J2_peak_floor_acceleration", "J3_peak_base_shear",
                 "J4_rms_interstory_drift", "J5_rms_floor_acceleration", "J6_rms_base_shear",
                 "peak_floor_displacement"):
        assert got[name] == 1.0, name
    for name in ("J11_peak_control_force", "J12_peak_device_stroke", "J13_peak_control_power",
                 "J14_total_control_power", "J15_n_devices", "J16_n_sensors"):
        assert got[name] == 0, name


def test_worst_case_takes_the_maximum_over_records():
    results = []
    for omega, name in ((8.0, "a"), (27.0, "b"), (60.0, "c")):
        unc, _ = _history(omega, controlled=False, n_periods=4, per_period=500, name=name)
        ctl, _ = _history(omega, controlled=True, n_periods=4, per_period=500, name=name)
        results.append(cr.evaluate(ctl, unc))
    worst = cr.worst_case(results).as_dict()
    for name in cr.CRITERIA_NAMES:
        assert worst[name] == max(r.as_dict()[name] for r in results)
    assert cr.worst_case(results).record == "a,b,c"
    with pytest.raises(ConfigError):
        cr.worst_case([])


def test_absolute_acceleration_from_the_plant_state():
    """a_abs = -M^-1 (C q' + K q - f) equals q'' + r a_g of the closed-form steady state."""
    model = shear_building([M1, M2], [K1, K2], story_damping_n_s_m=[C1, C2])
    omega = 17.0
    for controlled in (False, True):
        hist, q_amp = _history(omega, controlled=controlled, n_periods=2, per_period=200)
        q, qd = hist.displacement_m, hist.velocity_m_s
        force = np.zeros_like(q)
        if controlled:
            force[:, 0] = -C_A * qd[:, 0]  # damper across story 1 acts on floor 1 only
        got = cr.absolute_acceleration(model, q, qd, control_force_n=force)
        scale = np.max(np.abs(hist.absolute_acceleration_m_s2))
        assert np.max(np.abs(got - hist.absolute_acceleration_m_s2)) <= 1e-10 * scale
    one = cr.absolute_acceleration(model, q[5], qd[5], control_force_n=force[5])
    assert one == pytest.approx(hist.absolute_acceleration_m_s2[5], rel=1e-10, abs=1e-12)


def test_velocity_defaults_to_differences_of_the_displacement():
    unc, _ = _history(20.0, controlled=False, n_periods=3, per_period=2000)
    ctl, _ = _history(20.0, controlled=True, n_periods=3, per_period=2000)
    no_vel = cr.ResponseHistory(time_s=unc.time_s, displacement_m=unc.displacement_m,
                                absolute_acceleration_m_s2=unc.absolute_acceleration_m_s2, story_heights_m=H,
                                floor_masses_kg=[M1, M2], ground_acceleration_m_s2=unc.ground_acceleration_m_s2)
    exact = cr.evaluate(ctl, unc).j13_peak_control_power
    # central differences: relative error (w dt)^2 / 6 = (2 pi / 2000)^2 / 6 ~ 1.6e-6
    assert cr.evaluate(ctl, no_vel).j13_peak_control_power == pytest.approx(exact, rel=1e-5)


def test_bad_inputs_name_the_field():
    unc, _ = _history(10.0, controlled=False, n_periods=1, per_period=50)
    base = dict(time_s=unc.time_s, displacement_m=unc.displacement_m,
                absolute_acceleration_m_s2=unc.absolute_acceleration_m_s2, story_heights_m=H,
                floor_masses_kg=[M1, M2], ground_acceleration_m_s2=unc.ground_acceleration_m_s2)
    cases = [({"absolute_acceleration_m_s2": unc.absolute_acceleration_m_s2[:, :1]},
              "response.absolute_acceleration_m_s2"),
             ({"story_heights_m": [3.5, -3.0]}, "response.story_heights_m"),
             ({"time_s": unc.time_s[::-1]}, "response.time_s"),
             ({"device_force_n": np.zeros((unc.time_s.size, 2)), "device_stroke_m": np.zeros(unc.time_s.size)},
              "response.device_stroke_m"),
             ({"n_sensors": -1}, "response.n_sensors")]
    for change, field in cases:
        with pytest.raises(ConfigError) as exc:
            cr.ResponseHistory(**{**base, **change})
        assert exc.value.field == field
    other = cr.ResponseHistory(**{**base, "floor_masses_kg": [M1, 2 * M2]})
    with pytest.raises(ConfigError) as exc:
        cr.evaluate(other, unc)
    assert exc.value.field == "uncontrolled.floor_masses_kg"
    still = cr.ResponseHistory(**{**base, "displacement_m": np.zeros_like(unc.displacement_m)})
    with pytest.raises(ConfigError) as exc:
        cr.evaluate(unc, still)
    assert exc.value.field.startswith("uncontrolled.")
