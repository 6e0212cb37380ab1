"""P3: controller design time and verdict versus model size (FE cantilever beams).

Plant: a steel strip cantilever (L = 1 m, 50 x 5 mm: EI = 109.375 N m^2,
rho A = 1.9625 kg/m) with ``n_el`` Euler-Bernoulli elements (2 n_el DOFs), Rayleigh
damping with 1 % in mode 1 and 2 % in mode 2 (every mode damped: the higher modes more),
force actuators at the tip and at mid-span, a tip displacement sensor.

Ours (timed, one process): modal analysis (ARPACK shift-invert for large sparse models)
of the verification modes, modal state space, modal LQR on the ``r`` controlled modes
(``Q = I`` on ``[omega eta_c; eta_c']``, twice the modal energy) and its verification on
the verification modes (all modes up to 200 DOF, the lowest 100 beyond), plus the
proportional-damping certificate for the modes beyond: with Rayleigh damping
``Phi^T C Phi`` is diagonal for *all* modes and the gain acts through the modal filter
of the controlled modes only, so the closed loop is block triangular and every mode not
in the verification model keeps its open-loop pole (``zeta = alpha/2w + beta w/2 > 0``).
For models up to 200 DOF the verdict is also cross-checked (untimed) on the physical
closed loop ``eig(A - B K_phys)``. IMSC case: 1000 elements, 20 controlled modes, 20
actuators (IMSC needs as many actuators as controlled modes).

Baseline: ``control.lqr(A, B, Q, R, method=...)`` (python-control) on the full physical
model (2 n states) with the *same* cost, i.e. ``Q = blockdiag(M Phi_c Omega_c^2 Phi_c^T M,
M Phi_c Phi_c^T M)``, for ``method="scipy"`` and ``"slycot"``, each in a subprocess with
a time cap on the ``lqr`` call. Reported: "ok" with its time, "failed" (exception text),
"unstable" (``max Re eig(A - B K) > 0``, value reported) or "timeout". Only the ``lqr``
call is timed for the baseline (model assembly and its eigenvalue check are not).

Absolute target (full run only, :mod:`bench.design_targets`): design + full-model
verification of the largest shipped model (``config/``) and of a 10 000-DOF cantilever in
< 10 s (records ``design_verify_time``, no baseline). The smoke run leaves them out: it
keeps to the baseline comparisons (``test/test_bench_smoke.py`` checks their statuses);
``test/test_bench_floors.py`` runs them on a small beam.
"""
from __future__ import annotations

import json
import math
import queue
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from .common import figure, python_executable, time_once

NAME = "p3_design_scale"
BEAM = {"length_m": 1.0, "EI_n_m2": 109.375, "rho_A_kg_m": 1.9625}
ZETA = (0.01, 0.02)                 # Rayleigh: ratio in modes 1 and 2
CANTILEVER_BETA_L = (1.875104069, 4.694091133)
R_WEIGHT = 1e-2                     # control weight (both LQR and IMSC)
FULL_VERIFY_DOF = 200               # all modes verified up to this many DOFs
VERIFY_MODES = 100                  # otherwise the lowest this many
PHYSICAL_CHECK_DOF = 200            # untimed physical-model cross-check up to this many DOFs
CASES = ({"n_el": 10, "r": 10, "method": "lqr"}, {"n_el": 50, "r": 10, "method": "lqr"},
         {"n_el": 100, "r": 10, "method": "lqr"}, {"n_el": 500, "r": 10, "method": "lqr"},
         {"n_el": 1000, "r": 10, "method": "lqr"}, {"n_el": 1000, "r": 20, "method": "imsc"})
SMOKE_CASES = ({"n_el": 10, "r": 6, "method": "lqr"}, {"n_el": 50, "r": 10, "method": "imsc"})
CAP_S, SMOKE_CAP_S = 60.0, 20.0
BASELINE_METHODS = ("scipy", "slycot")


# --------------------------------------------------------------------------- the plant

def rayleigh_coefficients() -> tuple[float, float]:
    """Rayleigh (alpha, beta) from the analytic cantilever frequencies of modes 1, 2."""
    from structctl_ros.core.model.damping import rayleigh_coefficients_for

    c = math.sqrt(BEAM["EI_n_m2"] / (BEAM["rho_A_kg_m"] * BEAM["length_m"] ** 4))
    w1, w2 = (bl ** 2 * c for bl in CANTILEVER_BETA_L)
    return rayleigh_coefficients_for(w1, w2, *ZETA)


def plant(n_el: int, n_actuators: int = 2):
    """Damped beam model, actuators and sensors.

    Parameters
    ----------
    n_el : int, number of elements
    n_actuators : int
        2: tip and mid-span; otherwise ``n_actuators`` evenly spaced at ``L k / n``.

    Returns
    -------
    model : StructuralModel; actuators : list of Actuator; sensors : list of Sensor;
    rayleigh : (alpha, beta)
    """
    from structctl_ros.core.model import channels as io, damping
    from structctl_ros.core.model.fem import beam_model

    L = BEAM["length_m"]
    alpha, beta = rayleigh_coefficients()
    model = damping.rayleigh_damping(beam_model(n_elements=n_el, **BEAM), alpha=alpha, beta=beta)
    xs = (L, 0.5 * L) if n_actuators == 2 else tuple(L * (k + 1) / n_actuators for k in range(n_actuators))
    acts = [io.actuator_at_point(model, f"f{k}@{x:.3f}", x) for k, x in enumerate(xs)]
    sens = [io.sensor_at_point(model, "tip", L, "displacement")]
    return model, acts, sens, (alpha, beta)


def verification_modes(n_dof: int) -> int:
    """Number of modes in the verification model."""
    return n_dof if n_dof <= FULL_VERIFY_DOF else min(VERIFY_MODES, n_dof - 1)


# --------------------------------------------------------------------------- ours

def our_design(model, acts, sens, rayleigh, r: int, method: str) -> dict:
    """Modal analysis + modal LQR / IMSC on ``r`` modes + verification (the timed work).

    Returns
    -------
    dict
        ``K_modal`` (m, 2r) on ``[eta_c; eta_c']``, ``basis``, ``max_re`` over the
        verification model, ``n_verified`` modes, ``certificate`` (bool: the modes beyond
        are decoupled and damped), ``stable`` (bool).
    """
    from structctl_ros.core.control.lqr import closed_loop_check, modal_lqr
    from structctl_ros.core.control.modal_control import imsc
    from structctl_ros.core.errors import DesignError
    from structctl_ros.core.model.modal import modal_analysis
    from structctl_ros.core.model.statespace import modal_state_space

    nv = verification_modes(model.n_dof)
    basis = modal_analysis(model, n_modes=nv)
    ss = modal_state_space(model, basis, acts, sens)
    modes = np.arange(r)
    Bm = ss.B[nv:]
    omega = basis.frequencies_rad_s
    if method == "lqr":
        try:
            res = modal_lqr(omega, Bm, R_WEIGHT, modes=modes, damping_ratios=basis.modal_damping)
            K_modal, poles = res.K_modal, res.full_closed_loop_poles
        except DesignError as exc:  # verification failed: still report the verdict
            return {"error": str(exc), "stable": False, "max_re": None, "basis": basis,
                    "n_verified": nv, "certificate": False, "K_modal": None}
    else:
        res = imsc(omega, Bm, R_WEIGHT, modes=modes, damping_ratios=basis.damping_ratios)
        K_modal = res.actuator_gain
        K_full = np.zeros((Bm.shape[1], 2 * nv))
        K_full[:, np.concatenate([modes, nv + modes])] = K_modal
        poles = np.linalg.eigvals(ss.A - ss.B @ K_full)
    max_re = float(np.max(poles.real))
    alpha, beta = rayleigh
    beyond = model.n_dof - nv
    certificate = beyond == 0 or (basis.is_proportionally_damped and (alpha > 0 or beta > 0))
    return {"K_modal": K_modal, "basis": basis, "max_re": max_re, "n_verified": nv,
            "certificate": bool(certificate), "stable": bool(max_re < 0 and certificate)}


def physical_gain(model, basis, K_modal, r: int) -> np.ndarray:
    """``K_phys = K_modal blockdiag(W, W)``, ``W = Phi_c^T M`` (m, 2n)."""
    from structctl_ros.core.control.modal_control import modal_to_physical_gain

    return modal_to_physical_gain(K_modal, model.mass, basis.shapes, np.arange(r))


def physical_max_re(model, acts, sens, K_phys) -> float:
    """``max Re eig(A - B K_phys)`` of the physical closed loop (2n states, dense)."""
    from structctl_ros.core.model.statespace import physical_state_space

    ss = physical_state_space(model, acts, sens)
    return float(np.max(np.linalg.eigvals(ss.A - ss.B @ K_phys).real))


# --------------------------------------------------------------------------- baseline

def _physical_problem(n_el: int, n_act: int, r: int, method: str):
    """Physical (A, B), the same-cost (Q, R) and the plant pieces."""
    from structctl_ros.core.model.modal import modal_analysis
    from structctl_ros.core.model.statespace import physical_state_space

    model, acts, sens, _ = plant(n_el, n_act)
    ss = physical_state_space(model, acts, sens)
    basis = modal_analysis(model, n_modes=r)
    mphi = np.asarray(model.mass @ basis.shapes)                     # (n, r)
    n = model.n_dof
    Q = np.zeros((2 * n, 2 * n))
    Q[:n, :n] = (mphi * basis.frequencies_rad_s ** 2) @ mphi.T
    Q[n:, n:] = mphi @ mphi.T
    Q = 0.5 * (Q + Q.T)
    m = ss.B.shape[1]
    if method == "imsc":   # IMSC weights the modal forces f = Bm u: R_u = Bm^T R_f Bm
        Bmod = basis.shapes.T @ np.column_stack([a.influence for a in acts])
        R = R_WEIGHT * Bmod.T @ Bmod
    else:
        R = R_WEIGHT * np.eye(m)
    return np.array(ss.A), np.array(ss.B), Q, 0.5 * (R + R.T)


def _emit(**msg) -> None:
    print(json.dumps(msg), flush=True)


def baseline_worker(spec: dict) -> None:
    """Subprocess body: build the physical problem, ``READY``, time ``control.lqr``, verdict."""
    import control

    A, B, Q, R = _physical_problem(spec["n_el"], spec["n_act"], spec["r"], spec["method"])
    _emit(stage="ready", n_states=A.shape[0])
    t0 = time.perf_counter_ns()
    try:
        K, _, _ = control.lqr(A, B, Q, R, method=spec["solver"])
    except Exception as exc:  # noqa: BLE001 - reported as the baseline's failure
        _emit(stage="solved", status="failed", time_s=(time.perf_counter_ns() - t0) * 1e-9,
              error=f"{type(exc).__name__}: {exc}"[:500])
        return
    _emit(stage="solved", status="ok", time_s=(time.perf_counter_ns() - t0) * 1e-9)
    K = np.asarray(K)
    max_re = float(np.max(np.linalg.eigvals(A - B @ K).real))
    K_ours = np.load(spec["k_ours"]) if spec.get("k_ours") else None
    gain_diff = None if K_ours is None else float(np.linalg.norm(K - K_ours) / np.linalg.norm(K_ours))
    _emit(stage="verdict", status="unstable" if max_re >= 0 else "ok", max_re=max_re,
          gain_rel_diff=gain_diff)


def _reader(stream, q: queue.Queue) -> None:
    for line in stream:
        try:
            q.put(json.loads(line))
        except json.JSONDecodeError:
            pass
    q.put(None)


def _wait(q: queue.Queue, stage: str, timeout_s: float):
    deadline = time.monotonic() + timeout_s
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            return "timeout"
        try:
            msg = q.get(timeout=left)
        except queue.Empty:
            return "timeout"
        if msg is None:
            return "died"
        if msg.get("stage") == stage:
            return msg


def run_baseline(spec: dict, cap_s: float, *, setup_s: float = 300.0, verify_s: float = 300.0) -> dict:
    """Run :func:`baseline_worker` in a subprocess; ``lqr`` gets ``cap_s`` seconds.

    Returns
    -------
    dict
        ``status`` in {"ok", "failed", "unstable", "timeout", "crashed"}, ``time_s`` (when the
        solve finished), ``error``, ``max_re``, ``gain_rel_diff``, ``cap_s``.
    """
    cmd = [python_executable(), "-m", "bench.p3_design_scale", "--baseline-worker", json.dumps(spec)]
    err = tempfile.TemporaryFile(mode="w+")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, text=True,
                            cwd=str(Path(__file__).resolve().parents[1]))
    q: queue.Queue = queue.Queue()
    threading.Thread(target=_reader, args=(proc.stdout, q), daemon=True).start()
    out = {"status": "crashed", "time_s": None, "error": None, "max_re": None,
           "gain_rel_diff": None, "cap_s": cap_s}
    try:
        for stage, limit in (("ready", setup_s), ("solved", cap_s), ("verdict", verify_s)):
            msg = _wait(q, stage, limit)
            if msg == "timeout":
                out["status"] = "timeout" if stage == "solved" else out["status"]
                if stage == "verdict":
                    out["error"] = f"closed-loop eigenvalue check exceeded {verify_s:g} s"
                elif stage == "ready":
                    out["error"] = f"model assembly exceeded {setup_s:g} s"
                break
            if msg == "died":
                if stage != "verdict" or out["status"] != "ok":
                    out["status"] = "crashed"
                proc.wait()
                err.seek(0)
                out["error"] = err.read()[-500:]
                break
            if stage == "solved":
                out.update(status=msg["status"], time_s=msg["time_s"], error=msg.get("error"))
                if msg["status"] != "ok":
                    break
            elif stage == "verdict":
                out.update(status=msg["status"], max_re=msg["max_re"], gain_rel_diff=msg["gain_rel_diff"])
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()
        err.close()
    return out


# --------------------------------------------------------------------------- benchmark

def _case(case: dict, cap_s: float, tmpdir: Path) -> list[dict]:
    n_el, r, method = case["n_el"], case["r"], case["method"]
    n_act = r if method == "imsc" else 2
    model, acts, sens, rayleigh = plant(n_el, n_act)
    t_ours, ours = time_once(lambda: our_design(model, acts, sens, rayleigh, r, method))
    label = f"beam n_el={n_el} ({2 * n_el} DOF, {4 * n_el} states), {method} r={r}, m={n_act}"
    details = {"ours_stable": ours["stable"], "ours_max_re_verified": ours["max_re"],
               "ours_verified_modes": ours["n_verified"], "ours_certificate_beyond": ours["certificate"],
               "ours_error": ours.get("error"), "n_dof": model.n_dof, "n_states_full": 2 * model.n_dof}
    k_path = None
    if ours["K_modal"] is not None:
        K_phys = physical_gain(model, ours["basis"], ours["K_modal"], r)
        k_path = tmpdir / f"k_{n_el}_{method}.npy"
        np.save(k_path, K_phys)
        if model.n_dof <= PHYSICAL_CHECK_DOF:
            details["ours_physical_max_re"] = physical_max_re(model, acts, sens, K_phys)
    recs = []
    for solver in BASELINE_METHODS:
        spec = {"n_el": n_el, "n_act": n_act, "r": r, "method": method, "solver": solver,
                "k_ours": str(k_path) if k_path else None}
        b = run_baseline(spec, cap_s)
        base_time = b["time_s"] if b["status"] in ("ok", "unstable") else None
        recs.append(figure(
            "design_time", f"{label} vs control.lqr({solver})", t_ours, "s", base_time,
            baseline=f"python-control {__import__('control').__version__} lqr(method={solver!r}) on "
                     f"the physical model, same cost, cap {cap_s:g} s",
            baseline_status=b["status"], baseline_error=b["error"], baseline_max_re=b["max_re"],
            baseline_gain_rel_diff=b["gain_rel_diff"], baseline_cap_s=cap_s, **details))
    return recs


def run(smoke: bool) -> list[dict]:
    """P3 records: one per (case, baseline solver)."""
    cases, cap = (SMOKE_CASES, SMOKE_CAP_S) if smoke else (CASES, CAP_S)
    model, acts, sens, rayleigh = plant(4)
    for method in ("lqr", "imsc"):  # warm-up: imports and first-call costs are not timed
        our_design(model, acts, sens, rayleigh, 2, method)
    records = []
    with tempfile.TemporaryDirectory(prefix="p3_") as tmp:
        for case in cases:
            records += _case(case, cap, Path(tmp))
        if not smoke:
            from . import design_targets

            records += design_targets.records(Path(tmp))
    return records


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--baseline-worker":
        baseline_worker(json.loads(sys.argv[2]))
    else:
        from .run_all import main
        sys.exit(main(["--only", "P3", *sys.argv[1:]]))
