"""Nichols data, S and T, closed-loop response (Meirovitch sec. 5.8-5.10) against closed forms."""
from __future__ import annotations

import io

import control
import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from structctl_ros.core.control import classical as cl
from structctl_ros.core.control import frequency_response as fr
from structctl_ros.core.errors import DesignError

K_GAIN = 2.0
W = np.logspace(-2, 2, 400)


def _third_order(k=K_GAIN) -> cl.LoopTransfer:
    s = control.ss(control.tf([k], [1.0, 3.0, 2.0, 0.0]))
    return cl.LoopTransfer(A=s.A, B=s.B, C=s.C, D=s.D)


def _L_exact(w, k=K_GAIN):
    s = 1j * w
    return k / (s * (s + 1) * (s + 2))


def _mimo_lqr():
    rng = np.random.default_rng(5)
    wn = np.array([1.5, 4.0, 9.0])
    A = np.block([[np.zeros((3, 3)), np.eye(3)], [-np.diag(wn ** 2), -0.02 * np.diag(wn)]])
    B = np.vstack([np.zeros((3, 2)), rng.normal(size=(3, 2))])
    K, _, _ = control.lqr(A, B, np.eye(6), np.eye(2))
    return cl.state_feedback_loop(A, B, K, channel_names=("a", "b"))


def test_nichols_data_is_gain_db_and_phase_of_L():
    data = fr.nichols(_third_order(), omega=W)
    L = _L_exact(W)
    np.testing.assert_allclose(data.gain_db, 20 * np.log10(np.abs(L)), rtol=1e-10, atol=1e-10)
    wrapped = (data.phase_deg - np.degrees(np.angle(L)) + 180.0) % 360.0 - 180.0
    np.testing.assert_allclose(wrapped, 0.0, atol=1e-8)
    # unwrapped: -90 - atan(w) - atan(w / 2), continuous through -180
    np.testing.assert_allclose(data.phase_deg, -90 - np.degrees(np.arctan(W) + np.arctan(W / 2)), atol=1e-8)
    # the same numbers from a TransferFunction input
    tf_data = fr.nichols(control.tf([K_GAIN], [1.0, 3.0, 2.0, 0.0]), omega=W)
    np.testing.assert_allclose(tf_data.gain_db, data.gain_db, rtol=1e-10)


@pytest.mark.parametrize("make", [_third_order, _mimo_lqr])
def test_S_plus_T_is_identity_and_closed_loop_is_T(make):
    loop = make()
    sens = fr.sensitivity(loop, omega=W)
    m = loop.n_channels
    np.testing.assert_allclose(sens.S + sens.T, np.broadcast_to(np.eye(m), sens.S.shape), atol=1e-10)
    L = loop.response(W)
    eye = np.eye(m)[None]
    np.testing.assert_allclose(sens.S, np.linalg.inv(eye + L), rtol=1e-9, atol=1e-12)
    T_alg = L @ np.linalg.inv(eye + L)
    closed = fr.closed_loop_response(loop, omega=W)
    np.testing.assert_allclose(closed.response, T_alg, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(sens.T, T_alg, rtol=1e-9, atol=1e-12)


def test_sampled_loop_S_plus_T():
    s = control.c2d(control.ss(control.tf([K_GAIN], [1.0, 3.0, 2.0, 0.0])), 0.05)
    loop = cl.LoopTransfer(A=s.A, B=s.B, C=s.C, D=s.D, dt_s=0.05)
    sens = fr.sensitivity(loop)
    assert sens.omega.max() < np.pi / 0.05
    np.testing.assert_allclose(sens.S[:, 0, 0] + sens.T[:, 0, 0], 1.0, atol=1e-10)
    L = loop.response(sens.omega)[:, 0, 0]
    np.testing.assert_allclose(sens.S[:, 0, 0], 1.0 / (1.0 + L), rtol=1e-9)


def test_closed_loop_with_feedback_path():
    # M = G / (1 + G H), G = 10 / (s^2 + s + 10), H = (s + 3) / (s + 30)
    G = control.tf([10.0], [1.0, 1.0, 10.0])
    H = control.tf([1.0, 3.0], [1.0, 30.0])
    s = 1j * W
    g, h = 10 / (s ** 2 + s + 10), (s + 3) / (s + 30)
    res = fr.closed_loop_response(G, H, omega=W)
    np.testing.assert_allclose(res.response[:, 0, 0], g / (1 + g * h), rtol=1e-9)
    np.testing.assert_allclose(res.magnitude_db, 20 * np.log10(np.abs(g / (1 + g * h))), atol=1e-9)
    default = fr.closed_loop_response(G, H)
    assert default.omega.size > 100 and default.omega.min() < 3.0 < default.omega.max()


def test_peaks_are_the_classical_robustness_measures():
    loop = _third_order()
    sens = fr.sensitivity(loop, omega=W)
    # exact M_s = 1 / min |1 + L(j w)|; a grid peak is a lower bound within the grid resolution
    best = minimize_scalar(lambda w: abs(1 + _L_exact(w)), bounds=(0.3, 3.0), method="bounded",
                           options={"xatol": 1e-10})
    assert 1.0 / best.fun * (1 - 1e-3) < sens.peak_S <= 1.0 / best.fun * (1 + 1e-12)
    assert sens.omega_peak_S == pytest.approx(best.x, rel=2e-2)
    m = cl.margins(loop, omega=W)        # python-control's vector margin (FRD, interpolated)
    assert sens.peak_S == pytest.approx(1.0 / m.stability_margin, rel=1e-3)
    mimo = _mimo_lqr()
    ms = fr.sensitivity(mimo, omega=W)
    rd = cl.return_difference(mimo, omega=W)
    assert 1.0 / ms.peak_S == pytest.approx(rd.min_sigma, rel=1e-9)
    # LQR (Kalman's inequality): sigma_max(S) <= 1 at every frequency
    assert ms.peak_S <= 1.0 + 1e-9


def test_draw_loop_shapes_into_a_figure():
    from matplotlib.figure import Figure

    nich = fr.nichols(_third_order(), omega=W)
    sens = fr.sensitivity(_mimo_lqr(), omega=W)
    fig = fr.draw_loop_shapes(nich, sens)
    ax_n, ax_s = fig.axes[:2]
    x, y = ax_n.lines[0].get_data()
    np.testing.assert_allclose(x, nich.phase_deg)
    np.testing.assert_allclose(y, nich.gain_db)
    assert len(ax_s.lines) == 5          # sigma_max/min of S and T, and the 0 dB line
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    assert buf.getvalue()[:8] == b"\x89PNG\r\n\x1a\n"
    own = Figure()
    assert fr.draw_loop_shapes([nich], sens, figure=own) is own


def test_invalid_loops_are_rejected():
    with pytest.raises(DesignError, match="square"):
        fr.sensitivity(control.ss(-np.eye(2), np.ones((2, 1)), np.eye(2), np.zeros((2, 1))))
    with pytest.raises(DesignError, match="loop"):
        fr.nichols(np.eye(2))
    with pytest.raises(DesignError, match="square plant"):
        fr.closed_loop_response(control.ss(-np.eye(2), np.ones((2, 1)), np.eye(2), np.zeros((2, 1))))
