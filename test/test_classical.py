"""Classical loop analysis: margins, return difference, root locus, Nyquist bookkeeping."""
from __future__ import annotations


import control
import numpy as np
import pytest

from structctl_ros.core.control import classical as cl
from structctl_ros.core.errors import DesignError

from _paths import REPO


def _tf_loop(num, den, gain=1.0) -> cl.LoopTransfer:
    s = control.ss(control.tf(num, den))
    return cl.LoopTransfer(A=s.A, B=s.B, C=gain * s.C, D=gain * s.D)


def _match(a, b) -> float:
    """Max distance after sorting both sets (well-separated poles)."""
    return float(np.max(np.abs(np.sort_complex(np.asarray(a)) - np.sort_complex(np.asarray(b)))))


@pytest.mark.parametrize("k", [0.5, 2.0, 4.0])
def test_third_order_gain_margin_is_6_over_k(k):
    # L = k / (s (s + 1)(s + 2)): phase -180 deg at w = sqrt(2), |L| = k / 6 there
    loop = _tf_loop([1.0], [1.0, 3.0, 2.0, 0.0], gain=k)
    m = cl.margins(loop, omega=np.logspace(-2, 2, 400))
    assert m.gain_margin == pytest.approx(6.0 / k, rel=1e-4)
    assert m.phase_crossover_rad_s == pytest.approx(np.sqrt(2.0), rel=1e-4)
    # the same loop through python-control's exact polynomial method
    gm, pm, *_ = control.stability_margins(control.tf([k], [1.0, 3.0, 2.0, 0.0]))
    assert m.phase_margin_deg == pytest.approx(pm, abs=1e-3)
    assert m.gain_margin_db == pytest.approx(20 * np.log10(gm), abs=1e-3)


@pytest.mark.parametrize("wn, zeta, q1, q2, r", [(3.0, 0.01, 1.0, 1.0, 1.0), (10.0, 0.0, 100.0, 0.1, 0.01),
                                                 (0.5, 0.2, 0.01, 5.0, 10.0)])
def test_lqr_loop_has_guaranteed_margins(wn, zeta, q1, q2, r):
    A = np.array([[0.0, 1.0], [-wn ** 2, -2 * zeta * wn]])
    B = np.array([[0.0], [1.0]])
    K, _, _ = control.lqr(A, B, np.diag([q1, q2]), np.array([[r]]))
    loop = cl.state_feedback_loop(A, B, K)
    m = cl.margins(loop)
    assert m.gain_margin == np.inf or m.gain_margin >= 1e6
    assert m.phase_margin_deg >= 60.0 - 1e-6
    # Kalman's inequality |1 + L(jw)| >= 1
    assert m.stability_margin >= 1.0 - 1e-6
    assert cl.return_difference(loop).min_sigma >= 1.0 - 1e-6


def test_mimo_lqr_return_difference_and_channel_margins():
    rng = np.random.default_rng(3)
    w = np.array([2.0, 5.0, 9.0])
    A = np.block([[np.zeros((3, 3)), np.eye(3)], [-np.diag(w ** 2), -0.02 * np.diag(w)]])
    B = np.vstack([np.zeros((3, 2)), rng.normal(size=(3, 2))])
    K, _, _ = control.lqr(A, B, np.eye(6), np.diag([1.0, 1.0]))
    loop = cl.state_feedback_loop(A, B, K, channel_names=("a", "b"))
    rd = cl.return_difference(loop)
    assert rd.min_sigma >= 1.0 - 1e-6          # R = I: sigma_min(I + L) >= 1
    assert rd.gain_margin[0] <= 0.5 + 1e-6 and rd.gain_margin[1] == np.inf
    assert rd.phase_margin_deg == 60.0
    for ch in ("a", "b"):
        assert cl.margins(loop, channel=ch).phase_margin_deg >= 60.0 - 1e-6
    assert _match(loop.closed_loop_poles(), np.linalg.eigvals(A - B @ K)) < 1e-10


def test_root_locus_starts_at_open_loop_poles_and_follows_control():
    loop = _tf_loop([1.0, 4.0], [1.0, 6.0, 11.0, 6.0, 0.0])   # (s + 4) / (s (s+1)(s+2)(s+3))
    rl = cl.root_locus(loop, gains=np.array([0.5, 2.0, 5.0]))
    assert rl.gains[0] == 0.0
    assert _match(rl.poles[0], [0.0, -1.0, -2.0, -3.0]) < 1e-9
    assert _match(rl.zeros, [-4.0]) < 1e-9
    roots, gains = control.root_locus_map(control.tf([1.0, 4.0], [1.0, 6.0, 11.0, 6.0, 0.0]),
                                          gains=rl.gains).loci, rl.gains
    for g, row_ref, row in zip(gains, roots, rl.poles):
        assert _match(row, row_ref) < 1e-6 * max(1.0, g)


def test_nyquist_counts_encirclements_of_an_unstable_open_loop():
    # L = 2 / (s - 1): P = 1, closed loop s + 1 stable -> one counter-clockwise encirclement
    ny = cl.nyquist(_tf_loop([2.0], [1.0, -1.0]), omega=np.logspace(-5, 5, 400))
    assert (ny.open_loop_unstable, ny.closed_loop_unstable, ny.encirclements) == (1, 0, -1)
    # the curve does go round -1: its winding number over the full contour is one turn
    z = np.concatenate([np.conj(ny.response[::-1]), ny.response]) + 1.0
    turns = np.sum(np.diff(np.unwrap(np.angle(z)))) / (2 * np.pi)
    assert turns == pytest.approx(1.0, abs=1e-3)   # counter-clockwise


def test_bad_channel_is_a_design_error():
    loop = cl.state_feedback_loop(np.array([[-1.0]]), np.array([[1.0]]), np.array([[1.0]]),
                                  channel_names=("act",))
    with pytest.raises(DesignError, match="channel"):
        cl.margins(loop, channel="nope")
    with pytest.raises(DesignError, match="channel"):
        loop.channel(3)


@pytest.fixture(scope="module")
def ten_story():
    from structctl_ros.core.control.from_scenario import design_for_scenario as design_for
    from structctl_ros.core.scenario import load_scenario
    from structctl_ros.core.scenario import design_arguments

    scenario = load_scenario(REPO / "config" / "ten_story_el_centro.yaml")
    plant, _ = design_arguments(scenario)
    return scenario, plant, design_for


@pytest.mark.parametrize("estimator", ["kalman_bucy", "discrete_kalman"])
def test_designed_loop_closes_to_the_design_poles(ten_story, estimator):
    scenario, plant, design_for = ten_story
    design = design_for(scenario, estimator=estimator)
    loop = cl.design_loop(design, plant)
    assert loop.discrete == (estimator == "discrete_kalman")

    def s_plane(p):
        return np.log(p.astype(complex)) / design.dt_s if loop.discrete else p

    ref = design.closed_loop_poles
    scale = np.abs(ref)
    got = s_plane(loop.closed_loop_poles())
    assert _match(got, ref) <= 1e-6 * scale.max()
    # breaking any one channel (others closed) and closing it at k = 1 gives the same loop
    for i in range(loop.n_channels):
        rl = cl.root_locus(loop, channel=i, gains=np.array([1.0]))
        assert _match(s_plane(rl.nominal_poles), ref) <= 1e-6 * scale.max()
        ny = cl.nyquist(loop, channel=i)
        assert ny.closed_loop_unstable == 0 and ny.encirclements == -ny.open_loop_unstable
        m = cl.margins(loop, channel=i)
        assert m.gain_margin > 1.0 and m.stability_margin > 0.0
    rd = cl.return_difference(loop)
    assert 0.0 < rd.min_sigma <= 1.0 + 1e-9     # LQG: the LQR guarantee is not inherited


def test_output_feedback_loop_matches_direct_closed_loop():
    rng = np.random.default_rng(0)
    A = np.array([[0.0, 1.0], [-4.0, -0.1]])
    B, C = np.array([[0.0], [1.0]]), np.array([[0.0, 1.0]])
    D = np.array([[0.3]])
    G = np.array([[2.0]])
    loop = cl.output_feedback_loop(A, B, C, D, G)
    # u = -G (C x + D u)  ->  u = -(1 + G D)^-1 G C x
    Acl = A - B @ np.linalg.solve(np.eye(1) + G @ D, G @ C)
    assert _match(loop.closed_loop_poles(), np.linalg.eigvals(Acl)) < 1e-12
    w = np.sort(rng.uniform(0.1, 10.0, 5))
    h = loop.response(w)[:, 0, 0]
    ref = [2.0 * ((C @ np.linalg.solve(1j * x * np.eye(2) - A, B))[0, 0] + 0.3) for x in w]
    assert np.allclose(h, ref, rtol=1e-10)
