"""Response spectra (Nigam-Jennings) against closed forms, and record-set scaling / seeding."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from structctl_ros.core import ground_motion as gmm
from structctl_ros.core.errors import ConfigError
from structctl_ros.core.evaluation import ensembles as ens
from structctl_ros.core.evaluation import spectra as sp

G = 9.80665


def _lsim_peak(gm: gmm.GroundMotion, period_s: float, zeta: float) -> float:
    """max |u| of u'' + 2 zeta w u' + w^2 u = -a_g by scipy's first-order-hold lsim (independent)."""
    w = 2 * np.pi / period_s
    sys = scipy.signal.lti([[0, 1], [-w * w, -2 * zeta * w]], [[0], [-1]], [[1, 0]], [[0]])
    _, y, _ = scipy.signal.lsim(sys, gm.acceleration_m_s2, gm.time_s)
    return float(np.max(np.abs(y)))


# ----------------------------------------------------------------------------- spectra
def test_undamped_ramp_and_hold_is_integrated_exactly_at_coarse_steps():
    """a_g rises linearly to a0 over t_r, then holds: piecewise linear, so Nigam-Jennings is exact
    even at dt = T/5. u = u_r(t) - u_r(t - t_r), u_r = -(a0/(w^2 t_r)) (t - sin(w t)/w)."""
    dt, t_r, a0 = 0.02, 0.06, 2.0
    t = np.arange(501) * dt
    gm = gmm.GroundMotion("ramp", dt, np.minimum(t / t_r, 1.0) * a0)
    periods = np.array([0.1, 0.37, 1.0, 2.5])
    spec = sp.response_spectrum(gm, periods, damping_ratio=0.0)
    for k, period in enumerate(periods):
        w = 2 * np.pi / period

        def u_r(s):
            s = np.maximum(s, 0.0)
            return -(a0 / (w * w * t_r)) * (s - np.sin(w * s) / w)

        def v_r(s):
            return -(a0 / (w * w * t_r)) * (1 - np.cos(w * np.maximum(s, 0.0))) * (s > 0)

        u = u_r(t) - u_r(t - t_r)
        v = v_r(t) - v_r(t - t_r)
        assert spec.sd_m[k] == pytest.approx(np.max(np.abs(u)), rel=1e-10)
        assert spec.sv_m_s[k] == pytest.approx(np.max(np.abs(v)), rel=1e-10)
    # undamped: absolute acceleration = -w^2 u, so Sa equals PSa exactly
    assert spec.sa_m_s2 == pytest.approx(spec.psa_m_s2, rel=1e-12)


def test_damped_harmonic_from_rest_matches_the_closed_form():
    """a_g = A sin(W t), at rest at t = 0 (Chopra sec. 3.2): steady part + decaying transient."""
    amp, big_w, zeta = 1.2, 2 * np.pi / 0.7, 0.05
    dt = 0.7 / 2000  # interpolating sin linearly: relative error <= (W dt)^2 / 8 ~ 1.2e-6
    t = np.arange(int(8.0 / dt) + 1) * dt
    gm = gmm.GroundMotion("sine", dt, amp * np.sin(big_w * t))
    periods = np.array([0.2, 0.7, 1.5])
    spec = sp.response_spectrum(gm, periods, damping_ratio=zeta)
    for k, period in enumerate(periods):
        w = 2 * np.pi / period
        r = big_w / w
        den = (1 - r * r) ** 2 + (2 * zeta * r) ** 2
        c = (-amp / w ** 2) * (1 - r * r) / den
        d = (-amp / w ** 2) * (-2 * zeta * r) / den
        wd = w * np.sqrt(1 - zeta ** 2)
        e1 = -d
        e2 = (zeta * w * e1 - c * big_w) / wd
        u = c * np.sin(big_w * t) + d * np.cos(big_w * t) \
            + np.exp(-zeta * w * t) * (e1 * np.cos(wd * t) + e2 * np.sin(wd * t))
        assert spec.sd_m[k] == pytest.approx(np.max(np.abs(u)), rel=1e-5)
    # at resonance the amplitude builds up towards A / (2 zeta w^2) like 1 - exp(-zeta w t)
    steady = amp / (2 * zeta * big_w ** 2)
    build_up = 1 - np.exp(-zeta * big_w * t[-1])
    assert 0.99 * build_up * steady <= spec.sd_m[1] <= steady
    w = 2 * np.pi / periods
    assert spec.psa_m_s2 == pytest.approx(w ** 2 * spec.sd_m, rel=1e-14)
    assert spec.psv_m_s == pytest.approx(w * spec.sd_m, rel=1e-14)


def test_el_centro_spectrum_equals_first_order_hold_lsim_and_substeps_converge():
    gm = gmm.builtin("el_centro_1940")
    periods = [0.3, 1.0, 3.0]
    spec = sp.response_spectrum(gm, periods, damping_ratio=0.05)
    for k, period in enumerate(periods):
        assert spec.sd_m[k] == pytest.approx(_lsim_peak(gm, period, 0.05), rel=1e-9)
    # sub-steps keep the same (piecewise-linear) excitation: peaks only grow, and by little
    fine = sp.response_spectrum(gm, periods, damping_ratio=0.05, substeps=4)
    assert np.all(fine.sd_m >= spec.sd_m * (1 - 1e-12)) and np.all(fine.sd_m <= spec.sd_m * 1.01)
    with pytest.raises(ConfigError) as exc:
        sp.response_spectrum(gm, [0.0, 1.0])
    assert exc.value.field == "periods_s"
    with pytest.raises(ConfigError) as exc:
        sp.response_spectrum(gm, [1.0], damping_ratio=-0.1)
    assert exc.value.field == "damping_ratio"


# ----------------------------------------------------------------------------- records
def _write_at2(path, values_g, dt):
    lines = ["PEER NGA STRONG MOTION DATABASE RECORD", "Test record, synthetic", "ACCELERATION TIME SERIES IN "
             "UNITS OF G", f"NPTS= {len(values_g)}, DT= {dt:.4f} SEC"]
    lines += ["  ".join(f"{v: .7E}" for v in values_g[i:i + 5]) for i in range(0, len(values_g), 5)]
    path.write_text("\n".join(lines) + "\n")


def test_target_pga_and_scale_are_exact(tmp_path):
    rng = np.random.default_rng(3)
    values = rng.normal(0.0, 0.05, 400)
    _write_at2(tmp_path / "rec.AT2", values, 0.01)
    specs = ens.parse_records([{"source": "el_centro_1940", "target_pga_g": 0.4},
                               {"source": "rec.AT2", "scale": 2.5, "name": "mine"},
                               {"source": "el_centro_1940", "target_pga_g": 0.3}])
    got = ens.resolve_records(specs, base_dir=tmp_path)
    assert got.names == ("el_centro_1940", "mine", "el_centro_1940")
    assert got.motions[0].pga_g == pytest.approx(0.4, rel=1e-14)
    assert got.motions[2].pga_g == pytest.approx(0.3, rel=1e-14)
    raw = gmm.builtin("el_centro_1940")
    assert got.scale_factors[0] == pytest.approx(0.4 / raw.pga_g, rel=1e-14)
    as_written = np.array([float(f"{v:.7E}") for v in values])
    assert got.motions[1].acceleration_m_s2 == pytest.approx(2.5 * G * as_written, rel=1e-14)
    assert got.scale_factors[1] == 2.5
    # resampled to the plant rate first, so the target holds at the samples the plant sees
    plant = ens.resolve_records(specs[:1], dt_s=0.005)
    assert plant.motions[0].dt_s == 0.005 and plant.motions[0].pga_g == pytest.approx(0.4, rel=1e-14)


def test_target_sa_at_t1_gives_that_sa():
    specs = ens.parse_records([{"source": "el_centro_1940", "target_sa_g": 0.5, "period_s": 1.2,
                                "damping_ratio": 0.05},
                               {"source": "el_centro_1940", "target_sa_g": 0.8, "period_s": 0.4,
                                "damping_ratio": 0.02}])
    got = ens.resolve_records(specs)
    for gm, (period, zeta, target) in zip(got.motions, ((1.2, 0.05, 0.5), (0.4, 0.02, 0.8))):
        psa = (2 * np.pi / period) ** 2 * _lsim_peak(gm, period, zeta)  # independent integrator
        assert psa / G == pytest.approx(target, rel=1e-9)


def test_synthetic_ensembles_are_seeded():
    base = dict(model="kanai_tajimi", n_records=3, duration_s=8.0, dt_s=0.01)
    one = ens.synthetic_ensemble(ens.parse_synthetic({**base, "seed": 7}))
    again = ens.synthetic_ensemble(ens.SyntheticEnsembleSpec(**base, seed=7))
    other = ens.synthetic_ensemble(ens.parse_synthetic({**base, "seed": 8}))
    assert len(one) == 3 and one.names == again.names
    for a, b in zip(one, again):
        assert np.array_equal(a.acceleration_m_s2, b.acceleration_m_s2)
    for a in one:  # no record shared with another seed, nor within the ensemble
        assert all(not np.allclose(a.acceleration_m_s2, b.acceleration_m_s2) for b in other)
    assert not np.allclose(one.motions[0].acceleration_m_s2, one.motions[1].acceleration_m_s2)
    cp = ens.synthetic_ensemble(ens.parse_synthetic({**base, "model": "clough_penzien", "seed": 1,
                                                     "target_pga_g": 0.25,
                                                     "envelope": {"rise_s": 1.0, "strong_s": 4.0}}))
    assert all(gm.pga_g == pytest.approx(0.25, rel=1e-14) for gm in cp)
    assert all(abs(gm.acceleration_m_s2[0]) == 0.0 for gm in cp)  # Amin-Ang envelope is 0 at t = 0


@pytest.mark.parametrize("entries, field", [
    (["el_centro_1940", "el_centro_1940", {"source": "el_centro_1940", "target_pga_g": -0.3}],
     "records[2].target_pga_g"),
    ([{"source": "el_centro_1940", "scale": 2.0, "target_pga_g": 0.3}], "records[0].target_pga_g"),
    ([{"source": "el_centro_1940"}, {"source": "el_centro_1940", "target_sa_g": 0.3}], "records[1].period_s"),
    ([{"source": "el_centro_1940", "period_s": 1.0}], "records[0].period_s"),
    ([{"source": "el_centro_1940", "pga": 0.3}], "records[0].pga"),
    ([{"source": ""}], "records[0].source"),
    ([{"source": "el_centro_1940", "damping_ratio": True}], "records[0].damping_ratio"),
    ([42], "records[0]"),
    ("el_centro_1940", "records"),
])
def test_bad_record_fields_are_named(entries, field):
    with pytest.raises(ConfigError) as exc:
        ens.parse_records(entries)
    assert exc.value.field == field


def test_missing_file_and_bad_synthetic_fields_are_named(tmp_path):
    specs = ens.parse_records(["el_centro_1940", "nowhere.AT2"])
    with pytest.raises(ConfigError) as exc:
        ens.resolve_records(specs, base_dir=tmp_path)
    assert exc.value.field == "records[1].source" and "nowhere.AT2" in str(exc.value)
    for entry, field in (({"model": "white_noise"}, "synthetic.model"),
                         ({"n_records": 0}, "synthetic.n_records"),
                         ({"seed": -1}, "synthetic.seed"),
                         ({"zeta_g": 0.0}, "synthetic.zeta_g"),
                         ({"dt_s": 40.0}, "synthetic.dt_s"),
                         ({"envelope": {"rise": 1.0}}, "synthetic.envelope.rise"),
                         ({"target_pga_g": "big"}, "synthetic.target_pga_g"),
                         ({"colour": "red"}, "synthetic.colour")):
        with pytest.raises(ConfigError) as exc:
            ens.parse_synthetic(entry)
        assert exc.value.field == field
    with pytest.raises(ConfigError) as exc:
        ens.RecordSpec(source="el_centro_1940", target_sa_g=0.2)
    assert exc.value.field == "record.period_s"
