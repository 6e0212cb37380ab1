"""``structctl run`` as a function: run the live node suite on a scenario and summarize it.

Steps of :func:`run_suite`: load the scenario; load ``design`` (checked against the scenario
before any process starts) or design in-process from the config's ``controller`` /
``estimator`` sections; refuse a domain where another suite's nodes run; write the per-run
params file (:func:`~structctl_ros.suite.composition.write_params`); start the processes in
:func:`~structctl_ros.suite.composition.process_order` -- (``recorder`` with a bag,)
``estimator``, ``controller``, ``plant_sim``, then the ``supervisor`` (``--autostart``),
which configures and activates them in that order, watches them and disarms when the
plant is done (unsupervised: the nodes ``--autostart`` themselves, nobody watches;
``composed``: estimator and controller share one process, still managed by their own
names). With a bag the recorder subscribes at activation to the suite's resolved topics
and the plant starts only after the recorder announced itself ready, so the bag holds
every message from sample 0; before stopping, the run waits until the recorder reports as
many messages per topic as the nodes published. Wait for the plant's ``trace.npz`` (and,
supervised, for the disarm); stop everything (supervisor first, recorder last); summarize
(:func:`~structctl_ros.suite.summary.summarize`). SIGINT, SIGTERM and SIGHUP abort the
run: every process is stopped and the summary reports what ran. So does a process that
exits early (the supervisor killed, a node crashed): the run notices, stops the others and
summarizes what ran, marked aborted. The recorder is not one of those: a failed or lost
recorder is a problem of the run (the summary counts what is on disk), not its end -- unless
the bag is required (``bag_required``): then the run disarms first, then stops, and says why.
With ``report`` the run's HTML report (:func:`~structctl_ros.bag.report_html.write_report`) is
written from the bag at the end (a run without ``bag_dir`` records into ``<run_dir>/bag`` for it).
``hardware``: a rig instead of ``plant_sim`` (:mod:`structctl_ros.suite.hardware`: the supervisor
ends the run, a signal finishes it with the rig at zero force, the summary is a
:class:`~structctl_ros.suite.hardware.HardwareSummary`); ``namespace``: the whole suite runs under it.
"""
from __future__ import annotations

import dataclasses
import signal
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping

from structctl_ros.bag.report_html import write_report
from structctl_ros.core.errors import ConfigError, StructCtlError
from structctl_ros.nodes.estimator import applied_is_previous_command
from structctl_ros.suite.composition import (COMPOSED, COMPOSED_NODES, NODES, RECORDER, RIG_TIMEOUT_S, SUPERVISOR,
                                             autostarts, check_namespace, check_topics, process_order,
                                             realtime_params, recorded_topics, run_steps, suite_nodes,
                                             supervisor_params, write_params)
from structctl_ros.suite.graph import refuse_if_taken
from structctl_ros.suite.processes import (ABORT_SIGNALS, RunAborted, aborted_outcome, drain_recorder,
                                           node_environment, raise_run_aborted, recorder_failure, request_disarm,
                                           start_node, stop_processes, wait_for_disarm, wait_for_done)
from structctl_ros.suite.hardware import end_hardware_run, hardware_supervisor, summarize_hardware, wait_for_hardware
from structctl_ros.suite.run_criteria import with_stored_criteria
from structctl_ros.suite.summary import RunSummary, published_counts, summarize, write_plot

DISARM_TIMEOUT_S = 30.0
DRAIN_TIMEOUT_S = 30.0


@dataclass(frozen=True, kw_only=True)
class RunOptions:
    """Options of a live run (the ``structctl run`` command line).

    Attributes
    ----------
    config : scenario YAML
    design : design artifact JSON (None: designed in-process from the config)
    duration_s : run length (s; 0 = the config's)
    lockstep : deterministic lockstep (the plant waits for each command)
    law : control law of the design (None: the design's default)
    bag_dir : record the run with the recorder node into this directory (None: no bag)
    bag_required : a failed recorder stops the run (disarmed first); False: the run goes on
        and the summary lists the failure
    run_dir : directory for params, logs, stats and trace (None: a new temporary one)
    timeout_s : wall-time limit (s; 0 = estimated from the run length)
    estimator : start the estimator (False: direct output feedback laws only)
    composed : estimator and controller in one process
    supervised : start the supervisor (False: the nodes autostart, nobody watches)
    realtime_priority : SCHED_FIFO priority of the per-sample threads (0 = off)
    domain_id : ROS_DOMAIN_ID (None: ``$ROS_DOMAIN_ID``, else a fresh one)
    stale_after_periods, displacement_limit_m, force_limit_n : supervisor limits
        (:func:`~structctl_ros.suite.composition.supervisor_params`)
    plot : write the response plot here (None: no plot)
    report : write the run's HTML report here at the end (None: none; without ``bag_dir`` the run
        records into ``<run_dir>/bag``); a report that cannot be written is a problem of the run
    hardware : a rig instead of ``plant_sim`` (:mod:`structctl_ros.suite.hardware`); ``duration_s``
        then counts from the first sample the suite ran on and may exceed the config's
    namespace : the suite's namespace ("" = the root)
    rig_timeout_s : hardware: how long the supervisor waits for the rig's first samples (s)
    stuck_sensor_periods : hardware: a channel constant to the bit this long is stuck (None:
        as the freshness limit; 0 = off)
    notify : hardware: called with a line whenever the run's stage changes (waiting for the
        rig, running, safe mode); None: silent
    topics : topic key -> the suite's name for it (``--topic sensors:=/robot_joint_states``:
        :func:`~structctl_ros.suite.composition.parse_topic_remaps`; relative names resolve in
        ``namespace``), e.g. a ros2_control robot's topics instead of remapping the robot
    """

    config: Path
    design: Path | None = None
    duration_s: float = 0.0
    lockstep: bool = False
    law: str | None = None
    bag_dir: Path | None = None
    bag_required: bool = False
    run_dir: Path | None = None
    timeout_s: float = 0.0
    estimator: bool = True
    composed: bool = False
    supervised: bool = True
    realtime_priority: int = 0
    domain_id: int | None = None
    stale_after_periods: float | None = None
    displacement_limit_m: float = 0.0
    force_limit_n: float = 0.0
    plot: Path | None = None
    report: Path | None = None
    hardware: bool = False
    namespace: str = ""
    rig_timeout_s: float = RIG_TIMEOUT_S
    stuck_sensor_periods: float | None = None
    notify: Callable[[str], None] | None = None
    topics: Mapping[str, str] = dataclasses.field(default_factory=dict)


def run_suite(options: RunOptions) -> RunSummary:
    """Run the live suite as ``options`` say; the summary's ``healthy`` decides the exit code.

    Raises
    ------
    ConfigError
        A bad option (law, duration, domain id, limits) or a design of another config,
        before any process starts.
    """
    from structctl_ros.core.scenario import load_scenario

    check_topics(options.topics)   # a bad --topic is refused before anything is designed or started
    scenario = load_scenario(options.config)
    run_dir = Path(options.run_dir) if options.run_dir else Path(tempfile.mkdtemp(prefix="structctl_run_"))
    run_dir.mkdir(parents=True, exist_ok=True)
    if options.report is not None:
        if not Path(options.report).resolve().parent.is_dir():
            raise ConfigError("--report", f"expected a file in an existing directory, got '{options.report}'",
                              source="argument")
        if options.bag_dir is None:   # the report is made from the run's bag
            options = dataclasses.replace(options, bag_dir=run_dir / "bag")
    for stale in ["trace.npz", *(f"{n}.json" for n in (*NODES, RECORDER, SUPERVISOR))]:
        (run_dir / stale).unlink(missing_ok=True)  # a reused run dir must not fake "done"
    design, design_path = load_or_design(scenario, options.design, run_dir)
    law = options.law or design.default_law
    if law not in design.gains:
        raise ConfigError("--law", f"unknown law {law!r}; the design offers {sorted(design.gains)}",
                          source="argument")
    n_steps = run_steps(scenario, options.duration_s, hardware=options.hardware)
    use_estimator = design.estimator_kind != "none" and options.estimator
    if design.law_signals[law] == "state" and not use_estimator:
        raise ConfigError("--law", f"law {law!r} needs the state estimate but the estimator is off",
                          source="argument")
    nodes = suite_nodes(estimator=use_estimator, hardware=options.hardware)
    if options.composed and not use_estimator:
        raise ConfigError("--composed", "needs the estimator (it composes estimator + controller)",
                          source="argument")
    supervised, bag = options.supervised, options.bag_dir is not None
    if options.bag_required and not bag:
        raise ConfigError("--bag-required", "needs --bag DIR: there is no bag to require", source="argument")
    supervisor = supervisor_params(scenario.dt_s, stale_after_periods=options.stale_after_periods,
                                   displacement_limit_m=options.displacement_limit_m,
                                   force_limit_n=options.force_limit_n) if supervised else None
    if options.hardware:   # a rig instead of plant_sim: the supervisor ends the run
        supervisor = hardware_supervisor(options, supervisor, scenario.dt_s, n_steps)
    env = node_environment(options.domain_id)
    # one suite per domain: another suite's same-named nodes would be managed by both supervisors
    refuse_if_taken(int(env["ROS_DOMAIN_ID"]), process_order(nodes, bag=bag, supervised=supervised, composed=False),
                    namespace=check_namespace(options.namespace))
    params_file = write_params(run_dir / "params.yaml", config=Path(options.config).resolve(),
                               design=design_path.resolve(), run_dir=run_dir.resolve(), law=law,
                               lockstep=options.lockstep, duration_s=n_steps * scenario.dt_s,
                               nodes=nodes, bag_dir=str(options.bag_dir) if bag else None, supervisor=supervisor,
                               extra=realtime_params(nodes, options.realtime_priority)
                               # the recorder's recorder.json (its failure, at once) goes to the run dir
                               | ({RECORDER: {"run_dir": str(run_dir.resolve())}} if bag else {}),
                               namespace=options.namespace, topics=options.topics,
                               estimator_reads_command=use_estimator and not applied_is_previous_command(design))
    timeout = options.timeout_s or default_timeout_s(n_steps, scenario.dt_s, options.lockstep) + (
        options.rig_timeout_s if options.hardware else 0.0)
    procs, outcome = {}, {"done": False, "reason": "not started"}
    required = (lambda: _required_bag_failed(run_dir)) if options.bag_required else None
    previous = {sig: signal.signal(sig, raise_run_aborted) for sig in ABORT_SIGNALS}
    try:
        for proc_name in process_order(nodes, bag=bag, supervised=supervised, composed=options.composed):
            procs[proc_name] = start_node(proc_name, params_file, run_dir, env, namespace=options.namespace,
                                          autostart=autostarts(proc_name, supervised=supervised))
        wait = {"stop_if": required, "optional": () if options.bag_required else (RECORDER,)}
        outcome = wait_for_hardware(env, procs, run_dir, timeout, options, nodes, duration_s=n_steps * scenario.dt_s,
                                    **wait) if options.hardware else wait_for_done(procs, run_dir, timeout, **wait)
        if outcome.get("aborted") and supervised and procs[SUPERVISOR].poll() is None:
            # a process exited or a required bag failed: disarm first, the nodes stop in a safe state
            answer = request_disarm(env, timeout_s=DISARM_TIMEOUT_S, namespace=options.namespace)
            disarmed = answer.startswith("ok") and wait_for_disarm(procs, run_dir, nodes, timeout_s=DISARM_TIMEOUT_S)
            outcome["reason"] += f"; disarmed first ({answer})" if disarmed else f"; disarm failed ({answer})"
        if supervised and outcome["done"]:
            wait_for_disarm(procs, run_dir, nodes, timeout_s=DISARM_TIMEOUT_S)
        if bag and outcome["done"]:
            # unsupervised nodes write their counts only when stopped: then the plant's
            # counts are awaited here and the recorder drains the rest when stopped last
            expected = published_counts(run_dir, recorded_topics(params_file))
            outcome["bag_expected"] = expected
            outcome["bag_counts"] = drain_recorder(env, expected, timeout_s=DRAIN_TIMEOUT_S,
                                                   recorder=procs[RECORDER], namespace=options.namespace)
    except (KeyboardInterrupt, RunAborted) as exc:
        outcome = aborted_outcome(exc.signal_name if isinstance(exc, RunAborted) else "SIGINT")
    finally:
        for sig in (signal.SIGINT, *ABORT_SIGNALS):   # nothing interrupts stopping what we started
            signal.signal(sig, signal.SIG_IGN)
        if options.hardware:   # still running (a signal, a timeout, an early exit): finish, zero force
            outcome = end_hardware_run(env, procs, run_dir, outcome, namespace=options.namespace)
        exit_codes = stop_processes(procs)
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        signal.signal(signal.SIGINT, signal.default_int_handler)
    outcome["pids"] = {name: proc.pid for name, proc in procs.items()}
    if bag:   # what the nodes published (an aborted run: up to where they stopped) against the bag
        outcome["bag_dir"] = str(options.bag_dir)
        outcome.setdefault("bag_expected", published_counts(run_dir, recorded_topics(params_file)))
    if COMPOSED in exit_codes:   # one process, two nodes: its exit code is theirs
        exit_codes.update({n: exit_codes[COMPOSED] for n in COMPOSED_NODES})
    if options.hardware:
        summary = summarize_hardware(scenario, design, law, run_dir, nodes, n_steps, outcome, exit_codes,
                                     domain_id=env["ROS_DOMAIN_ID"], namespace=options.namespace,
                                     topics=recorded_topics(params_file) if bag else None,
                                     sensors_topic=options.topics.get("sensors", "sensors"))
    else:
        summary = summarize(scenario, design, law, run_dir, nodes, n_steps, outcome, exit_codes,
                            lockstep=options.lockstep, domain_id=env["ROS_DOMAIN_ID"], supervised=supervised)
        summary = with_stored_criteria(summary, options.bag_dir if bag else None)   # before the report reads it
    if options.plot and summary.has_trace and not summary.aborted:
        write_plot(options.plot, scenario, run_dir, n_steps)
        summary = summary.with_plot(options.plot)
    if options.report is not None:
        summary = _with_report(summary, options.report, options.bag_dir, options.config, design_path)
    return summary


def _with_report(summary: RunSummary, report: Path, bag_dir: Path, config: Path, design: Path) -> RunSummary:
    """``summary`` after writing the run's report from its bag (with the run's config and design);
    a run without a trace, or a report that cannot be written, adds a problem instead."""
    if not summary.has_trace or summary.aborted:
        why = f"aborted ({summary.aborted})" if summary.aborted else "no trace"
        return dataclasses.replace(summary, problems=(*summary.problems, f"report not written: the run {why}"))
    try:
        write_report([bag_dir], report, config=config, design=design)
    except (StructCtlError, OSError) as exc:
        return dataclasses.replace(summary, problems=(*summary.problems, f"report not written: {exc}"))
    return summary


def _required_bag_failed(run_dir: Path) -> tuple[str, str] | None:
    """``stop_if`` of a run whose bag is required: ``(what, reason)`` once the recorder failed."""
    failure = recorder_failure(run_dir)
    if failure is None:
        return None
    return "recorder failed (--bag-required)", f"stopped: the recorder failed and the bag is required ({failure})"


def load_or_design(scenario, design: Path | None, run_dir: Path):
    """``(design, its file)``: ``design`` checked against the scenario (before any process
    starts), else designed from the scenario and saved as ``<run_dir>/design.json``."""
    # here, not at the top: importing the design code costs ~1 s that `structctl --help` need not pay
    from structctl_ros.core.control.artifact import check_compatible, load_design, save_design
    from structctl_ros.core.control.from_scenario import design_for_scenario

    if design:
        loaded = load_design(design)
        check_compatible(loaded, scenario, report_as="--design", source="argument",
                         label=f"design '{design}'")
        return loaded, Path(design)
    designed = design_for_scenario(scenario)
    path = Path(run_dir) / "design.json"
    save_design(designed, path)
    return designed, path


def default_timeout_s(n_steps: int, dt_s: float, lockstep: bool) -> float:
    """Wall-time limit of a run of ``n_steps`` samples: generous, it only guards against a hang."""
    return 60.0 + (n_steps * 0.02 if lockstep else 3.0 * n_steps * dt_s)
