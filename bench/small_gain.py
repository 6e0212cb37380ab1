"""P3 beside the dense check: the residual modes of the largest shipped model bounded by small gain.

The design path verifies the sampled loop with one eigenvalue problem of the whole loop per
check and per delay its margin scan visits: on the 3753-DOF truss (7518 loop states) one of
them takes minutes. This record measures the alternative the small-gain theorem offers:

* the design as the config makes it (``design_for_scenario``, its own ``verify_modes``);
* every mode of the structure (``modal_analysis`` of all DOFs, timed as ``modal_all_s``);
* the loop on the lowest ``kept`` modes: its eigenvalues (stable?) and the peak over the
  unit circle of ``M = (I - K P_S)^-1 K`` (controller ``K``, kept plant ``P_S``), sampled on
  a frequency grid refined at every kept mode and loop pole: an **estimate** (a sampled
  maximum is a lower bound of the supremum);
* the residual modes' peak gains in closed form (``core.control.residual_gain``, exact):
  their sum bounds ``||P_R||_inf``.

``product = ||M|| * sum ||P_i||``; below 1 the full loop is stable by small gain (given the
grid estimate of ``||M||``). ``kept`` doubles from the config's ``verify_modes`` until the
product is below 1 or all modes are kept.
"""
from __future__ import annotations

import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import yaml

from .common import REPO, figure

CHUNK = 256          # modes per vectorized block of the frequency sweep
GRID = 20001         # uniform points on [0, pi]
LOCAL = 41           # points about each kept mode and loop pole


def _controller_ss(ctrl) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(Ac, Bc, Cc, Dc)`` of the controller ``y -> u`` with its previous command as a state."""
    f, K = ctrl.form, ctrl.K
    Cc = np.hstack([-K @ f.H, -K @ f.Ju])
    Dc = -K @ f.Jy
    Ac = np.block([[f.F - f.Mn @ K @ f.H, f.Mu - f.Mn @ K @ f.Ju], [Cc]])
    Bc = np.vstack([f.My - f.Mn @ K @ f.Jy, Dc])
    return Ac, Bc, Cc, Dc


def _plant_response(Phi, G0, G1, C, d: int, sel: np.ndarray, z: np.ndarray) -> np.ndarray:
    """``(nz, p, m)`` sum over the uncoupled modes ``sel`` of ``C_i (zI - Phi_i)^-1 (G0_i + G1_i / z) z^-d``."""
    N = Phi.shape[0] // 2
    p, m = C.shape[0], G0.shape[1]
    out = np.zeros((z.size, p, m), complex)
    for part in np.array_split(sel, max(1, sel.size // CHUNK)):
        a, b, c, e = (Phi[part, part], Phi[part, N + part], Phi[N + part, part], Phi[N + part, N + part])
        zz = z[:, None]
        det = (zz - a) * (zz - e) - b * c
        g_eta = G0[part][None] + G1[part][None] / zz[..., None]          # (nz, k, m)
        g_vel = G0[N + part][None] + G1[N + part][None] / zz[..., None]
        x_eta = ((zz - e) / det)[..., None] * g_eta + (b / det)[..., None] * g_vel
        x_vel = (c / det)[..., None] * g_eta + ((zz - a) / det)[..., None] * g_vel
        out += np.einsum("pk,zkm->zpm", C[:, part], x_eta) + np.einsum("pk,zkm->zpm", C[:, N + part], x_vel)
    return out * (z ** (-d))[:, None, None]


def loop_gain(plant, controller, dt_s: float, kept: int, *, delay_periods: float = 0.0) -> dict:
    """The kept loop's poles (``stable``) and ``||M||`` on a grid (``m_peak``)."""
    from structctl_ros.core.control.sampled_loop import sampled_loop
    from structctl_ros.core.model.discretize import delayed_zoh

    N = plant.A.shape[0] // 2
    sel = np.concatenate([np.arange(kept), N + np.arange(kept)])
    sub = SimpleNamespace(A=plant.A[np.ix_(sel, sel)], B=plant.B[sel], C=plant.C[:, sel], D=plant.D)
    poles = np.linalg.eigvals(sampled_loop(sub, controller, dt_s, delay_periods=delay_periods).Phi_cl)
    Phi, G0, G1, d = delayed_zoh(sub.A, sub.B, dt_s, delay_periods)
    Ac, Bc, Cc, Dc = _controller_ss(controller)
    i = np.arange(kept)
    blocks = np.empty((kept, 2, 2))
    blocks[:, 0, 0], blocks[:, 0, 1] = Phi[i, i], Phi[i, kept + i]
    blocks[:, 1, 0], blocks[:, 1, 1] = Phi[kept + i, i], Phi[kept + i, kept + i]
    mode_poles = np.linalg.eigvals(blocks)[:, 0]
    spots = [np.abs(np.angle(poles)), np.abs(np.angle(mode_poles))]
    widths = [np.maximum(1.0 - np.abs(poles), 1e-9), np.maximum(1.0 - np.abs(mode_poles), 1e-9)]
    theta = np.concatenate([np.linspace(0.0, np.pi, GRID)]
                           + [(s[:, None] + w[:, None] * np.linspace(-8, 8, LOCAL)).ravel() for s, w in zip(spots, widths)])
    z = np.exp(1j * np.unique(np.clip(theta, 0.0, np.pi)))
    P = _plant_response(Phi, G0, G1, sub.C, d, np.arange(kept), z)
    eye = np.eye(Ac.shape[0])
    Kz = np.einsum("mi,zij->zmj", Cc, np.linalg.solve(z[:, None, None] * eye - Ac, np.broadcast_to(Bc, (z.size,) + Bc.shape))) + Dc
    M = np.linalg.solve(np.eye(Kz.shape[1])[None] - Kz @ P, Kz)
    return {"stable": bool(np.max(np.abs(poles)) < 1.0), "radius": float(np.max(np.abs(poles))),
            "m_peak": float(np.max(np.linalg.norm(M, ord=2, axis=(1, 2)))), "n_frequencies": int(z.size)}


def record(path: Path, tmpdir: Path) -> dict:
    """``design_verify_time`` of ``path`` with every mode covered: kept modes exactly, the rest by small gain."""
    from structctl_ros.core.control.from_scenario import design_for_scenario
    from structctl_ros.core.control.residual_gain import residual_mode_gains
    from structctl_ros.core.control.sampled_verification import controller_for
    from structctl_ros.core.scenario import design_arguments, load_scenario

    from .design_targets import LIMIT_S, NO_BASELINE
    from .live_chain import scenario_file

    sc = load_scenario(path)
    design_for_scenario(sc)                                     # warm-up: first-call costs
    n_dof = int(sc.structure.n_dof)
    ctrl_cfg = dict(yaml.safe_load(Path(path).read_text())["controller"])
    t0 = time.perf_counter()
    design = design_for_scenario(sc)
    design_s = time.perf_counter() - t0
    full = scenario_file(Path(tmpdir), base=Path(path), name=f"{Path(path).stem}_all_modes",
                         controller=dict(ctrl_cfg, verify_modes=n_dof))
    plant, _ = design_arguments(load_scenario(full))
    modal_s = time.perf_counter() - t0 - design_s
    controller = controller_for(design)
    N = plant.A.shape[0] // 2
    kept = min(int(ctrl_cfg.get("verify_modes", 60)), N)
    steps = []
    while True:
        gain = loop_gain(plant, controller, design.dt_s, kept, delay_periods=sc.delay_periods)
        resid = residual_mode_gains(plant, np.arange(kept, N), design.dt_s, delay_periods=sc.delay_periods)
        product = gain["m_peak"] * resid.total
        steps.append({"kept": kept, "stable": gain["stable"], "m_peak": gain["m_peak"], "residual": resid.total,
                      "product": product})
        if (gain["stable"] and product < 1.0) or kept == N:
            break
        kept = min(2 * kept, N)
    total_s = time.perf_counter() - t0
    rel = Path(path).resolve()
    rel = rel.relative_to(REPO) if rel.is_relative_to(REPO) else rel
    return figure("design_verify_time",
                  f"largest shipped model {rel} ({n_dof} DOF): design + every mode, the lowest {kept} in the "
                  f"sampled loop, the other {N - kept} by small gain (||M|| sampled: an estimate)",
                  total_s, "s", None, baseline=NO_BASELINE, limit=LIMIT_S, baseline_status="none", n_dof=n_dof,
                  design_s=design_s, modal_all_s=modal_s, kept_modes=kept, elastic_modes=N,
                  small_gain_product=product, ours_stable=bool(steps[-1]["stable"] and product < 1.0),
                  steps=steps)
