"""``structctl run CONFIG``: run the live node suite (one process per node) and summarize.

Steps: load the scenario; load ``--design`` or design in-process from the config's
``controller`` / ``estimator`` sections; write a per-run params YAML
(``node: ros__parameters:`` form, also usable with ``ros2 run ... --ros-args
--params-file``); start (``recorder`` with ``--bag``,) ``estimator``, ``controller``,
``plant_sim`` as separate processes (own process groups) and then the ``supervisor``
(``--autostart``), which configures and activates them in that order, watches them and
disarms when the plant is done (``--no-supervisor``: the nodes ``--autostart``
themselves, nobody watches; ``--composed``: estimator and controller share one process,
``structctl_ros.nodes.composed``, still managed by their own names). With ``--bag`` the
recorder subscribes at activation to the suite's resolved topics (:func:`recorded_topics`)
and the plant starts only after the recorder announced itself ready, so the bag holds every
message from sample 0; before stopping, the run waits until the recorder reports as many
messages per topic as the nodes published (:func:`published_counts`). ``ROS_DOMAIN_ID``: ``--domain-id``, else the environment's,
else a fresh one; discovery stays on localhost unless ``ROS_AUTOMATIC_DISCOVERY_RANGE``
is set (see docs/networking.md). Wait for the plant's ``trace.npz`` (and, supervised,
for the disarm); stop everything (supervisor first, recorder last; SIGINT, SIGTERM,
SIGKILL after timeouts); read each node's ``<run_dir>/<node>.json``; compare with the
uncontrolled structure under the same disturbance (``simulate_closed_loop(scenario,
None)``) and print a summary (``--json``: as JSON). Exit code 0 only for a healthy run:
every sample, no safe-mode counters, and (supervised) no fault and a final state
``disarmed`` for ``plant done``.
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
from structctl_ros.suite.graph import refuse_if_taken

REPO_ROOT = Path(__file__).resolve().parents[2]
NODES = ("estimator", "controller", "plant_sim")
SUPERVISOR = "supervisor"
RECORDER = "recorder"
STALE_WALL_S = 1.0   # default freshness limit of the supervisor: max(100 periods, 1 s)
COMPOSED = "composed"          # estimator + controller in one process
COMPOSED_NODES = ("estimator", "controller")
READY_TOPIC = "structctl/ready"
ANY_NAMESPACE = "/**/"   # params-file key prefix: the node in any namespace
JOINT_STATE = "sensor_msgs/msg/JointState"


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
    p.add_argument("--composed", action="store_true",
                   help="run estimator and controller in one process (structctl_ros.nodes.composed)")
    p.add_argument("--no-supervisor", action="store_true",
                   help="no supervisor: the nodes configure+activate themselves (--autostart) and "
                        "nobody watches them")
    p.add_argument("--realtime-priority", type=int, default=0, metavar="P",
                   help="run the per-sample threads of plant, estimator and controller under "
                        "SCHED_FIFO priority P (1..99; needs the permission, e.g. root or "
                        "CAP_SYS_NICE; a refusal is reported in /diagnostics). 0 = off")
    p.add_argument("--domain-id", type=int, default=None, metavar="N",
                   help="ROS_DOMAIN_ID of the run (default: $ROS_DOMAIN_ID, else a fresh one)")
    p.add_argument("--stale-after-periods", type=float, default=None, metavar="N",
                   help=f"supervisor: a topic silent for N sample periods is a fault (default: "
                        f"max(100, {STALE_WALL_S:g} s of periods))")
    p.add_argument("--displacement-limit", type=float, default=0.0, metavar="M",
                   help="supervisor: |displacement sensor| above M metres -> safe mode (0 = off)")
    p.add_argument("--force-limit", type=float, default=0.0, metavar="N",
                   help="supervisor: |command| above N newtons -> safe mode (0 = off)")
    return p


def run(args: argparse.Namespace) -> int:
    from structctl_ros.core.scenario import load_scenario

    scenario = load_scenario(args.config)
    run_dir = Path(args.run_dir) if args.run_dir else Path(tempfile.mkdtemp(prefix="structctl_run_"))
    run_dir.mkdir(parents=True, exist_ok=True)
    for stale in ["trace.npz", *(f"{n}.json" for n in (*NODES, RECORDER, SUPERVISOR))]:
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
    if args.composed and not use_estimator:
        raise ConfigError("--composed", "needs the estimator (it composes estimator + controller)",
                          source="argument")
    supervised = not args.no_supervisor
    supervisor = supervisor_params(scenario.dt_s, stale_after_periods=args.stale_after_periods,
                                   displacement_limit_m=args.displacement_limit,
                                   force_limit_n=args.force_limit) if supervised else None
    env = node_environment(args.domain_id)
    # one suite per domain: another suite's same-named nodes would be managed by both supervisors
    refuse_if_taken(int(env["ROS_DOMAIN_ID"]), process_order(nodes, bag=bool(args.bag), supervised=supervised,
                                                            composed=False))
    params_file = write_params(run_dir / "params.yaml", config=Path(args.config).resolve(),
                               design=design_path.resolve(), run_dir=run_dir.resolve(), law=law,
                               lockstep=args.lockstep, duration_s=n_steps * scenario.dt_s,
                               nodes=nodes, bag_dir=args.bag, supervisor=supervisor,
                               extra=realtime_params(nodes, args.realtime_priority))
    timeout = args.timeout or _default_timeout(n_steps, scenario.dt_s, args.lockstep)
    procs = {}
    previous = {sig: signal.signal(sig, _abort) for sig in ABORT_SIGNALS}
    try:
        for proc_name in process_order(nodes, bag=bool(args.bag), supervised=supervised,
                                       composed=args.composed):
            autostart = proc_name == SUPERVISOR or (not supervised and proc_name != RECORDER)
            procs[proc_name] = start_node(proc_name, params_file, run_dir, env, autostart=autostart)
        outcome = wait_for_done(procs, run_dir, timeout)
        if supervised and outcome["done"]:
            wait_for_disarm(procs, run_dir, nodes, timeout_s=30.0)
        if args.bag and outcome["done"]:
            # unsupervised nodes write their counts only when stopped: then the plant's
            # counts are awaited here and the recorder drains the rest when stopped last
            topics = recorded_topics(params_file)
            expected = published_counts(run_dir, topics)
            outcome["bag_expected"] = expected
            outcome["bag_counts"] = drain_recorder(env, expected, timeout_s=30.0)
    except (KeyboardInterrupt, RunAborted) as exc:
        name = exc.signal_name if isinstance(exc, RunAborted) else "SIGINT"
        outcome = {"done": False, "aborted": name, "reason": f"aborted by {name}"}
    finally:
        for sig in (signal.SIGINT, *ABORT_SIGNALS):   # nothing interrupts stopping what we started
            signal.signal(sig, signal.SIG_IGN)
        exit_codes = stop_processes(procs)
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        signal.signal(signal.SIGINT, signal.default_int_handler)
    if COMPOSED in exit_codes:   # one process, two nodes: its exit code is theirs
        exit_codes.update({n: exit_codes[COMPOSED] for n in COMPOSED_NODES})
    summary = summarize(scenario, design, law, run_dir, nodes, n_steps, outcome, exit_codes,
                        lockstep=args.lockstep, domain_id=env["ROS_DOMAIN_ID"], supervised=supervised)
    if args.plot and summary.get("trace") and not summary.get("aborted"):
        write_plot(args.plot, scenario, run_dir, n_steps)
        summary["plot"] = str(args.plot)
    summary.pop("trace", None)
    print(json.dumps(summary, indent=2, default=float) if args.json else format_summary(summary))
    return 0 if summary["healthy"] else 1


class RunAborted(Exception):
    """``structctl run`` received SIGTERM or SIGHUP: stop every process, report what ran."""

    def __init__(self, signal_name: str) -> None:
        super().__init__(signal_name)
        self.signal_name = signal_name


ABORT_SIGNALS = (signal.SIGTERM, signal.SIGHUP)


def _abort(signum, frame) -> None:
    raise RunAborted(signal.Signals(signum).name)


def trace_complete(run_dir: Path) -> bool:
    """The plant wrote the trace of its whole run (an aborted plant writes a partial one)."""
    path = Path(run_dir) / "trace.npz"
    try:
        with np.load(path) as data:
            return bool(data["complete"]) if "complete" in data.files else True
    except (OSError, ValueError, EOFError, KeyError):
        return False   # absent, or being replaced right now


# --------------------------------------------------------------------------------------
# design
# --------------------------------------------------------------------------------------
def _design(scenario, design_arg: str | None, run_dir: Path):
    """``(design, its file)``: ``--design`` checked against the scenario (before any
    process starts), else designed from the scenario and saved into the run dir."""
    # here, not at the top: importing the design code costs ~1 s that `structctl --help` need not pay
    from structctl_ros.core.control.artifact import check_compatible, load_design, save_design
    from structctl_ros.core.control.from_scenario import design_for_scenario

    if design_arg:
        design = load_design(design_arg)
        check_compatible(design, scenario, report_as="--design", source="argument",
                         label=f"design '{design_arg}'")
        return design, Path(design_arg)
    design = design_for_scenario(scenario)
    path = run_dir / "design.json"
    save_design(design, path)
    return design, path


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
def supervisor_params(dt_s: float, *, stale_after_periods: float | None = None,
                      displacement_limit_m: float = 0.0, force_limit_n: float = 0.0) -> dict[str, Any]:
    """The supervisor's run-specific parameters (``managed_nodes`` is added by write_params).

    Default freshness limit: ``max(100, STALE_WALL_S / dt_s)`` periods -- a loaded 2-core
    machine easily stalls a Python node for tens of milliseconds, which must not count as a
    fault in a normal run (the fault drills pass their own, tighter value).
    """
    for name, value in (("--displacement-limit", displacement_limit_m), ("--force-limit", force_limit_n)):
        if not (math.isfinite(value) and value >= 0):
            raise ConfigError(name, f"expected >= 0 (0 = off), got {value}", source="argument")
    if stale_after_periods is None:
        stale_after_periods = max(100.0, STALE_WALL_S / dt_s)
    elif not (math.isfinite(stale_after_periods) and stale_after_periods > 0):
        raise ConfigError("--stale-after-periods", f"expected a positive number, got {stale_after_periods}",
                          source="argument")
    return {"auto_arm": True, "safe_mode_action": "zero", "stale_after_periods": float(stale_after_periods),
            "displacement_limit_m": float(displacement_limit_m), "force_limit_n": float(force_limit_n)}


def write_params(path: Path, *, config: Path, design: Path, run_dir: Path, law: str, lockstep: bool,
                 duration_s: float, nodes: list[str], bag_dir: str | None = None,
                 supervisor: dict[str, Any] | None = None, extra: dict[str, dict] | None = None,
                 namespace: str = "") -> Path:
    """Per-run params YAML in the ``/**/node_name: ros__parameters:`` form.

    ``supervisor``: the supervisor's parameters (:func:`supervisor_params`; None = no
    supervisor) -- it manages ``nodes`` in that order (and the recorder with ``bag_dir``).
    ``extra``: node -> parameters merged over the generated ones (fault drills).
    ``namespace``: the suite's namespace (the recorder's topic list is resolved in it).
    """
    import yaml

    common = {"config_file": str(config), "design_file": str(design), "run_dir": str(run_dir),
              "lockstep": bool(lockstep)}
    waiting = ",".join([n for n in nodes if n != "plant_sim"] + ([RECORDER] if bag_dir else []))
    applied_readers = int("estimator" in nodes) + int(bool(bag_dir))
    readers = 1 + int(bool(bag_dir))   # the next node (+ the recorder) must hear every output
    params = {
        "plant_sim": {"ros__parameters": common | {"duration_s": float(duration_s), "wait_for": waiting,
                                                    "publish_truth": bool(bag_dir),
                                                    "min_output_subscribers": applied_readers,
                                                    # no supervisor, nobody to grant authority
                                                    "command_authority": "supervisor" if supervisor is not None
                                                    else "any"}},
        "controller": {"ros__parameters": common | {"law": law, "min_output_subscribers": readers,
                                                     "command_authority": "supervisor" if supervisor is not None
                                                     else "any"}},
        "estimator": {"ros__parameters": common | {"min_output_subscribers": readers}},
    }
    if supervisor is not None:
        params[SUPERVISOR] = {"ros__parameters": common | {"managed_nodes": list(nodes)} | supervisor
                              | ({"recorder_node": RECORDER} if bag_dir else {})}
    for node, values in (extra or {}).items():
        params.setdefault(node, {"ros__parameters": dict(common)})["ros__parameters"].update(values)
    if bag_dir:
        recorder = {"bag_dir": str(Path(bag_dir).resolve()), "ready_topic": READY_TOPIC,
                    "topics": [f"{name}:{msg_type}" for name, msg_type in
                               suite_topics(params, nodes, lockstep=lockstep,
                                            namespace=namespace).values()]}
        params[RECORDER] = {"ros__parameters": recorder | params.get(RECORDER, {}).get("ros__parameters", {})}
    # ``/**/node``: the parameters apply to the node in whatever namespace it runs (``__ns:=``)
    path.write_text(yaml.safe_dump({f"{ANY_NAMESPACE}{node}": values for node, values in params.items()},
                                   sort_keys=False))
    return path


def resolve_in(namespace: str, name: str) -> str:
    """Absolute name of topic ``name`` for a node in ``namespace`` ("" or "/" = the root)."""
    if name.startswith("/"):
        return name
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    return f"{ns}/{name}"


def suite_topics(params: dict, nodes: list[str], *, lockstep: bool,
                 namespace: str = "") -> dict[str, tuple[str, str]]:
    """The suite's topics as ``key -> (resolved name, type)``, in subscription order.

    Order matters (see ``nodes.recorder``): the topics whose readers the publishers count
    before they start -- ``estimate``, ``command``, ``applied``, ``sensors`` -- come last,
    so a publisher that sees the recorder on those has matched the earlier ones too.
    """
    def param(node: str, key: str, default: str) -> str:
        return str(params.get(node, {}).get("ros__parameters", {}).get(key, default))

    out: dict[str, tuple[str, str]] = {
        "diagnostics": (resolve_in(namespace, "diagnostics"), "diagnostic_msgs/msg/DiagnosticArray"),
        "plant_done": (resolve_in(namespace, param("plant_sim", "done_topic", "plant_done")), "std_msgs/msg/Bool"),
    }
    if lockstep:
        out["clock"] = ("/clock", "rosgraph_msgs/msg/Clock")
    if params.get("plant_sim", {}).get("ros__parameters", {}).get("publish_truth", True):
        out["truth"] = (resolve_in(namespace, param("plant_sim", "truth_topic", "truth")), JOINT_STATE)
    array_topic = param("controller", "command_array_topic", "")
    if array_topic:
        out["command_array"] = (resolve_in(namespace, array_topic), "std_msgs/msg/Float64MultiArray")
    if "estimator" in nodes:
        out["estimate"] = (resolve_in(namespace, param("estimator", "estimate_topic", "estimate")), JOINT_STATE)
    out["command"] = (resolve_in(namespace, param("controller", "command_topic", "command")), JOINT_STATE)
    out["applied"] = (resolve_in(namespace, param("plant_sim", "applied_topic", "applied")), JOINT_STATE)
    out["sensors"] = (resolve_in(namespace, param("plant_sim", "sensors_topic", "sensors")), JOINT_STATE)
    return out


def recorded_topics(params_file: Path) -> dict[str, str]:
    """``key -> resolved name`` of the topics the recorder of ``params_file`` records."""
    import yaml

    params = yaml.safe_load(Path(params_file).read_text())
    entries = params[f"{ANY_NAMESPACE}{RECORDER}"]["ros__parameters"]["topics"]
    names = [e.partition(":")[0] for e in entries]
    return {name.rsplit("/", 1)[1]: name for name in names}


def process_order(nodes: list[str], *, bag: bool, supervised: bool, composed: bool) -> list[str]:
    """Processes to start, in order: recorder, nodes (estimator+controller as one
    ``composed`` process with ``composed``), supervisor."""
    procs = list(nodes)
    if composed:
        first = min(procs.index(n) for n in COMPOSED_NODES)
        procs = [n for n in procs if n not in COMPOSED_NODES]
        procs.insert(first, COMPOSED)
    return ([RECORDER] if bag else []) + procs + ([SUPERVISOR] if supervised else [])


def realtime_params(nodes: list[str], priority: int) -> dict[str, dict]:
    """``realtime_priority`` for the data-path nodes (``extra`` of :func:`write_params`)."""
    if not 0 <= int(priority) <= 99:
        raise ConfigError("--realtime-priority", f"expected 0..99, got {priority}", source="argument")
    if not priority:
        return {}
    return {node: {"realtime_priority": int(priority)} for node in nodes if node in NODES}


def node_environment(domain_id: int | None = None) -> dict[str, str]:
    """Environment for the node processes: domain id (``domain_id``, else
    ``$ROS_DOMAIN_ID``, else a fresh one), localhost discovery unless the user set
    ``ROS_AUTOMATIC_DISCOVERY_RANGE``, import paths."""
    env = dict(os.environ)
    if domain_id is not None:
        # FastDDS port arithmetic: 7400 + 250 * id + ... must stay below 65536 (0..232)
        if not 0 <= int(domain_id) <= 232:
            raise ConfigError("--domain-id", f"expected 0..232, got {domain_id}", source="argument")
        env["ROS_DOMAIN_ID"] = str(int(domain_id))
    elif not env.get("ROS_DOMAIN_ID"):
        env["ROS_DOMAIN_ID"] = str(1 + (os.getpid() * 13 + int(time.time())) % 101)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    paths = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
    if str(REPO_ROOT) not in paths:
        env["PYTHONPATH"] = os.pathsep.join([str(REPO_ROOT), *paths])
    env["PYTHONUNBUFFERED"] = "1"
    return env


def start_node(node: str, params_file: Path, run_dir: Path, env: dict[str, str], *,
               autostart: bool = True, log_name: str | None = None) -> subprocess.Popen:
    """``python -m structctl_ros.nodes.<node> [--autostart] --ros-args --params-file FILE``.

    The recorder always starts recording by itself (it has no ``--autostart`` switch); a
    supervisor finds it active and only deactivates it last.
    """
    cmd = [sys.executable, "-m", f"structctl_ros.nodes.{node}"]
    if autostart and node != RECORDER:
        cmd.append("--autostart")
    cmd += ["--ros-args", "--params-file", str(params_file)]
    log = open(run_dir / f"{log_name or node}.log", "wb")  # noqa: SIM115 - closed with the process
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True)
    proc._structctl_log = log  # type: ignore[attr-defined]
    return proc


def wait_for_done(procs: dict[str, subprocess.Popen], run_dir: Path, timeout_s: float) -> dict:
    """Wait until the plant wrote ``trace.npz`` (done), a node exited, or the timeout."""
    deadline = time.monotonic() + timeout_s
    trace = run_dir / "trace.npz"
    while time.monotonic() < deadline:
        if trace.exists() and trace_complete(run_dir):
            return {"done": True, "reason": "plant done"}
        for name, proc in procs.items():
            if proc.poll() is not None:
                if trace.exists() and trace_complete(run_dir):
                    return {"done": True, "reason": "plant done"}
                return {"done": False, "reason": f"node {name} exited early with code {proc.returncode} "
                                                 f"(see {run_dir / (name + '.log')})"}
        time.sleep(0.05)
    return {"done": False, "reason": f"timeout after {timeout_s:g} s without plant done"}


def wait_for_disarm(procs: dict[str, subprocess.Popen], run_dir: Path, nodes: list[str], *,
                    timeout_s: float) -> bool:
    """After ``plant done``: wait until the supervisor deactivated every node (each writes
    its ``<node>.json`` on deactivate), so it is not stopped before it disarmed."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if all((run_dir / f"{n}.json").exists() for n in nodes):
            return True
        if procs[SUPERVISOR].poll() is not None:
            return False
        time.sleep(0.05)
    return False


def published_counts(run_dir: Path, topics: dict[str, str]) -> dict[str, int]:
    """Messages the nodes published per recorded topic (resolved name -> count), from the
    plant's trace (one ``clock``/``applied``/``sensors``/``truth`` per sample) and the
    ``<node>.json`` counters (a command or estimate per update, failed ones included).
    Topics without a publish count (``diagnostics``, ``plant_done``) are left out."""
    out: dict[str, int] = {}
    trace = run_dir / "trace.npz"
    if trace.exists():
        with np.load(trace) as data:
            samples = int(data["n_done"])
        for key in ("clock", "applied", "sensors", "truth"):
            if key in topics:
                out[topics[key]] = samples
    for node, keys, counters in (("controller", ("command", "command_array"), ("commands", "update_failures")),
                                 ("estimator", ("estimate",), ("updates", "update_failures"))):
        stats = (_node_stats(run_dir, node) or {}).get("stats", {})
        if all(c in stats for c in counters):
            for key in keys:
                if key in topics:
                    out[topics[key]] = sum(int(stats[c]) for c in counters)
    return out


def drain_recorder(env: dict[str, str], expected: dict[str, int], *, timeout_s: float) -> dict | None:
    """Wait until the recorder's ``/diagnostics`` status (per-topic counts, published every
    ``diagnostics_period_s``) reports at least ``expected`` messages per topic. Returns the
    last reported counts (None if it never reported)."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.context import Context

    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", env["ROS_AUTOMATIC_DISCOVERY_RANGE"])
    ctx = Context()
    rclpy.init(context=ctx, domain_id=int(env["ROS_DOMAIN_ID"]))
    seen: list[dict] = []
    try:
        node = rclpy.create_node("structctl_run_drain", context=ctx)
        from structctl_ros.nodes.common import DIAGNOSTICS_TOPIC, diagnostics_qos
        from structctl_ros.nodes.recorder import recorded_counts

        def on_diagnostics(msg: DiagnosticArray) -> None:
            seen.extend(recorded_counts({kv.key: kv.value for kv in st.values})
                        for st in msg.status if st.name == f"/{RECORDER}")

        node.create_subscription(DiagnosticArray, f"/{DIAGNOSTICS_TOPIC}", on_diagnostics,
                                 diagnostics_qos())
        from rclpy.executors import SingleThreadedExecutor

        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        end = time.monotonic() + timeout_s
        def complete() -> bool:
            return bool(seen) and all(seen[-1].get(t, 0) >= n for t, n in expected.items())

        while time.monotonic() < end and not complete():
            executor.spin_once(timeout_sec=0.1)
        executor.shutdown()
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    return seen[-1] if seen else None


def stop_processes(procs: dict[str, subprocess.Popen], *, grace_s: float = 10.0) -> dict[str, int | None]:
    """Stop in stages -- the supervisor first (it must not react to the others going away),
    then the nodes, the recorder last (it stores what the others sent until the end). Per
    stage: SIGINT each process group, then SIGTERM, then SIGKILL. Returns the exit codes."""
    first = [n for n in procs if n == SUPERVISOR]
    last = [n for n in procs if n == RECORDER]
    middle = [n for n in procs if n not in first and n not in last]
    for stage in (first, middle, last):
        _signal_stage([procs[n] for n in stage], grace_s)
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
def _signal_stage(stage: list[subprocess.Popen], grace_s: float) -> None:
    for sig, wait_s in ((signal.SIGINT, grace_s), (signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
        alive = [p for p in stage if p.poll() is None]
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
              exit_codes: dict, *, lockstep: bool, domain_id: str, supervised: bool = False) -> dict:
    """The run summary (plain JSON-able dict); ``healthy`` decides the exit code."""
    from structctl_ros.core.sim.closed_loop import physical_displacement, simulate_closed_loop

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
    if outcome.get("aborted"):
        summary["aborted"] = outcome["aborted"]
    if outcome["done"] or (outcome.get("aborted") and (run_dir / "trace.npz").exists()):
        trace = load_trace(run_dir)   # aborted: the samples that ran
        summary["trace"] = True
        summary["samples_run"] = int(trace["u"].shape[0])
        unc = simulate_closed_loop(scenario, None, n_steps=max(1, int(trace["u"].shape[0])))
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
                                        "clipped_commands", "foreign_commands", "authority_zero_samples")}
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
    if safety.get("authority_zero_samples"):
        problems.append(f"authority_zero_samples: {safety['authority_zero_samples']} (zero force: safe mode "
                        "or the supervisor's heartbeat lost)")
    if safety.get("foreign_commands"):
        problems.append(f"foreign_commands: {safety['foreign_commands']} dropped, from "
                        f"{plant.get('foreign_command_sources', '?')}")
    if outcome["done"] and plant.get("samples") != n_steps:
        problems.append(f"plant ran {plant.get('samples')} of {n_steps} samples")
    if "bag_expected" in outcome:
        recorded = outcome.get("bag_counts") or {}
        summary["bag"] = {"published": outcome["bag_expected"], "recorded": recorded}
        missing = {t: n - recorded.get(t, 0) for t, n in outcome["bag_expected"].items()
                   if recorded.get(t, 0) < n}
        if missing:
            problems.append(f"recorder missed messages (topic: count) {missing}")
    if supervised:
        summary["supervisor"] = supervisor_summary(_node_stats(run_dir, SUPERVISOR), problems)
    summary["problems"] = problems
    summary["healthy"] = not problems
    return summary


def _json_list(value) -> list:
    if isinstance(value, list):
        return value
    try:
        out = json.loads(value) if isinstance(value, str) else []
    except json.JSONDecodeError:
        return []
    return out if isinstance(out, list) else []


def supervisor_summary(data: dict | None, problems: list[str]) -> dict:
    """The supervisor part of the summary from its ``supervisor.json``; appends problems:
    any fault, or a final state other than ``disarmed`` for ``plant done``."""
    from structctl_ros.core.supervision import PLANT_DONE

    if data is None:
        problems.append("node supervisor wrote no final stats")
        return {}
    st = data.get("stats", {})
    out = {"state": st.get("supervisor_state"), "reason": st.get("state_reason"),
           "faults_total": st.get("faults_total"),
           "detection_delay_s_max": _finite(st.get("detection_delay_s_max")),
           "faults": _json_list(st.get("faults")), "state_log": _json_list(st.get("state_log"))}
    if data.get("failure"):
        problems.append(f"node supervisor: {data['failure']}")
    if out["faults_total"]:
        kinds = ", ".join(f"{f.get('kind')}({f.get('source')})" for f in out["faults"])
        problems.append(f"supervisor detected {out['faults_total']} fault(s): {kinds}")
    if (out["state"], out["reason"]) != ("disarmed", PLANT_DONE):
        problems.append(f"supervisor ended in state {out['state']!r} ({out['reason']}), expected "
                        f"'disarmed' ({PLANT_DONE})")
    return out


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
        lines.append(f"  top DOF {r['top_dof']}: peak reduction {_pct(r['top_peak_reduction_pct'])}, "
                     f"rms reduction {_pct(r['top_rms_reduction_pct'])}")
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
    sup = s.get("supervisor")
    if sup:
        delay = sup.get("detection_delay_s_max")
        lines.append(f"  supervisor: {sup.get('state')} ({sup.get('reason')}), faults {sup.get('faults_total')}"
                     + (f", max detection delay {1e3 * delay:.1f} ms" if delay is not None else ""))
        for f in sup.get("faults", []):
            lines.append(f"    fault {f.get('kind')}({f.get('source')}): {f.get('detail')}")
    if s.get("plot"):
        lines.append(f"  response plot (uncontrolled vs controlled, force): {Path(s['plot']).resolve()}")
    lines.append("  HEALTHY" if s["healthy"] else "  UNHEALTHY: " + "; ".join(s["problems"]))
    return "\n".join(lines)


def _pct(value) -> str:
    return "n/a" if value is None else f"{value:.1f}%"


def write_plot(path: str, scenario, run_dir: Path, n_steps: int) -> None:
    """Top-DOF displacement (uncontrolled vs live) and actuator forces (:func:`plots.plot_response`)."""
    from structctl_ros.core.sim.closed_loop import physical_displacement, simulate_closed_loop
    from structctl_ros.core.plots import plot_response

    trace = load_trace(run_dir)
    unc = simulate_closed_loop(scenario, None, n_steps=n_steps)
    disp = physical_displacement(scenario, trace["x"][:-1])
    plot_response(trace["t"], unc.displacement[:, -1], disp[:, -1], trace["u"], path,
                  dof_name=scenario.structure.dof_names[-1],
                  force_names=[a.name for a in scenario.actuators])
