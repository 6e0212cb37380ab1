"""Scenario -> Design: the one place a scenario's ``controller`` / ``estimator`` sections
become a design, certified on the loop as it runs.

``core.scenario.design_arguments`` maps the configuration onto the keyword arguments of
:func:`~structctl_ros.core.control.design.design_from_model` and builds the modal
verification model (all its modes). The loop as it runs adds the actuators' dynamics
(``actuators[i].dynamics``) and the computation delay (``controller.delay``):

* **design model**: without either, the design of ``design_from_model`` (continuous-time
  laws on the controlled modes). With either, the model the design is made on is the
  controlled modes with the actuator states appended, sampled with the delay and
  augmented with the commands still in flight (``delay.augment_held_input``); laws with a
  registered ``design_executed`` (LQR) are designed on it, the others keep their
  structural gain (zero on the actuator and held states); the estimator is designed on
  the modes + actuators and steps with the delay.
* **certificate**: whatever the design model, the verdict is that of the sampled loop as
  executed (``sampled_verification``): the full modal plant with its actuators, exact
  ZOH, the runtime estimator and law as they step, the delay. A design whose sampled loop
  is unstable is refused (DesignError naming the sampled poles and the design-time
  certificate's) unless ``allow_unstable``. The certificate also carries the delay margin.
  A law with memory (``LawEntry.design_check`` False: the integrator of ``integral``) is judged
  by the sampled loop alone (the gain alone is not its loop). A nonlinear law (bang-bang,
  bang-off-bang, on-off: ``LawEntry.nonlinear``) is certified by the sampled loop of its linear
  region plus a simulation of the law on the same loop (:mod:`.nonlinear_check`), which must
  pass too; the certificate (``law_check``) and the design report say so.

The options of the laws and estimators beyond ``design_from_model``'s own keywords
(``registry.option_keys()``: ``reference``, ``boundary_layer``, ``observer_poles`` ...) are passed
to it as ``law_options``. For ``estimator.filter_form: interpolation`` (``modal_filter``) the
interpolation-form modal filter of the sensor array (:func:`~.modal_filter.state_filter`: the
sensors' positions and kinds, the verification basis, the controlled modes) is passed as
``sensor_array_filter``.

So ``structctl design``, ``structctl run``, the launch file, the fault drills and the tests
all design and certify alike.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from ..errors import DesignError
from ..model.actuators import actuator_to_dict, augment_with_actuators
from ..model.fem import LineInterpolation
from ..model.statespace import StateSpaceModel
from ..scenario import design_arguments
from . import registry
from .delay import augment_held_input, design_delay_margin
from .design import Design, design_from_model
from .modal_filter import state_filter
from .nonlinear_check import nonlinear_check
from .results import LoopCertificate, log_poles
from .sampled_verification import controller_for, sampled_loop, verify_sampled
from .spillover import controlled_indices

__all__ = ["design_for_scenario", "executed_plant", "MARGIN_SCAN_PERIODS"]

#: the delay margin is searched up to this many periods beyond the assumed delay (a larger
#: margin is reported as this bound, ``margin_bounded`` False), on a grid of
#: ``MARGIN_STEP_PERIODS`` (an unstable window narrower than that is not seen), bisected to
#: ``MARGIN_TOL_PERIODS``
MARGIN_SCAN_PERIODS = 10.0
MARGIN_STEP_PERIODS = 0.1
MARGIN_TOL_PERIODS = 1e-4


def _actuated(plant, scenario):
    """``(ActuatedModel, models)``: the verification model with the scenario's actuator
    dynamics (its copy when every actuator is ideal: ``models`` all None)."""
    dyn = tuple(scenario.actuator_dynamics) or (None,) * plant.n_inputs
    return augment_with_actuators(plant, dyn), dyn


def executed_plant(scenario) -> StateSpaceModel:
    """The full modal verification model of ``scenario`` with its actuators' dynamics (inputs:
    the commands): the plant the certificate is about, before sampling and delay."""
    plant, _ = design_arguments(scenario)
    return _actuated(plant, scenario)[0].model


def _sensor_array_filter(scenario, plant, kwargs: dict) -> np.ndarray | None:
    """``W`` (2r, p) of :func:`~.modal_filter.state_filter` for ``filter_form: interpolation``
    on a beam / rod whose sensors all have a position ``x_m`` (in the plant's output order);
    None otherwise (the ``modal_filter`` estimator then names what is missing)."""
    if (kwargs.get("law_options") or {}).get("filter_form") != "interpolation":
        return None
    sensors = list(scenario.config.get("sensors") or ())
    if (not isinstance(scenario.structure.point_interpolation, LineInterpolation) or not sensors
            or any(s.get("x_m") is None for s in sensors)):
        return None
    return state_filter(scenario.structure, plant.basis, [s["x_m"] for s in sensors], [s["kind"] for s in sensors],
                        modes=kwargs["controlled_modes"])


def _reduced(model, idx: np.ndarray) -> StateSpaceModel:
    """``model`` restricted to the states ``idx`` (truncation; no disturbances)."""
    A = np.asarray(model.A)[np.ix_(idx, idx)]
    p, m = model.C.shape[0], model.B.shape[1]
    return StateSpaceModel(A, model.B[idx], np.zeros((idx.size, 0)), model.C[:, idx], model.D, np.zeros((p, 0)),
                           state_names=tuple(model.state_names[i] for i in idx), input_names=model.input_names,
                           output_names=model.output_names)


def _executed_design(base: Design, plant, actuated, delay: float, kwargs: dict):
    """The design on the controlled modes + actuator states with the delay (see the module doc).

    Returns ``(Design without certificate, (poles_s, description) of its design model)``.
    """
    N, m = plant.n_states // 2, plant.n_inputs
    modes, dt = np.asarray(base.modes, dtype=int), base.dt_s
    r = modes.size
    idx_c, idx_r, _ = controlled_indices(N, modes)
    full = actuated.model
    idx = np.concatenate([idx_c, np.arange(2 * N, full.n_states)])
    nr = idx.size
    red = _reduced(full, idx)
    held = augment_held_input(red.A, red.B, dt, delay_periods=delay)
    executed = [k for k in base.gains if base.law_signals[k] == registry.STATE
                and registry.law(k).design_executed is not None]
    q = held.n_lags if executed else 0
    nsd = nr + q * m
    omega = np.sqrt(np.maximum(-np.diag(np.asarray(plant.A)[N:, :N]), 0.0))
    options = {"state_weight": kwargs.get("state_weight"), "control_weight": kwargs.get("control_weight", 1.0),
               "poles": kwargs.get("poles"), "output_gain": kwargs.get("output_gain"),
               "input_limits": base.input_limits, **dict(kwargs.get("law_options") or {})}
    problem = registry.ExecutedProblem(Phi=held.Phi, Gamma=held.Gamma, omega_c=omega[modes],
                                       actuator_weight=actuated.energy_weight[np.ix_(idx, idx)], n_held=q,
                                       dt_s=dt, delay_periods=delay, options=options)
    gains, residuals = {}, dict(base.residuals)
    for name, gain in base.gains.items():
        if base.law_signals[name] == registry.OUTPUT:
            gains[name] = gain
        elif name in executed:
            gains[name], law_residuals = registry.law(name).design_executed(problem)
            residuals.update(law_residuals)
        else:
            gains[name] = _padded(gain, nsd)
    parameters = {name: {key: _padded(value, nsd) if key in registry.law(name).state_keys else value
                         for key, value in params.items()}
                  for name, params in (getattr(base, "law_parameters", None) or {}).items()}
    est_entry = registry.estimator(base.estimator_kind)
    est = {}
    Qw = np.asarray(base.process_noise)[r:, r:]
    G = np.zeros((nr, r))
    G[r:2 * r] = np.eye(r)
    if est_entry.provides_estimate:
        pb = registry.DesignProblem(
            A=full.A, B=full.B, C=full.C, D=full.D, modes=modes, idx_c=idx, Ac=red.A, Bc=red.B, Cc=red.C,
            omega_rad_s=omega, modal_damping=-np.asarray(plant.A)[N:, N:], dt_s=dt,
            stability_tol=float(kwargs.get("stability_tol", 0.0)), options=options, delay_periods=delay,
            output_names=tuple(plant.output_names), sensor_array_filter=kwargs.get("sensor_array_filter"),
            controller_gain=gains[base.default_law] if base.law_signals[base.default_law] == registry.STATE else None)
        est, est_residuals = est_entry.design(pb, registry.Noise(G=G, Qw=Qw, Rv=np.asarray(base.measurement_noise)))
        residuals.update(est_residuals)
    noise = np.zeros((nsd, nsd))
    noise[:nr, :nr] = G @ Qw @ G.T
    T = np.zeros((full.n_states, nsd))
    T[idx, np.arange(nr)] = 1.0
    names = red.state_names + tuple(f"{u}[k-{j}]" for j in range(1, q + 1) for u in plant.input_names)
    K0 = gains[base.default_law]
    spill = {"control": float(np.linalg.norm(np.asarray(plant.B)[idx_r] @ K0[:, :2 * r], 2))
             if idx_r.size and base.law_signals[base.default_law] == registry.STATE else 0.0,
             "observation": float(np.linalg.norm(np.asarray(plant.C)[:, idx_r], 2)) if idx_r.size else 0.0}
    what = (f"controlled modes {[int(i) + 1 for i in modes]} + {nr - 2 * r} actuator state(s) + {q} held "
            f"command(s), sampled with a {delay:g}-period delay")
    design = dataclasses.replace(base, gains=gains, estimator=est, design_to_model=T, process_noise=noise,
                                 residuals=residuals, spillover=spill, state_names=names,
                                 delay_periods=float(delay), n_held=q,
                                 **({"law_parameters": parameters} if parameters else {}),
                                 metadata={**dict(base.metadata or {}), "design_model": what})
    z = np.linalg.eigvals(sampled_loop(red, controller_for(design), dt, delay_periods=delay).Phi_cl)
    return design, (log_poles(z, dt), f"sampled design model ({what})")


def _padded(matrix: np.ndarray, n: int) -> np.ndarray:
    """``matrix`` (k, c <= n) with zero columns appended up to ``n``: a gain on the controlled modes
    as a gain on the design state with its actuator and held states."""
    out = np.zeros((matrix.shape[0], n))
    out[:, :matrix.shape[1]] = matrix
    return out


def _zero_delay_check(plant, design) -> tuple[np.ndarray, str]:
    """``(poles_s, description)`` of the zero-delay sampled loop, the design-time check of a law
    whose gain alone is not its loop."""
    z = np.linalg.eigvals(sampled_loop(plant, controller_for(design), design.dt_s).Phi_cl)
    return log_poles(z, design.dt_s), "zero-delay sampled loop (the law has memory: its gain alone is not the loop)"


def design_for_scenario(scenario, **overrides) -> Design:
    """Design the scenario's ``controller`` / ``estimator`` sections and certify the loop as it runs.

    Parameters
    ----------
    scenario : Scenario
    **overrides
        Keyword arguments of ``design_from_model`` replacing the ones from the config
        (e.g. ``allow_unstable=True``, ``control_weight=1.0``, ``estimator="discrete_kalman"``);
        applied by ``design_arguments`` before its joint noise normalization.

    Returns
    -------
    Design
        ``stability`` is "stable" only if the sampled loop as executed is (and, without
        actuator dynamics and delay, the continuous-time check of ``design_from_model``);
        ``certificate`` holds the sampled poles, the delay assumed and the delay margin;
        ``actuator_models`` the actuators it was made for; ``delay_periods`` and ``n_held``
        the loop timing its runtime steps with.

    Raises
    ------
    ConfigError
        ``controller.method: none`` or out-of-range mode numbers (``design_arguments``).
    DesignError
        A failed design, an unstable design-time check (``design_from_model``), or an
        unstable sampled loop as executed (naming its poles, z and s, and the design-time
        certificate's), unless ``allow_unstable``.
    """
    plant, kwargs = design_arguments(scenario, **overrides)
    options = {k: kwargs.pop(k) for k in registry.option_keys() if k in kwargs}
    if options:
        kwargs["law_options"] = options
    kwargs["sensor_array_filter"] = _sensor_array_filter(scenario, plant, kwargs)
    allow = bool(kwargs.get("allow_unstable", False))
    tol = float(kwargs.get("stability_tol", 0.0))
    delay = float(scenario.delay_periods)
    actuated, dyn = _actuated(plant, scenario)
    models = tuple(actuator_to_dict(a) for a in dyn)
    primary = registry.law(kwargs.get("method", "lqr"), field="controller.method")
    if all(a is None for a in dyn) and delay == 0 and primary.design_check:
        base = design_from_model(plant, **kwargs)
        design = dataclasses.replace(base, actuator_models=models)
        loop_plant, design_check = plant, None
    elif all(a is None for a in dyn) and delay == 0:
        base = design_from_model(plant, **{**kwargs, "allow_unstable": True})
        design = dataclasses.replace(base, actuator_models=models)
        loop_plant, design_check = plant, _zero_delay_check(plant, design)
    else:
        base = design_from_model(plant, **{**kwargs, "allow_unstable": True})
        design, design_check = _executed_design(base, plant, actuated, delay, kwargs)
        design = dataclasses.replace(design, actuator_models=models)
        loop_plant = actuated.model
    ver = verify_sampled(loop_plant, design, stability_tol=tol, design_check=design_check)
    if not ver.stable and not allow:
        raise DesignError(ver.refusal_message())
    check = nonlinear_check(loop_plant, design, n_modes=plant.n_states // 2) if primary.nonlinear else None
    if check is not None and not check.passed and not allow:
        raise DesignError(f"controller.method {primary.name!r}: expected the nonlinear law to bring the "
                          f"structure into its linear region on the loop as executed, got: {check.description}")
    margin = design_delay_margin(loop_plant, design, max_periods=delay + MARGIN_SCAN_PERIODS,
                                 scan_step_periods=MARGIN_STEP_PERIODS, tol_periods=MARGIN_TOL_PERIODS,
                                 stability_tol=tol, start_radius=ver.spectral_radius)   # the same loop
    cert = LoopCertificate(
        poles_z=ver.poles_z, dt_s=design.dt_s, delay_periods=delay, stable=ver.stable,
        spectral_radius=ver.spectral_radius, stability_tol=tol, design_check=ver.continuous_check,
        design_check_stable=ver.continuous_stable,
        margin_periods=float(margin.margin_periods if margin.bounded else margin.bracket_periods[0]),
        margin_bounded=margin.bounded, margin_lower_periods=margin.lower_periods, description=ver.description,
        law_check="" if check is None else check.description, law_check_passed=check is None or check.passed)
    # the sampled loop as executed decides (with the simulated check of a nonlinear law); a design
    # of design_from_model must also pass its own check
    checks = ([ver.stable, cert.law_check_passed]
              + ([] if design_check is not None else [base.stability == "stable"]))
    meta = {**dict(design.metadata or {}), "sampled_verification": ver.description}
    changes = {"certificate": cert, "stability": "stable" if all(checks) else "unstable", "metadata": meta}
    if design_check is not None:    # the design model is sampled: the certificate's poles are the verdict
        poles = ver.poles_s[np.isfinite(ver.poles_s.real)]     # a deadbeat pole (z = 0) has no s pole
        changes.update(closed_loop_poles=poles,
                       spillover={**design.spillover, "least_stable_real": float(np.max(poles.real))})
        meta["verification"] = f"sampled loop as executed on the full model (log z / dt): {ver.description}"
    if check is not None:
        meta["nonlinear_check"] = check.description
        meta["verification"] = (f"{meta.get('verification', '')}; nonlinear law {primary.name!r}: these are the "
                                f"poles of its linear region; {check.description}")
    return dataclasses.replace(design, **changes)
