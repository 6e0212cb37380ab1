"""The certificate covers the loop that actually runs (issue 15), on the live node suite.

* **Lockstep**: the plant simulates the loop the design is certified for -- the actuators'
  dynamics and the configured ``controller.delay`` -- and the estimator pairs each ``y_k``
  with the previous command, as the runtime expects: the live trace equals the offline loop
  with the same delay (``simulate_closed_loop(..., delay_periods=...)``) to 1e-9, and it is
  not the zero-delay loop. With ``inject_delay_s`` the lockstep plant adds that delay
  exactly: the trace is the offline loop with the summed delay, and the supervisor judges
  the simulated delay against the design's margin.
* **Real time** on a slowed plant (``suite.drills.Drill``): ``inject_delay_s`` holds every
  command back by that wall time. Beyond the design's delay margin the supervisor goes to
  safe mode with a ``latency_margin`` fault naming both figures and refuses to arm; below
  it the loop arms and runs. The figures are in sample periods of the slowed plant (the
  chain's latency is not slowed), shown in seconds of loop time.

Every wait is on an event (a state, a fault, a file); timeouts are bounds only.
"""
from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from _node_helpers import REPO, TIMEOUT_S, Processes, run_cli

pytestmark = [pytest.mark.ros, pytest.mark.slow]

AMD = REPO / "config" / "amd_building.yaml"

#: a small building: 3 stories, actuators on the first and the top floor, a computation delay
SMALL_BUILDING = """\
name: small_building_delayed
description: "3-story shear building, two actuators, computation delay {delay} period(s)"
structure: {{type: shear_building, floors: 3, mass_kg: 1.0e+5, stiffness_n_m: 1.0e+8}}
damping: {{type: modal, ratio: 0.02}}
model: {{coordinates: physical}}
actuators:
  - {{name: act1, dof: 0, limit_n: 1.0e+6}}
  - {{name: act3, dof: 2, limit_n: 1.0e+6}}
sensors:
  - {{name: d1, dof: 0, kind: displacement, noise_std: 1.0e-4}}
  - {{name: d3, dof: 2, kind: displacement, noise_std: 1.0e-4}}
  - {{name: v3, dof: 2, kind: velocity, noise_std: 1.0e-3}}
disturbance: {{type: ground_motion, record: el_centro_1940, scale: 1.0}}
simulation: {{rate_hz: 200, duration_s: 2.0, seed: 3}}
controller: {{method: lqr, control_weight: 1.0e-8, delay: {delay}}}
estimator: {{method: {estimator}, process_noise: 1.0e+6}}
"""


@pytest.fixture
def procs(tmp_path, ros_domain):
    p = Processes(tmp_path)
    yield p
    p.kill_all()


def _small_building(tmp_path: Path, delay: float, estimator: str) -> Path:
    path = tmp_path / f"small_building_{delay:g}_{estimator}.yaml"
    path.write_text(SMALL_BUILDING.format(delay=delay, estimator=estimator))
    return path


def _max_diff(trace: dict, ref, keys=("y", "u", "x")) -> dict[str, float]:
    assert all(trace[k].shape == getattr(ref, k).shape for k in keys), \
        {k: (trace[k].shape, getattr(ref, k).shape) for k in keys}
    return {k: float(np.max(np.abs(trace[k] - getattr(ref, k)))) for k in keys}


def _stats(run_dir: Path, node: str) -> dict:
    return json.loads((run_dir / f"{node}.json").read_text())["stats"]


# ------------------------------------------------------------------------------ lockstep
@pytest.mark.parametrize("case", ["small_delay_1_kalman_bucy", "small_delay_1.5_discrete_kalman", "amd_building"])
def test_lockstep_live_loop_equals_the_offline_loop_with_its_delay(procs, tmp_path, case):
    from structctl_ros.core.control.artifact import load_design
    from structctl_ros.core.scenario import load_scenario
    from structctl_ros.core.sim.closed_loop import simulate_closed_loop
    from structctl_ros.bag.reader import BagReader
    from structctl_ros.nodes.stamps import stamp_to_ns
    from structctl_ros.suite.processes import load_trace

    if case == "amd_building":
        config, duration = AMD, 1.0
    else:
        _, _, delay, estimator = case.split("_", 3)
        config, duration = _small_building(tmp_path, float(delay), estimator), 1.0
    scenario = load_scenario(config)
    assert scenario.delay_periods > 0
    run_dir, bag = tmp_path / "run", tmp_path / "bag"
    # what the plant applies, from the bag: its recorder is a reader the run waits for (a probe
    # beside the run is not, and heard none of a lockstep second on a loaded machine)
    code, out = run_cli(["run", str(config), "--lockstep", "--duration", str(duration), "--run-dir",
                         str(run_dir), "--bag", str(bag), "--json"], procs)
    assert out, (procs.log_dir / "structctl.err").read_text()
    summary = json.loads(out)
    assert summary["healthy"] and code == 0, summary["problems"]
    applied = {stamp_to_ns(m.header.stamp): np.array(m.effort)
               for _, m in BagReader(bag).decoded(topics=["/applied"])}
    design = load_design(run_dir / "design.json")
    n = int(round(duration / scenario.dt_s))
    ref = simulate_closed_loop(scenario, design, n_steps=n, delay_periods=scenario.delay_periods)
    trace = load_trace(run_dir)
    assert np.max(np.abs(ref.u)) > 0 and np.max(np.abs(ref.x)) > 0   # not trivial
    diff = _max_diff(trace, ref)
    assert all(v <= 1e-9 for v in diff.values()), diff
    # the delay is simulated: the zero-delay loop is another trace
    undelayed = simulate_closed_loop(scenario, design, n_steps=n, delay_periods=0.0)
    assert np.max(np.abs(trace["u"] - undelayed.u)) > 1e-3 * np.max(np.abs(ref.u))
    est = _stats(run_dir, "estimator")
    assert est["force_source"] == "previous_command"
    assert est["previous_command_missing"] == 0 and est["foreign_commands"] == 0 and est["updates"] == n
    # the plant's applied force is the force on the structure just before t_k: the command in
    # effect then (u_{k-d-1}, d whole periods of the delay), through the actuators' dynamics
    d = int(np.floor(scenario.delay_periods))
    act = scenario.actuated
    assert len(applied) == n, len(applied)
    for k in range(n):
        stamp = int(round(k * scenario.dt_s * 1e9))
        u = trace["u"][k - d - 1] if k - d - 1 >= 0 else np.zeros(trace["u"].shape[1])
        force = u if act is None else act.force_state @ trace["x"][k] + act.force_input @ u
        np.testing.assert_allclose(applied[stamp], force, rtol=1e-12, atol=1e-9 * np.max(np.abs(ref.u)))
    sup = _stats(run_dir, "supervisor")
    assert sup["delay_within_margin"] is True, sup["delay_verdict"]


def _lockstep_suite(tmp_path: Path, config: Path, *, inject_s: float, duration_s: float):
    """A supervised lockstep suite whose plant injects ``inject_s``: ``(procs, run_dir, env)``."""
    from structctl_ros.core.control.artifact import save_design
    from structctl_ros.core.control.from_scenario import design_for_scenario
    from structctl_ros.core.scenario import load_scenario
    from structctl_ros.suite.composition import NODES, autostarts, process_order, supervisor_params, write_params
    from structctl_ros.suite.processes import node_environment, start_node

    run_dir = tmp_path / "run"
    run_dir.mkdir()
    sc = load_scenario(config)
    design = design_for_scenario(sc)
    design_path = save_design(design, run_dir / "design.json")
    params = write_params(run_dir / "params.yaml", config=config.resolve(), design=design_path.resolve(),
                          run_dir=run_dir.resolve(), law=design.default_law, lockstep=True, duration_s=duration_s,
                          nodes=list(NODES), supervisor=supervisor_params(sc.dt_s),
                          extra={"plant_sim": {"inject_delay_s": float(inject_s)}})
    env = node_environment()
    procs = {name: start_node(name, params, run_dir, env, autostart=autostarts(name, supervised=True))
             for name in process_order(list(NODES), bag=False, supervised=True, composed=False)}
    return procs, run_dir, env, sc, design


def test_lockstep_injected_delay_is_simulated_exactly_and_judged(tmp_path, ros_domain):
    """AMD building, designed for 0.5 periods: 0.25 periods more injected is 0.75 periods,
    within its margin (just under 1 period): the run is healthy and its trace is the offline
    loop at 0.75 periods, not the one at 0.5."""
    from structctl_ros.core.sim.closed_loop import simulate_closed_loop
    from structctl_ros.suite.processes import load_trace, stop_processes, wait_for_disarm, wait_for_done

    dt = 0.002
    procs, run_dir, _, sc, design = _lockstep_suite(tmp_path, AMD, inject_s=0.25 * dt, duration_s=1.0)
    try:
        outcome = wait_for_done(procs, run_dir, TIMEOUT_S * 3)
        assert outcome["done"], outcome
        assert wait_for_disarm(procs, run_dir, ["estimator", "controller", "plant_sim"], timeout_s=TIMEOUT_S)
    finally:
        stop_processes(procs)
    assert sc.dt_s == dt and sc.delay_periods == 0.5
    n = int(round(1.0 / dt))
    trace = load_trace(run_dir)
    assert float(trace["simulated_delay_periods"]) == pytest.approx(0.75, abs=1e-12)
    ref = simulate_closed_loop(sc, design, n_steps=n, delay_periods=0.75)
    diff = _max_diff(trace, ref)
    assert all(v <= 1e-9 for v in diff.values()), diff
    designed = simulate_closed_loop(sc, design, n_steps=n, delay_periods=0.5)
    assert np.max(np.abs(trace["u"] - designed.u)) > 1e-6 * np.max(np.abs(designed.u))
    sup = _stats(run_dir, "supervisor")
    assert sup["delay_within_margin"] is True and sup["delay_verdict"].startswith(
        "simulated delay 1.5 ms (0.75 periods) within the design's delay margin"), sup["delay_verdict"]
    assert sup["faults_total"] == 0, sup["faults"]


def test_lockstep_injected_delay_beyond_the_margin_is_a_latency_fault(tmp_path, ros_domain):
    from structctl_ros.suite.probe import Probe
    from structctl_ros.suite.processes import stop_processes

    dt = 0.002
    procs, run_dir, env, sc, design = _lockstep_suite(tmp_path, AMD, inject_s=0.75 * dt, duration_s=20.0)
    probe = Probe("certificate_probe", dt_s=dt)
    try:
        fault = probe.wait(lambda: next((f for f in list(probe.faults.values()) if f["kind"] == "latency_margin"),
                                        None), "the supervisor's latency_margin fault", TIMEOUT_S * 2)
        probe.wait(lambda: probe.state() == "safe_mode", "safe mode", TIMEOUT_S)
        reply = probe.trigger("/supervisor/arm", timeout_s=TIMEOUT_S)
    finally:
        probe.close()
        stop_processes(procs)
    cert = design.certificate
    assert 1.25 > cert.margin_periods and cert.margin_bounded
    m = re.fullmatch(r"simulated delay (?P<ms>[\d.]+) ms \((?P<p>[\d.]+) periods\) exceeds the design's delay "
                     r"margin (?P<margin_ms>[\d.]+) ms \((?P<margin_p>[\d.]+) periods\)", fault["detail"])
    assert m, fault["detail"]
    assert float(m["p"]) == 1.25 and float(m["ms"]) == 2.5
    assert float(m["margin_p"]) == pytest.approx(cert.margin_periods, rel=1e-3)
    assert float(m["margin_ms"]) == pytest.approx(1e3 * cert.margin_s, rel=1e-2)
    assert reply == f"refused: arm refused: {fault['detail']}", reply


# ------------------------------------------------------------------------------ real time
WALL_PERIOD_S = 0.1     # the slowed plant: 50 x slower than the 500 Hz config
MIN_SAMPLES = 20        # commands per judged p99 (2 s of wall time)


def _drill(tmp_path: Path, inject_periods: float):
    from structctl_ros.suite.drills import Drill

    return Drill(AMD, tmp_path / "run", wall_period_s=WALL_PERIOD_S, stale_after_periods=50.0,
                 node_params={"plant_sim": {"inject_delay_s": inject_periods * WALL_PERIOD_S},
                              "supervisor": {"delay_margin_min_samples": MIN_SAMPLES,
                                             "heartbeat_timeout_s": 10.0}})


def drill_design(drill):
    from structctl_ros.core.control.artifact import load_design

    return load_design(drill.run_dir / "design.json")


LATENCY = (r"latency p99 (?P<ms>[\d.]+) ms \((?P<p>[\d.]+) periods; (?P<wall_ms>[\d.]+) ms of wall time on a "
           r"plant running at (?P<factor>[\d.]+) x real time\)")


def _latency_figures(text: str, rest: str) -> dict[str, float]:
    m = re.fullmatch(LATENCY + rest, text)
    assert m, text
    return {k: float(v) for k, v in m.groupdict().items()}


def test_realtime_latency_beyond_the_margin_refuses_arming(tmp_path, ros_domain):
    """1.5 periods of the slowed plant injected (150 ms of wall time): the supervisor names the
    measured p99 and the margin, holds the structure in safe mode and refuses to arm."""
    from structctl_ros.suite.processes import load_trace

    drill = _drill(tmp_path, 1.5).start()
    p = drill.probe
    try:
        fault = p.wait(lambda: next((f for f in list(p.faults.values()) if f["kind"] == "latency_margin"), None),
                       "the supervisor's latency_margin fault", TIMEOUT_S * 2)
        p.wait(lambda: p.state() == "safe_mode", "safe mode", TIMEOUT_S)
        reply = p.trigger("/supervisor/arm", timeout_s=TIMEOUT_S)
        state_after = p.state()
    finally:
        drill.close()
    print(f"\nlatency beyond the margin: {fault['detail']}; arm: {reply}")
    cert = drill_design(drill).certificate
    fig = _latency_figures(fault["detail"], r" exceeds the design's delay margin (?P<margin_ms>[\d.]+) ms "
                                            r"\((?P<margin_p>[\d.]+) periods\)")
    assert fault["source"] == "plant_sim"
    assert fig["p"] >= 1.5                                            # the injected delay is measured
    assert fig["ms"] == pytest.approx(fig["p"] * 1e3 * drill.dt_s, rel=2e-2)       # loop time
    assert fig["wall_ms"] == pytest.approx(fig["p"] * 1e3 * WALL_PERIOD_S, rel=2e-2)
    assert fig["factor"] == pytest.approx(drill.dt_s / WALL_PERIOD_S, rel=1e-2)
    assert fig["margin_p"] == pytest.approx(cert.margin_periods, rel=1e-3)
    assert fig["margin_ms"] == pytest.approx(1e3 * cert.margin_s, rel=1e-2)
    assert reply.startswith("refused: arm refused: latency p99 ") and "exceeds the design's delay margin" in reply
    assert state_after == "safe_mode"
    # the plant held every command back by the injected wall time (its per-sample latency)
    trace = load_trace(drill.run_dir)
    answered = trace["command_wall_ns"] > 0
    latency = (trace["command_wall_ns"][answered] - trace["publish_wall_ns"][answered]) / 1e9
    assert latency.size >= MIN_SAMPLES and latency.min() >= 1.5 * WALL_PERIOD_S


def test_realtime_latency_within_the_margin_arms_and_runs(tmp_path, ros_domain):
    """0.2 periods injected (20 ms of wall time): the measured p99 includes it, stays within
    the margin, and the loop runs; an arm request is accepted."""
    drill = _drill(tmp_path, 0.2).start()
    p = drill.probe
    try:
        sup = p.wait(lambda: (lambda s: s if s.get("supervisor_state") == "running"
                              and int(s.get("delay_reports_judged", "0")) >= 2 else None)(p.supervisor()),
                     "running, the latency judged twice", TIMEOUT_S * 2)
        reply = p.trigger("/supervisor/arm", timeout_s=TIMEOUT_S)
        faults = [f for f in list(p.faults.values()) if f["kind"] == "latency_margin"]
    finally:
        drill.close()
    print(f"\nlatency within the margin: {sup['delay_verdict']}; arm: {reply}")
    assert sup["delay_within_margin"] == "True", sup["delay_verdict"]
    fig = _latency_figures(sup["delay_verdict"], r" within the design's delay margin .*")
    assert 0.2 <= fig["p"] <= drill_design(drill).certificate.margin_periods
    assert not faults and reply.startswith("ok"), (faults, reply)
