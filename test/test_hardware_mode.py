"""Hardware in the loop (issue #16): ``structctl run --hardware`` against the stand-alone reference rig.

The rig (``examples/reference_rig.py``) runs as a separate process on its own clock, at 200 Hz,
with the structure of the config; nothing of the suite simulates the plant. Checked:

* the rig behind a 2 ms transport delay, 5 % jitter, 1 % lost samples, 2 % swapped pairs and a
  20 ms first-order actuator lag is controlled stably: its roof response under the El Centro
  record stays within :data:`RESPONSE_FACTOR` of the ideal sampled loop under the same record
  (the core closed loop, offline), far below the uncontrolled response; every sample the rig
  lost or swapped is counted by the suite -- the supervisor's account of the rig's stream, the
  controller's skipped input samples, the estimator's missing samples (it predicts through them)
  and its stale (late) ones -- exactly, in the window each of them saw; the run ends on the
  supervisor's ``finish`` service and leaves the rig at zero force (its log);
* a stuck sensor channel (the rig's ``--stuck``) and a silent rig (SIGSTOP) each trip the
  supervisor into latched safe mode, and from the rig's first sample under the ``safe``
  authority on the force it commands is exactly zero; its actuator force then decays as the
  first-order lag does with a zero command; Ctrl-C / SIGTERM end such a run with the rig at zero;
* two suites under two namespaces on one domain, each with its own rig: each rig obeys only its
  own controller, safe mode in one suite leaves the other in control;
* the launch file's ``hardware:=true`` composes the same suite (no plant_sim) and the run ends on
  its ``duration`` (``structctl run --duration`` sets the same supervisor parameter,
  ``run_duration_s``: the composition test), the rig at zero force.

ROS-free parts (the sample account, the rig watch, the composition of a hardware run) are
tested first. Every wait is on an event (a line, a state, a file, a counter); time bounds
only guard against a hang.
"""
from __future__ import annotations

import csv
import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from _node_helpers import REPO, TIMEOUT_S, node_env
from structctl_ros.core.errors import ConfigError
from structctl_ros.core.sample_sequence import SampleSequence
from structctl_ros.core.supervision.rig_streams import RIG_SILENT, STUCK_SENSOR, RigWatch, RigWatchConfig

RIG = REPO / "examples" / "reference_rig.py"
RATE_HZ = 200
DT_NS = 1_000_000_000 // RATE_HZ
#: roof peak and RMS of the rig in hardware mode against the ideal sampled loop: within this factor
#: (the loop has a one-sample transport/computation delay, the unmodelled 20 ms lag, lost samples
#: bridged as one step by today's estimator)
RESPONSE_FACTOR = 1.25
#: the controlled rig's roof peak stays below this fraction of the uncontrolled structure's
CONTROLLED_FRACTION = 0.7
RIG_TIME_S = 5.0          # rig time of the control case (the config's duration)
LAG_S = 0.02


# ------------------------------------------------------------------------------ ROS-free
def test_sample_sequence_counts_missing_and_late_samples():
    seq = SampleSequence(1 / RATE_HZ)
    arrivals = [0, 1, 3, 2, 4, 4, 7, 5, 9, 8, 1]       # 6 never comes; 2, 5, 8 late; 4 twice; 1 again
    verdicts = [seq.observe(100 * DT_NS + k * DT_NS + (DT_NS // 10 if k == 5 else 0)) for k in arrivals]
    assert verdicts == ["first", "next", "gap", "late", "next", "same", "gap", "late", "gap", "late", "old"]
    assert (seq.received, seq.in_order, seq.missing, seq.late, seq.duplicates, seq.stale) == (11, 6, 1, 3, 1, 1)
    assert seq.as_dict()["first_stamp_ns"] == 100 * DT_NS and seq.span_s == pytest.approx(9 / RATE_HZ)
    small = SampleSequence(1 / RATE_HZ, max_holes=2)
    for k in (0, 5, 1):                                # 1..4 skipped, only 3 and 4 remembered
        small.observe(k * DT_NS)
    assert (small.missing, small.late, small.stale) == (4, 0, 1)
    with pytest.raises(ConfigError, match="dt_s"):
        SampleSequence(0.0)


def test_rig_watch_stuck_channel_and_silence():
    watch = RigWatch(RigWatchConfig(period_s=1 / RATE_HZ, channels=("q1", "q2"), silent_after_periods=20,
                                    stuck_after_periods=10), t0_s=0.0)
    rng = np.random.default_rng(0)
    faults = []
    for k in range(40):                                 # q2 frozen from sample 5 on (to the bit)
        y = rng.standard_normal(2)
        y[1] = 0.25 if k >= 5 else y[1]
        watch.on_stamp(k / RATE_HZ, k * DT_NS)
        faults += [(k, f) for f in watch.on_sample(k / RATE_HZ, k * DT_NS, y)]
    assert [(k, f.kind) for k, f in faults] == [(15, STUCK_SENSOR)]   # 10 periods of rig time after sample 5
    assert "q2" in faults[0][1].detail and "0.25" in faults[0][1].detail
    assert watch.stuck_channels() == ["q2"]
    assert watch.on_sample(0.2, 40 * DT_NS, np.array([0.1, 0.26])) == [] and watch.stuck_channels() == []
    last = 39 / RATE_HZ                                                    # the last arrival
    assert watch.check(last + 19.5 / RATE_HZ) == []                        # within 20 periods: not yet
    silent = watch.check(last + 20.5 / RATE_HZ)
    assert [f.kind for f in silent] == [RIG_SILENT] and watch.check(last + 1.0) == []   # raised once
    stats = watch.stats()
    assert stats["rig_received"] == 40 and stats["rig_channels"] == ["q1", "q2"] and len(stats["rig_peak"]) == 2
    nan_values = watch.on_sample(0.3, 41 * DT_NS, np.array([math.nan, 0.26]))
    assert nan_values == [] and watch.n_values == 41
    with pytest.raises(ConfigError, match="stuck_after_periods"):
        RigWatchConfig(period_s=0.005, channels=("q1",), stuck_after_periods=-1)


def test_composition_of_a_hardware_run(tmp_path):
    """One composition: the hardware suite is the simulated one without plant_sim -- the
    supervisor manages our nodes only, judges no plant, ends the run itself; the nodes take the
    rig's own stamps; the recorder records no plant topics."""
    from structctl_ros.suite.composition import (HARDWARE_MAX_STAMP_S, HARDWARE_QOS, hardware_supervisor_params,
                                                 process_order, run_steps, suite_nodes, supervisor_params,
                                                 write_params)
    from structctl_ros.core.scenario import load_scenario

    nodes = suite_nodes(estimator=True, hardware=True)
    assert nodes == ["estimator", "controller"] and suite_nodes(estimator=False, hardware=False) == [
        "controller", "plant_sim"]
    assert process_order(nodes, bag=True, supervised=True, composed=True) == ["recorder", "composed", "supervisor"]
    sup = hardware_supervisor_params(supervisor_params(0.005), 0.005, duration_s=12.0, rig_timeout_s=30.0)
    assert sup["run_duration_s"] == 12.0 and sup["bringup_timeout_s"] == 30.0 and sup["exit_when_done"]
    assert sup["rig_silent_periods"] == sup["stale_after_periods"] == sup["stuck_sensor_periods"] == 200.0
    for bag, qos in ((None, HARDWARE_QOS), (str(tmp_path / "bag"), {"qos_reliability": "reliable", "qos_depth": 100})):
        path = write_params(tmp_path / "params.yaml", config=REPO / "config/two_mass.yaml", design=tmp_path / "d.json",
                            run_dir=tmp_path, law="lqr", lockstep=False, duration_s=12.0, nodes=nodes, bag_dir=bag,
                            supervisor=sup, namespace="bldg1")
        params = {k.removeprefix("/**/"): v["ros__parameters"] for k, v in yaml.safe_load(path.read_text()).items()}
        assert "plant_sim" not in params
        assert params["supervisor"]["managed_nodes"] == nodes and params["supervisor"]["plant_node"] == ""
        for node in ("estimator", "controller", "supervisor"):
            assert {k: params[node][k] for k in qos} == qos, node
        for node in ("estimator", "controller"):
            assert params[node]["max_first_stamp_s"] == HARDWARE_MAX_STAMP_S
        assert params["controller"]["final_zero_command"] is True
    topics = [t.partition(":")[0] for t in params["recorder"]["topics"]]
    assert topics == ["/bldg1/diagnostics", "/bldg1/estimate", "/bldg1/command", "/bldg1/applied", "/bldg1/sensors"]
    scenario = load_scenario(REPO / "config/two_mass.yaml")
    assert run_steps(scenario, 60.0, hardware=True) == 60_000        # longer than the config's 5 s
    for bad in (lambda: run_steps(scenario, 60.0), lambda: run_steps(scenario, 1e-5, hardware=True),
                lambda: write_params(tmp_path / "p.yaml", config=REPO / "config/two_mass.yaml", design=tmp_path,
                                     run_dir=tmp_path, law="lqr", lockstep=False, duration_s=1.0, nodes=nodes,
                                     namespace="9lives")):
        with pytest.raises(ConfigError):
            bad()


@pytest.mark.parametrize("args, field", [(["--lockstep"], "--lockstep"), (["--no-supervisor"], "--no-supervisor"),
                                         (["--plot", "x.png"], "--plot"), (["--rig-timeout", "0"], "--rig-timeout"),
                                         (["--namespace", "a b"], "namespace")])
def test_hardware_refuses_what_it_cannot_do(tmp_path, args, field):
    out = subprocess.run([sys.executable, "-m", "structctl_ros.cli", "run", str(REPO / "config/two_mass.yaml"),
                          "--hardware", "--run-dir", str(tmp_path), *args], capture_output=True, text=True,
                         env=node_env(), cwd=REPO, timeout=TIMEOUT_S)
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1 and field in out.stderr, out.stderr
    assert not list(tmp_path.glob("*.log"))      # refused before any process started


# ------------------------------------------------------------------------------ the rig and the run
HIL_CONFIG = {
    "name": "two_mass_hil",
    "description": "config/two_mass.yaml at 200 Hz under the El Centro record: the reference rig's structure",
    "structure": {"type": "chain", "masses_kg": [20.0, 10.0], "stiffnesses_n_m": [2000.0, 1000.0],
                  "fixed_left": True},
    "damping": {"type": "modal", "ratio": 0.02},
    "model": {"coordinates": "physical"},
    "actuators": [{"name": "u1", "dof": 1, "limit_n": 50.0}],
    "sensors": [{"name": "q1", "dof": 0, "kind": "displacement", "noise_std": 1.0e-5},
                {"name": "q2", "dof": 1, "kind": "displacement", "noise_std": 1.0e-5}],
    "disturbance": {"type": "ground_motion", "record": "el_centro_1940", "pga_m_s2": 1.0, "start_s": 0.5},
    "simulation": {"rate_hz": RATE_HZ, "duration_s": RIG_TIME_S, "seed": 1},
    "controller": {"method": "lqr", "control_weight": 1.0e-3},
    "estimator": {"method": "discrete_kalman", "process_noise": 1.0e3},
}
#: the rig's structure and channels: the config's (masses, stiffnesses, damping, sensors, actuator, limit, noise)
RIG_STRUCTURE = ["--masses", "20,10", "--stiffnesses", "2000,1000", "--damping-ratio", "0.02", "--sensors", "q1,q2",
                 "--actuators", "u1:2", "--force-limit", "50", "--sensor-noise", "1e-5", "--rate", str(RATE_HZ)]


@pytest.fixture
def hil(tmp_path):
    """``(config, ground CSV)``: the config, and its ground acceleration w_k for the rig (rows t_k, w_k)."""
    from structctl_ros.core.scenario import load_scenario

    config = tmp_path / "two_mass_hil.yaml"
    config.write_text(yaml.safe_dump(HIL_CONFIG, sort_keys=False))
    sc = load_scenario(config)
    ground = tmp_path / "ground.csv"
    rows = "\n".join(f"{k * sc.dt_s!r},{float(w)!r}" for k, w in enumerate(sc.disturbance[:, 0]))
    ground.write_text("t_s,a_m_s2\n" + rows + "\n")
    return config, ground


class Bench:
    """The processes of a test: ``structctl run --hardware`` runs and rigs, each in its own
    session (killed by process group at the end), their outputs in ``tmp_path``."""

    def __init__(self, tmp_path: Path, domain: int) -> None:
        self.tmp, self.domain = tmp_path, domain
        self.procs: list[subprocess.Popen] = []

    def _start(self, args: list[str], name: str) -> subprocess.Popen:
        with open(self.tmp / f"{name}.out", "wb") as out, open(self.tmp / f"{name}.err", "wb") as err:
            proc = subprocess.Popen(args, stdout=out, stderr=err, env=node_env(), cwd=REPO, start_new_session=True)
        self.procs.append(proc)
        return proc

    def run(self, config: Path, name: str, *args: str) -> subprocess.Popen:
        return self._start([sys.executable, "-m", "structctl_ros.cli", "run", str(config), "--hardware", "--json",
                            "--domain-id", str(self.domain), "--run-dir", str(self.tmp / name), *args], name)

    def rig(self, ground: Path, name: str, *args: str, namespace: str = "") -> subprocess.Popen:
        ros = ["--ros-args", "-r", f"__ns:=/{namespace}"] if namespace else []
        return self._start([sys.executable, str(RIG), *RIG_STRUCTURE, "--ground", f"csv:{ground}", "--start-when-armed",
                            "--stats", str(self.tmp / f"{name}.json"), "--log", str(self.tmp / f"{name}.csv"),
                            *args, *ros], name)

    def text(self, name: str, stream: str = "err") -> str:
        path = self.tmp / f"{name}.{stream}"
        return path.read_text(errors="replace") if path.exists() else ""

    def wait_line(self, name: str, proc: subprocess.Popen, text: str) -> None:
        """Wait until ``proc`` (``name``) wrote ``text`` to stderr; fails if it, or any rig, exits first."""
        deadline = time.monotonic() + 3 * TIMEOUT_S
        while text not in self.text(name):
            gone = [p.args for p in self.procs if p.poll() is not None]
            assert not gone and time.monotonic() < deadline, \
                f"{name}: no {text!r}; exited: {gone}\n{self.text(name)}\n{self.text(name, 'out')}"
            time.sleep(0.05)

    def finish(self, name: str, proc: subprocess.Popen) -> tuple[int, dict]:
        """Wait for a run to end; its exit code and JSON summary."""
        code = proc.wait(timeout=3 * TIMEOUT_S)
        assert self.text(name, "out"), f"{name} printed no summary:\n{self.text(name)}"
        return code, json.loads(self.text(name, "out"))

    def stop_rig(self, name: str, proc: subprocess.Popen) -> tuple[dict, list[dict]]:
        """SIGINT the rig; its final counters and its per-sample log."""
        os.killpg(proc.pid, signal.SIGINT)
        assert proc.wait(timeout=TIMEOUT_S) == 0, self.text(name, "out") + self.text(name)
        with open(self.tmp / f"{name}.csv") as f:
            rows = [{k: (v if k == "authority" else float(v)) for k, v in row.items()} for row in csv.DictReader(f)]
        return json.loads((self.tmp / f"{name}.json").read_text()), rows

    def kill_all(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                try:
                    os.killpg(proc.pid, signal.SIGCONT)
                    os.killpg(proc.pid, signal.SIGINT)
                except ProcessLookupError:
                    pass
        for proc in self.procs:
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                pass
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass


@pytest.fixture
def bench(tmp_path, ros_domain):
    b = Bench(tmp_path, ros_domain)
    yield b
    b.kill_all()


def probe_for(bench: Bench, namespace: str = ""):
    from structctl_ros.suite.processes import node_environment, run_probe

    return run_probe(node_environment(bench.domain), f"hw_test_{namespace or 'root'}", namespace=namespace)


def supervisor_status(probe, namespace: str = "") -> dict:
    from structctl_ros.suite.processes import diagnostics_key

    return probe.diag(diagnostics_key(namespace, "supervisor"))


def after_zero(rows: list[dict], start: int) -> list[dict]:
    return [r for r in rows if r["k"] >= start]


def first_row(rows: list[dict], authority: str, after: float = -1) -> int:
    return int(next(r["k"] for r in rows if r["authority"] == authority and r["k"] > after))


def assert_zero_from(rows: list[dict], k0: int, *, min_rows: int) -> None:
    """From sample k0 on the rig commands exactly zero force, and its lagged actuator force decays
    as a first-order lag does with a zero command: |f| at most exp(-(k - k0 - 1) 0.95 dt / tau) of
    its value at k0 + 1 (intervals jittered by at most 5 %)."""
    tail = after_zero(rows, k0)
    assert len(tail) >= min_rows, len(tail)
    assert all(r["u_u1"] == 0.0 for r in tail), [r for r in tail if r["u_u1"] != 0.0][:3]
    f0 = abs(tail[1]["f_u1"])
    for r in tail[1:]:
        assert abs(r["f_u1"]) <= f0 * math.exp(-(r["k"] - k0 - 1) * 0.95 / RATE_HZ / LAG_S) + 1e-12, r


def window_account(rig: dict, first_k: int, last_k: int) -> tuple[int, int, int]:
    """``(lost, late, late_pairs_seen)`` of the rig's own report inside a receiver's window:
    samples it lost strictly between the first and the last sample the receiver took, the
    swapped pairs whose late sample lies in the window, and the pairs whose early sample the
    receiver took (it then drops the late one as stale, wherever that lies)."""
    lost = sum(first_k < k < last_k for k in rig["dropped_samples"])
    late = sum(first_k < late < last_k for late, _early in rig["reordered_samples"])
    seen = sum(first_k <= early <= last_k for _late, early in rig["reordered_samples"])
    return lost, late, seen


@pytest.mark.ros
@pytest.mark.slow
def assert_roof_near_ideal(roof: np.ndarray, ideal, uncontrolled_peak: float, uncontrolled_rms: float, *,
                           factor: float, controlled_fraction: float = CONTROLLED_FRACTION,
                           what: str = "uncontrolled") -> None:
    """A rig's roof displacement (N,) against the ideal sampled loop (``ideal.y[:, 1]``, the same
    record): peak and RMS within ``factor`` of the ideal, the peak below ``controlled_fraction``
    of the uncontrolled (or open-loop) one."""
    peak, rms = np.max(np.abs(roof)), np.sqrt(np.mean(roof ** 2))
    ideal_peak, ideal_rms = np.max(np.abs(ideal.y[:, 1])), np.sqrt(np.mean(ideal.y[:, 1] ** 2))
    print(f"roof peak {peak:.4e} (ideal {ideal_peak:.4e}, {what} {uncontrolled_peak:.4e}), "
          f"rms {rms:.4e} (ideal {ideal_rms:.4e}, {what} {uncontrolled_rms:.4e})")
    assert ideal_peak / factor <= peak <= factor * ideal_peak
    assert ideal_rms / factor <= rms <= factor * ideal_rms
    assert peak <= controlled_fraction * uncontrolled_peak


def test_imperfect_rig_is_controlled_and_every_lost_or_late_sample_counted(bench, hil):
    from structctl_ros.core.control.artifact import load_design
    from structctl_ros.core.scenario import load_scenario
    from structctl_ros.core.sim.closed_loop import simulate_closed_loop

    config, ground = hil
    run = bench.run(config, "run", "--composed", "--duration", "120")
    bench.wait_line("run", run, "waiting for the rig's sensors on /sensors")
    rig = bench.rig(ground, "rig", "--delay-ms", "2", "--jitter", "0.05", "--loss", "0.01", "--reorder", "0.02",
                    "--actuator-lag-ms", str(1e3 * LAG_S), "--seed", "11")
    probe = probe_for(bench)
    try:
        bench.wait_line("run", run, "the rig is streaming")
        probe.wait(lambda: int(supervisor_status(probe).get("rig_last_stamp_ns", -1)) >= (RIG_TIME_S + 0.1) * 1e9,
                   f"{RIG_TIME_S} s of rig time", 3 * TIMEOUT_S)
        answer = probe.trigger("/supervisor/finish")     # the service end of a run
    finally:
        probe.close()
    assert answer.startswith("ok: run finished (finish requested)"), answer
    code, summary = bench.finish("run", run)
    stats, rows = bench.stop_rig("rig", rig)

    # the run: healthy, ended by the service, our nodes only
    run_dir = bench.tmp / "run"
    assert code == 0 and summary["healthy"], summary["problems"]
    assert summary["hardware"] and summary["nodes"] == ["estimator", "controller"]
    assert set(summary["processes"]) == {"composed", "supervisor"}
    assert (summary["supervisor"]["state"], summary["supervisor"]["reason"]) == ("disarmed", "plant done")
    assert not (run_dir / "trace.npz").exists() and "ended_by" not in summary
    assert stats["authority_obeyed"] == ["/controller"] and stats["samples_authority_zero"] > 0

    # the physics: the rig's roof displacement against the ideal sampled loop under the same record
    sc = load_scenario(config)
    ideal = simulate_closed_loop(sc, load_design(run_dir / "design.json"))
    free = simulate_closed_loop(sc, None)
    roof = np.array([r["y_q2"] for r in rows[:sc.n_steps]])
    assert len(roof) == sc.n_steps and all(r["authority"] == "armed" for r in rows[:sc.n_steps])
    assert_roof_near_ideal(roof, ideal, free.peak_abs[1], free.rms[1], factor=RESPONSE_FACTOR)
    # the loop was closed, and once it was, every sample the rig held at zero for want of a fresh
    # command is counted (the first command, from the zero initial estimate, is an exact zero;
    # how many samples a loaded machine answers in time is a timing figure: 646 of 1000 once)
    u1 = np.array([r["u_u1"] for r in rows[:sc.n_steps]])
    assert np.any(u1 != 0.0)
    zero_after = int(np.count_nonzero(u1[int(np.argmax(u1 != 0.0)):] == 0.0))
    assert zero_after <= stats["samples_zero_force"], (zero_after, stats)

    # every lost and every late sample is counted, in the window each receiver saw
    assert stats["dropped"] > 0 and stats["reordered"] > 0
    sup = json.loads((run_dir / "supervisor.json").read_text())["stats"]
    s_first, s_last = sup["rig_first_stamp_ns"] // DT_NS, sup["rig_last_stamp_ns"] // DT_NS
    lost, late, _ = window_account(stats, s_first, s_last)
    assert (sup["rig_missing"], sup["rig_late"]) == (lost, late) and lost > 0 and late > 0
    assert sup["rig_duplicates"] == 0
    assert summary["rig"]["samples_received"] == sup["rig_received"] == s_last - s_first + 1 - lost + sup["rig_stale"]
    ctrl = json.loads((run_dir / "controller.json").read_text())["stats"]
    est = json.loads((run_dir / "estimator.json").read_text())["stats"]
    c_first, c_last = ctrl["input_first_stamp_ns"] // DT_NS, ctrl["input_last_stamp_ns"] // DT_NS
    lost, late, seen = window_account(stats, c_first, c_last)
    assert ctrl["input_samples_skipped"] == lost + late > 0        # never reached the law: lost, or late
    assert est["missing_samples"] == lost + late                    # the estimator predicted through them
    assert ctrl["input_samples"] == c_last - c_first + 1 - lost - late
    assert est["dropped_stale_stamp"] == 2 * seen > 0              # each late sample: its sensors and applied
    assert est["dropped_total"] == est["dropped_stale_stamp"]

    # the end: from the first sample without the armed authority on, the rig holds zero force
    k_end = first_row(rows, "disarmed", after=sc.n_steps)
    assert_zero_from(rows, k_end, min_rows=2)


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize("fault", ["stuck_sensor", "rig_silent"])
def test_stuck_sensor_and_silent_rig_trip_safe_mode_and_zero_force(bench, hil, fault):
    """Each fault is latched safe mode: the rig then commands zero force to the end (the safe
    authority, heard again after a SIGCONT too). The runs end by a signal to structctl (Ctrl-C,
    SIGTERM): ended, not aborted, unhealthy for the fault."""
    config, ground = hil
    limit = ["--stuck-sensor-periods", "40"] if fault == "stuck_sensor" else ["--stale-after-periods", "40"]
    run = bench.run(config, "run", "--composed", "--duration", "120", *limit)
    bench.wait_line("run", run, "waiting for the rig's sensors")
    rig = bench.rig(ground, "rig", "--seed", "5", *(["--stuck", "q2:1.5"] if fault == "stuck_sensor" else []))
    probe = probe_for(bench)
    try:
        bench.wait_line("run", run, "the rig is streaming")
        if fault == "rig_silent":
            probe.wait(lambda: int(supervisor_status(probe).get("rig_last_stamp_ns", -1)) >= 1.0e9, "1 s of rig time")
            os.killpg(rig.pid, signal.SIGSTOP)
        probe.wait(lambda: supervisor_status(probe).get("supervisor_state") == "safe_mode", "safe mode", 3 * TIMEOUT_S)
        status = supervisor_status(probe)
        if fault == "rig_silent":
            os.killpg(rig.pid, signal.SIGCONT)
        # the rig goes on (0.5 s more of rig time), the supervisor stays in safe mode (latched)
        k_fault = int(status["rig_last_stamp_ns"]) // DT_NS
        probe.wait(lambda: int(supervisor_status(probe).get("rig_last_stamp_ns", -1)) // DT_NS >= k_fault + 100,
                   "0.5 s more of rig time")
        assert supervisor_status(probe).get("supervisor_state") == "safe_mode"
    finally:
        probe.close()
    sig = signal.SIGINT if fault == "stuck_sensor" else signal.SIGTERM
    run.send_signal(sig)     # to structctl alone: it finishes the run, the rig at zero force
    code, summary = bench.finish("run", run)
    stats, rows = bench.stop_rig("rig", rig)

    faults = summary["supervisor"]["faults"]
    assert code == 1 and not summary["healthy"] and summary.get("ended_by") == sig.name and "aborted" not in summary, (
        {k: summary.get(k) for k in ("reason", "aborted", "done", "ended_by")}, bench.text("run"))
    assert fault in {f["kind"] for f in faults}, faults
    if fault == "stuck_sensor":
        detail = next(f["detail"] for f in faults if f["kind"] == fault)
        assert "channel q2" in detail and "unchanged to the bit" in detail, detail
    states = [s["to"] for s in summary["supervisor"]["state_log"]]
    assert states[states.index("safe_mode"):] == ["safe_mode", "disarmed"], states   # latched: no recovery
    assert (summary["supervisor"]["state"], summary["supervisor"]["reason"]) == ("disarmed", "plant done")
    k_safe = first_row(rows, "safe")
    assert all(r["authority"] == "armed" for r in rows if r["k"] < k_safe)      # under control until then
    assert np.count_nonzero([r["u_u1"] for r in rows if r["k"] < k_safe]) > 0
    assert_zero_from(rows, k_safe, min_rows=100)                                # zero force to the end
    assert stats["samples_authority_zero"] >= 100 and stats["authority_obeyed"] == ["/controller"]


@pytest.mark.ros
@pytest.mark.slow
def test_two_suites_in_two_namespaces_with_their_rigs(bench, hil):
    """One domain, two suites (``--namespace bldg1`` / ``bldg2``), each rig in its suite's
    namespace. Safe mode in bldg2 zeroes rig 2 and leaves rig 1 under its controller; each rig
    obeys only its own controller; each supervisor moves only its own nodes."""
    config, ground = hil
    probes = {ns: probe_for(bench, ns) for ns in ("bldg1", "bldg2")}   # discovered before the suites start
    try:
        runs = {ns: bench.run(config, f"run_{ns}", "--composed", "--duration", "120", "--namespace", ns)
                for ns in probes}
        for ns, run in runs.items():
            bench.wait_line(f"run_{ns}", run, f"waiting for the rig's sensors on /{ns}/sensors")
        rigs = {ns: bench.rig(ground, f"rig_{ns}", "--seed", str(i), namespace=ns) for i, ns in enumerate(runs)}
        for ns, run in runs.items():
            bench.wait_line(f"run_{ns}", run, "the rig is streaming")
        p1, p2 = probes["bldg1"], probes["bldg2"]
        assert p2.trigger("/bldg2/supervisor/safe_mode").startswith("ok"), "safe mode of bldg2 refused"
        p2.wait(lambda: supervisor_status(p2, "bldg2").get("supervisor_state") == "safe_mode", "bldg2 safe mode")

        def rig_k(probe, ns: str) -> int:
            return int(supervisor_status(probe, ns).get("rig_last_stamp_ns", -1)) // DT_NS

        # each rig's own sample index in a report published after bldg2 went to safe mode
        k1, k2 = rig_k(p1, "bldg1"), rig_k(p2, "bldg2")
        p1.wait(lambda: rig_k(p1, "bldg1") > k1 and rig_k(p2, "bldg2") > k2, "fresh reports")
        k1, k2 = rig_k(p1, "bldg1"), rig_k(p2, "bldg2")
        p1.wait(lambda: rig_k(p1, "bldg1") >= k1 + 100 and rig_k(p2, "bldg2") >= k2 + 100, "0.5 s more rig time")
        k2_end = rig_k(p2, "bldg2")
        assert supervisor_status(p1, "bldg1").get("supervisor_state") == "running"
        for ns, probe in probes.items():
            assert probe.trigger(f"/{ns}/supervisor/finish").startswith("ok"), ns
    finally:
        for probe in probes.values():
            probe.close()
    results = {ns: bench.finish(f"run_{ns}", run) for ns, run in runs.items()}
    logs = {ns: bench.stop_rig(f"rig_{ns}", rig) for ns, rig in rigs.items()}

    for ns, (code, summary) in results.items():
        assert code == 0 and summary["healthy"], (ns, summary["problems"])
        assert summary["namespace"] == ns and summary["rig"]["topic"] == f"/{ns}/sensors"
        assert summary["rig"]["samples_received"] > 0
        stats, _ = logs[ns]
        assert stats["authority_obeyed"] == [f"/{ns}/controller"], stats["authority_obeyed"]
    rows1, rows2 = logs["bldg1"][1], logs["bldg2"][1]
    assert "safe" not in {r["authority"] for r in rows1}                    # bldg2's safe mode is not bldg1's
    k_safe = first_row(rows2, "safe")
    # the safe authority reaches rig 2 within the 0.5 s of rig time waited (the supervisor
    # republishes it every 0.1 s; whether before the rig's next sample after a report is a race:
    # seen once 49 samples later), and from then on it is never armed again
    assert k_safe <= k2_end and all(r["authority"] != "armed" for r in rows2 if r["k"] >= k_safe), (k_safe, k2)
    assert_zero_from(rows2, k_safe, min_rows=100)
    after = [r for r in rows1 if k1 <= r["k"] <= k1 + 100]        # rig 1 meanwhile: under its controller
    assert len(after) == 101 and all(r["authority"] == "armed" for r in after)
    # and still moved by it (bldg2's zeros would be all zeros here); how many samples a loaded
    # machine answers in time is a timing figure, not this test's criterion
    assert np.count_nonzero([r["u_u1"] for r in after]) > 0
    for ns in runs:   # each controller moved once by its own supervisor: bldg2 at its safe mode, bldg1 at its end
        sup = json.loads((bench.tmp / f"run_{ns}" / "supervisor.json").read_text())["stats"]
        moved = [t for t in json.loads(sup["transitions"])
                 if t["node"] == "controller" and t["transition"] == "deactivate"]
        assert len(moved) == 1, (ns, moved)


@pytest.mark.ros
@pytest.mark.slow
def test_launch_hardware_argument_runs_the_same_suite(colcon_ws, bench, hil, tmp_path, ros_domain):
    """``ros2 launch ... hardware:=true namespace:=lab duration:=2``: no plant_sim, the rig in
    ``/lab`` is controlled by ``/lab/controller``, the run ends on its duration (launch exits
    0) and leaves the rig at zero force."""
    from _ros2_tools import start_ros2, stop

    config, ground = hil
    env = colcon_ws.environment(ROS_DOMAIN_ID=str(ros_domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                                ROS_LOG_DIR=str(tmp_path / "ros_log"), TMPDIR=str(tmp_path))
    log, run_dir = tmp_path / "launch.log", tmp_path / "run"
    launch = start_ros2(env, log, "launch", "structctl_ros", "structctl.launch.py", "hardware:=true",
                        f"config:={config}", "duration:=2", "namespace:=lab", f"run_dir:={run_dir}")
    try:
        deadline = time.monotonic() + 3 * TIMEOUT_S
        while "waiting for the rig: every node is active" not in log.read_text(errors="replace"):
            assert launch.poll() is None and time.monotonic() < deadline, log.read_text(errors="replace")[-3000:]
            time.sleep(0.1)
        rig = bench.rig(ground, "rig", namespace="lab")
        code = launch.wait(timeout=3 * TIMEOUT_S)
    finally:
        stop(launch)
    text = log.read_text(errors="replace")
    assert code == 0, text[-3000:]
    started = {name for name, _pid in re.findall(r"\[(\w+)-\d+\]: process started with pid \[(\d+)\]", text)}
    assert started == {"estimator", "controller", "supervisor"}, started
    stats, rows = bench.stop_rig("rig", rig)
    sup = json.loads((run_dir / "supervisor.json").read_text())["stats"]
    assert (sup["supervisor_state"], sup["state_reason"], sup["faults_total"]) == ("disarmed", "plant done", 0)
    assert sup["ran_for_s"] >= 2.0 and sup["rig_received"] > 0
    assert stats["authority_obeyed"] == ["/lab/controller"]
    assert_zero_from(rows, first_row(rows, "disarmed"), min_rows=2)
