"""``structctl run CONFIG``: run the live node suite (one process per node) and summarize.

Steps: load the scenario; load ``--design`` or design in-process from the config's
``controller`` / ``estimator`` sections; write a per-run params YAML
(``node: ros__parameters:`` form, also usable with ``ros2 run ... --ros-args
--params-file``); start ``estimator``, ``controller`` (and ``recorder`` with ``--bag``)
then ``plant_sim`` as separate processes (own process groups, ``--autostart`` -- no
lifecycle supervisor yet) on a fresh ``ROS_DOMAIN_ID`` (unless set) with localhost
discovery; wait for the plant's ``trace.npz``; stop everything (SIGINT, SIGTERM, SIGKILL
after timeouts); read each node's ``<run_dir>/<node>.json``; compare with the
uncontrolled structure under the same disturbance (``simulate_closed_loop(scenario,
None)``) and print a summary (``--json``: as JSON). Exit code 0 only for a healthy run.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from structctl_ros.core.errors import ConfigError, SimulationError

REPO_ROOT = Path(__file__).resolve().parents[2]
NODES = ("estimator", "controller", "plant_sim")
RECORDED_TOPICS = ("/sensors", "/applied", "/command", "/estimate", "/truth", "/clock", "/diagnostics",
                   "/plant_done")


# --------------------------------------------------------------------------------------
# CLI
# --------------------------------------------------------------------------------------
def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("run", help="run the live ROS 2 node suite on a scenario",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("config", help="scenario YAML")
    p.add_argument("--design", help="design artifact JSON (default: design in-process from the config)")
    p.add_argument("--duration", type=float, default=0.0, help="run length in s (default: the config's)")
    p.add_argument("--lockstep", action="store_true", help="deterministic lockstep (plant waits for each command)")
    p.add_argument("--law", help="control law of the design (default: the design's default)")
    p.add_argument("--bag", metavar="DIR", help="record the run with the recorder node into DIR")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--plot", metavar="PNG", help="write the response plot (top DOF, force)")
    p.add_argument("--run-dir", help="directory for params, logs, stats and trace (default: temporary)")
    p.add_argument("--timeout", type=float, default=0.0, help="wall-time limit in s (default: estimated)")
    p.add_argument("--no-estimator", action="store_true",
                   help="do not start the estimator (direct output feedback laws only)")
    p.add_argument("--no-supervisor", action="store_true", default=True,
                   help="nodes configure+activate themselves (--autostart); the default until a "
                        "supervisor node exists")
    return p


def run(args: argparse.Namespace) -> int:
    from structctl_ros.core.config import load_scenario

    scenario = load_scenario(args.config)
    run_dir = Path(args.run_dir) if args.run_dir else Path(tempfile.mkdtemp(prefix="structctl_run_"))
    run_dir.mkdir(parents=True, exist_ok=True)
    for stale in ["trace.npz", *(f"{n}.json" for n in (*NODES, "recorder"))]:
        (run_dir / stale).unlink(missing_ok=True)  # a reused run dir must not fake "done"
    design, design_path = _design(scenario, args.design, run_dir)
    law = args.law or design.default_law
    if law not in design.gains:
        raise ConfigError("--law", f"unknown law {law!r}; the design offers {sorted(design.gains)}",
                          source="argument")
    n_steps = _n_steps(scenario, args.duration)
    use_estimator = design.estimator_kind != "none" and not args.no_estimator
    if design.law_signals[law] == "state" and not use_estimator:
        raise ConfigError("--law", f"law {law!r} needs the state estimate but the estimator is off",
                          source="argument")
    nodes = [n for n in NODES if use_estimator or n != "estimator"]
    params_file = write_params(run_dir / "params.yaml", config=Path(args.config).resolve(),
                               design=design_path.resolve(), run_dir=run_dir.resolve(), law=law,
                               lockstep=args.lockstep, duration_s=n_steps * scenario.dt_s,
                               nodes=nodes, bag_dir=args.bag)
    env = node_environment()
    timeout = args.timeout or _default_timeout(n_steps, scenario.dt_s, args.lockstep)
    procs = {}
    try:
        order = (["recorder"] if args.bag else []) + nodes
        for node in order:
            procs[node] = start_node(node, params_file, run_dir, env)
        outcome = wait_for_done(procs, run_dir, timeout)
        if args.bag and outcome["done"]:
            outcome["bag_samples"] = drain_recorder(env, n_steps, timeout_s=30.0)
    finally:
        exit_codes = stop_processes(procs)
    summary = summarize(scenario, design, law, run_dir, nodes, n_steps, outcome, exit_codes,
                        lockstep=args.lockstep, domain_id=env["ROS_DOMAIN_ID"])
    if args.plot and summary.get("trace"):
        write_plot(args.plot, scenario, run_dir, n_steps)
        summary["plot"] = str(args.plot)
    summary.pop("trace", None)
    print(json.dumps(summary, indent=2, default=float) if args.json else format_summary(summary))
    return 0 if summary["healthy"] else 1


# --------------------------------------------------------------------------------------
# design
# --------------------------------------------------------------------------------------
def _design(scenario, design_arg: str | None, run_dir: Path):
    from structctl_ros.core.control.design import load_design, save_design

    if design_arg:
        return load_design(design_arg), Path(design_arg)
    design = design_for_scenario(scenario)
    path = run_dir / "design.json"
    save_design(design, path)
    return design, path


def design_for_scenario(scenario):
    """Design from the scenario's ``controller`` / ``estimator`` sections.

    ``core.scenario.design_arguments`` maps the config onto
    ``control.design.design_from_model``; no numerics here.
    """
    from structctl_ros.core.control.design import design_from_model
    from structctl_ros.core.scenario import design_arguments

    plant, kwargs = design_arguments(scenario)
    return design_from_model(plant, **kwargs)


def _n_steps(scenario, duration_s: float) -> int:
    if not duration_s:
        return scenario.n_steps
    n = int(round(duration_s / scenario.dt_s))
    if not 1 <= n <= scenario.n_steps:
        raise ConfigError("--duration", f"{duration_s} s is outside (0, {scenario.n_steps * scenario.dt_s:g}] "
                          "s (the config's duration)", source="argument")
    return n


def _default_timeout(n_steps: int, dt_s: float, lockstep: bool) -> float:
    return 60.0 + (n_steps * 0.02 if lockstep else 3.0 * n_steps * dt_s)


# --------------------------------------------------------------------------------------
# processes
# --------------------------------------------------------------------------------------
def write_params(path: Path, *, config: Path, design: Path, run_dir: Path, law: str, lockstep: bool,
                 duration_s: float, nodes: list[str], bag_dir: str | None = None) -> Path:
    """Per-run params YAML in the ``node_name: ros__parameters:`` form."""
    import yaml

    common = {"config_file": str(config), "design_file": str(design), "run_dir": str(run_dir),
              "lockstep": bool(lockstep)}
    waiting = ",".join(n for n in nodes if n != "plant_sim")
    applied_readers = int("estimator" in nodes) + int(bool(bag_dir))
    readers = 1 + int(bool(bag_dir))   # the next node (+ the recorder) must hear every output
    params = {
        "plant_sim": {"ros__parameters": common | {"duration_s": float(duration_s), "wait_for": waiting,
                                                    "publish_truth": bool(bag_dir),
                                                    "min_output_subscribers": applied_readers}},
        "controller": {"ros__parameters": common | {"law": law, "min_output_subscribers": readers}},
        "estimator": {"ros__parameters": common | {"min_output_subscribers": readers}},
    }
    if bag_dir:
        params["recorder"] = {"ros__parameters": {"bag_dir": str(Path(bag_dir).resolve())}}
    path.write_text(yaml.safe_dump(params, sort_keys=False))
    return path


def node_environment() -> dict[str, str]:
    """Environment for the node processes: domain id, localhost discovery, import paths."""
    env = dict(os.environ)
    if not env.get("ROS_DOMAIN_ID"):
        env["ROS_DOMAIN_ID"] = str(1 + (os.getpid() * 13 + int(time.time())) % 101)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    paths = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
    if str(REPO_ROOT) not in paths:
        env["PYTHONPATH"] = os.pathsep.join([str(REPO_ROOT), *paths])
    env["PYTHONUNBUFFERED"] = "1"
    return env


def start_node(node: str, params_file: Path, run_dir: Path, env: dict[str, str]) -> subprocess.Popen:
    """``python -m structctl_ros.nodes.<node> [--autostart] --ros-args --params-file FILE``."""
    cmd = [sys.executable, "-m", f"structctl_ros.nodes.{node}"]
    if node == "recorder":
        # the recorder's CLI options override its params file, so pass them on the command line
        import yaml

        rec = yaml.safe_load(params_file.read_text())["recorder"]["ros__parameters"]
        cmd += ["--bag-dir", rec["bag_dir"], "--topics", *RECORDED_TOPICS]
    else:
        cmd.append("--autostart")
    cmd += ["--ros-args", "--params-file", str(params_file)]
    log = open(run_dir / f"{node}.log", "wb")  # noqa: SIM115 - closed with the process
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True)
    proc._structctl_log = log  # type: ignore[attr-defined]
    return proc


def wait_for_done(procs: dict[str, subprocess.Popen], run_dir: Path, timeout_s: float) -> dict:
    """Wait until the plant wrote ``trace.npz`` (done), a node exited, or the timeout."""
    deadline = time.monotonic() + timeout_s
    trace = run_dir / "trace.npz"
    while time.monotonic() < deadline:
        if trace.exists():
            return {"done": True, "reason": "plant done"}
        for name, proc in procs.items():
            if proc.poll() is not None:
                if trace.exists():
                    return {"done": True, "reason": "plant done"}
                return {"done": False, "reason": f"node {name} exited early with code {proc.returncode} "
                                                 f"(see {run_dir / (name + '.log')})"}
        time.sleep(0.05)
    return {"done": False, "reason": f"timeout after {timeout_s:g} s without plant done"}


def drain_recorder(env: dict[str, str], n_steps: int, *, timeout_s: float) -> int | None:
    """Wait until the recorder reports all ``n_steps`` sensor samples (its ``~/stats``).

    Returns the last reported ``/sensors`` count (None if the recorder never reported).
    """
    import rclpy
    from rclpy.context import Context
    from std_msgs.msg import String

    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", env["ROS_AUTOMATIC_DISCOVERY_RANGE"])
    ctx = Context()
    rclpy.init(context=ctx, domain_id=int(env["ROS_DOMAIN_ID"]))
    seen: list[int] = []
    try:
        node = rclpy.create_node("structctl_run_drain", context=ctx)
        node.create_subscription(String, "/recorder/stats", lambda m: seen.append(
            int(json.loads(m.data).get("topics", {}).get("/sensors", 0))), 10)
        from rclpy.executors import SingleThreadedExecutor

        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and not (seen and seen[-1] >= n_steps):
            executor.spin_once(timeout_sec=0.1)
        executor.shutdown()
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    return seen[-1] if seen else None


def stop_processes(procs: dict[str, subprocess.Popen], *, grace_s: float = 10.0) -> dict[str, int | None]:
    """SIGINT each process group, then SIGTERM, then SIGKILL; returns the exit codes."""
    for sig, wait_s in ((signal.SIGINT, grace_s), (signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
        alive = [p for p in procs.values() if p.poll() is None]
        if not alive:
            break
        for proc in alive:
            try:
                os.killpg(proc.pid, sig)
            except ProcessLookupError:
                pass
        end = time.monotonic() + wait_s
        for proc in alive:
            try:
                proc.wait(timeout=max(0.0, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
    codes = {}
    for name, proc in procs.items():
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # children the node may have left behind
        except (ProcessLookupError, PermissionError):
            pass
        codes[name] = proc.poll()
        proc._structctl_log.close()  # type: ignore[attr-defined]
    return codes


# --------------------------------------------------------------------------------------
# summary
# --------------------------------------------------------------------------------------
def load_trace(run_dir: Path) -> dict[str, np.ndarray]:
    path = Path(run_dir) / "trace.npz"
    if not path.exists():
        raise SimulationError(f"run: no trace at {path}")
    with np.load(path) as data:
        return {k: data[k] for k in data.files}


def _node_stats(run_dir: Path, node: str) -> dict | None:
    path = run_dir / f"{node}.json"
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError:
        return None


def _finite(value) -> float | None:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def summarize(scenario, design, law: str, run_dir: Path, nodes: list[str], n_steps: int, outcome: dict,
              exit_codes: dict, *, lockstep: bool, domain_id: str) -> dict:
    """The run summary (plain JSON-able dict); ``healthy`` decides the exit code."""
    from structctl_ros.core.closed_loop import physical_displacement, simulate_closed_loop

    problems: list[str] = []
    if not outcome["done"]:
        problems.append(outcome["reason"])
    stats = {n: _node_stats(run_dir, n) for n in nodes}
    for node, code in exit_codes.items():
        if code not in (0, None) and node in nodes:
            problems.append(f"node {node} exit code {code}")
    for node, data in stats.items():
        if data is None:
            problems.append(f"node {node} wrote no final stats")
        elif data.get("failure"):
            problems.append(f"node {node}: {data['failure']}")
    summary: dict[str, Any] = {
        "scenario": scenario.name, "law": law, "lockstep": lockstep, "n_steps": n_steps,
        "dt_s": scenario.dt_s, "run_dir": str(run_dir), "ros_domain_id": int(domain_id),
        "nodes": nodes,
    }
    plant = (stats.get("plant_sim") or {}).get("stats", {})
    if outcome["done"]:
        trace = load_trace(run_dir)
        summary["trace"] = True
        unc = simulate_closed_loop(scenario, None, n_steps=n_steps)
        disp = physical_displacement(scenario, trace["x"][:-1])
        peak, rms = np.max(np.abs(disp), axis=0), np.sqrt(np.mean(disp ** 2, axis=0))
        names = list(scenario.structure.dof_names)
        top = len(names) - 1
        with np.errstate(divide="ignore", invalid="ignore"):
            peak_ratio = np.where(unc.peak_abs > 0, peak / unc.peak_abs, np.nan)
            rms_ratio = np.where(unc.rms > 0, rms / unc.rms, np.nan)
        summary["response"] = {
            "dof_names": names,
            "peak_m": peak.tolist(), "peak_uncontrolled_m": unc.peak_abs.tolist(),
            "rms_m": rms.tolist(), "rms_uncontrolled_m": unc.rms.tolist(),
            "peak_ratio": peak_ratio.tolist(), "rms_ratio": rms_ratio.tolist(),
            "top_dof": names[top],
            "top_peak_reduction_pct": _finite(100 * (1 - peak_ratio[top])),
            "top_rms_reduction_pct": _finite(100 * (1 - rms_ratio[top])),
        }
        u = trace["u"]
        summary["effort"] = {"actuators": [str(a.name) for a in scenario.actuators],
                             "peak_n": np.max(np.abs(u), axis=0).tolist(),
                             "rms_n": np.sqrt(np.mean(u ** 2, axis=0)).tolist()}
    summary["timing"] = {k: _finite(plant.get(k)) for k in (
        "latency_s_p50", "latency_s_p99", "latency_s_max", "period_s_mean", "period_s_std",
        "period_s_max")}
    summary["timing"]["deadline_misses"] = plant.get("deadline_misses")
    for node in ("controller", "estimator"):
        s = (stats.get(node) or {}).get("stats", {})
        if s:
            summary["timing"][f"{node}_compute_s_p99"] = _finite(s.get("compute_s_p99"))
    safety = {k: plant.get(k) for k in ("command_timeouts", "lockstep_timeouts", "late_commands",
                                        "clipped_commands")}
    for node in ("controller", "estimator"):
        s = (stats.get(node) or {}).get("stats", {})
        safety[f"{node}_update_failures"] = s.get("update_failures")
    summary["safety"] = safety
    summary["dropped"] = {n: (d or {}).get("stats", {}).get("dropped_total") for n, d in stats.items()}
    summary["dropped_by_reason"] = {n: {k[len("dropped_"):]: v for k, v in (d or {}).get("stats", {}).items()
                                        if k.startswith("dropped_") and k != "dropped_total"}
                                    for n, d in stats.items()}
    for key in ("command_timeouts", "lockstep_timeouts", "controller_update_failures",
                "estimator_update_failures"):
        if safety.get(key):
            problems.append(f"{key}: {safety[key]} (safe mode)")
    if outcome["done"] and plant.get("samples") != n_steps:
        problems.append(f"plant ran {plant.get('samples')} of {n_steps} samples")
    summary["problems"] = problems
    summary["healthy"] = not problems
    return summary


def format_summary(s: dict) -> str:
    """Human-readable summary."""
    lines = [f"structctl run: {s['scenario']}  law={s['law']}  {'lockstep' if s['lockstep'] else 'real time'}"
             f"  {s['n_steps']} samples at {1 / s['dt_s']:g} Hz  (run dir {s['run_dir']})"]
    r = s.get("response")
    if r:
        lines.append("  DOF            peak [m] (uncontrolled)      rms [m] (uncontrolled)")
        for i, name in enumerate(r["dof_names"]):
            mark = " <- top" if name == r["top_dof"] else ""
            lines.append(f"  {name:<12} {r['peak_m'][i]:11.4e} ({r['peak_uncontrolled_m'][i]:10.4e})"
                         f"   {r['rms_m'][i]:11.4e} ({r['rms_uncontrolled_m'][i]:10.4e}){mark}")
        lines.append(f"  top DOF {r['top_dof']}: peak reduction {r['top_peak_reduction_pct']}%, "
                     f"rms reduction {r['top_rms_reduction_pct']}%")
        e = s["effort"]
        for i, name in enumerate(e["actuators"]):
            lines.append(f"  force {name}: peak {e['peak_n'][i]:.4g} N, rms {e['rms_n'][i]:.4g} N")
    t = s["timing"]

    def ms(v):
        return "n/a" if v is None else f"{1e3 * v:.3f} ms"

    lines.append(f"  latency p50 {ms(t['latency_s_p50'])}, p99 {ms(t['latency_s_p99'])}, "
                 f"max {ms(t['latency_s_max'])}; period mean {ms(t['period_s_mean'])}, "
                 f"std {ms(t['period_s_std'])}, max {ms(t['period_s_max'])}; "
                 f"deadline misses {t['deadline_misses']}")
    lines.append(f"  safety {s['safety']}")
    lines.append(f"  dropped {s['dropped']}")
    lines.append("  HEALTHY" if s["healthy"] else "  UNHEALTHY: " + "; ".join(s["problems"]))
    return "\n".join(lines)


def write_plot(path: str, scenario, run_dir: Path, n_steps: int) -> None:
    """Top-DOF displacement (uncontrolled vs controlled) and actuator forces, matplotlib Agg."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from structctl_ros.core.closed_loop import physical_displacement, simulate_closed_loop

    trace = load_trace(run_dir)
    unc = simulate_closed_loop(scenario, None, n_steps=n_steps)
    disp = physical_displacement(scenario, trace["x"][:-1])
    t = trace["t"]
    top = scenario.structure.dof_names[-1]
    fig, (ax1, ax2) = plt.subplots(2, 1, sharex=True, figsize=(8, 6))
    ax1.plot(t, unc.displacement[:, -1], label="uncontrolled", lw=0.8)
    ax1.plot(t, disp[:, -1], label="controlled (live nodes)", lw=0.8)
    ax1.set_ylabel(f"{top} displacement [m]")
    ax1.legend()
    for i, act in enumerate(scenario.actuators):
        ax2.plot(t, trace["u"][:, i], label=act.name, lw=0.8)
    ax2.set_ylabel("force [N]")
    ax2.set_xlabel("t [s]")
    ax2.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
