"""The composition of a node suite: which nodes, in which order, on which topics, with which parameters.

One definition, read by ``structctl run`` (:mod:`structctl_ros.suite.run`), the fault drills
(:mod:`structctl_ros.suite.drills`), the launch file (``launch/structctl.launch.py``) and the
benchmarks: the data-path nodes :data:`NODES`, the per-run params file (:func:`write_params`,
``/**/node: ros__parameters:`` form, also usable with ``ros2 run ... --ros-args --params-file``),
the supervisor's run parameters (:func:`supervisor_params`), the data topics' QoS per mode
(:func:`data_qos`), the suite-side topic names (:func:`parse_topic_remaps`, ``structctl run
--topic KEY:=NAME``), the topics the recorder records (:func:`suite_topics`) and the process
start order (:func:`process_order`).
"""
from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any, Mapping, Sequence

from structctl_ros.core.errors import ConfigError
from structctl_ros.nodes.supervisor_config import watch_topics

NODES = ("estimator", "controller", "plant_sim")
SUPERVISOR = "supervisor"
RECORDER = "recorder"
COMPOSED = "composed"          # estimator + controller in one process
COMPOSED_NODES = ("estimator", "controller")
#: default freshness limit of the supervisor: max(100 periods, STALE_WALL_S)
STALE_WALL_S = 1.0
READY_TOPIC = "structctl/ready"
ANY_NAMESPACE = "/**/"   # params-file key prefix: the node in any namespace
JOINT_STATE = "sensor_msgs/msg/JointState"
#: data-topic QoS (node parameters ``qos_reliability``, ``qos_depth``) per mode: see :func:`data_qos`
LOCKSTEP_QOS = {"qos_reliability": "reliable", "qos_depth": 100}
REALTIME_QOS = {"qos_reliability": "best_effort", "qos_depth": 1}
#: hardware mode (a rig instead of ``plant_sim``, see :func:`suite_nodes`): best effort as in real
#: time, but deep enough that a rig's bursts (a reordered pair, samples released together after a
#: transport delay) reach the nodes whole
HARDWARE_QOS = {"qos_reliability": "best_effort", "qos_depth": 100}
#: hardware mode: the command writers (the controller's ``command`` and ``command_array``, the
#: supervisor's zero command) are reliable, which matches a reliable reader (a ros2_control robot:
#: PickNik's topic_based_ros2_control, a ``forward_command_controller``) and a best-effort one
HARDWARE_COMMAND_QOS = {"command_qos_reliability": "reliable"}
#: ``--topic KEY:=NAME``: the suite's topic keys and the node parameter naming each topic; the
#: common ones are in every node's parameters, ``command_array`` in the controller's only
COMMON_TOPIC_PARAMS = {"sensors": "sensors_topic", "applied": "applied_topic", "command": "command_topic",
                       "estimate": "estimate_topic"}
TOPIC_PARAMS = COMMON_TOPIC_PARAMS | {"command_array": "command_array_topic"}
PLANT = "plant_sim"
#: hardware mode: input stamps are the rig's own clock, not the config's run (s; any stamp below)
HARDWARE_MAX_STAMP_S = 4.0e9
#: hardware mode: how long the supervisor waits for the rig's first samples after arming (s)
RIG_TIMEOUT_S = 60.0


def data_qos(*, lockstep: bool, bag: bool, hardware: bool = False) -> dict[str, Any]:
    """QoS of the data topics (``sensors``, ``applied``, ``command``, ``estimate``, ``truth``)
    of a run, as the node parameters ``qos_reliability`` / ``qos_depth``.

    Measured across two hosts at 2 % packet loss (docs/networking.md, ``bench/multihost_qos.py``):
    reliable depth-100 topics leave 85-97 % of the samples at zero force in real time (a
    reliable reader holds every later sample until a lost one is repaired), best effort depth
    1 leaves 0.05-0.7 %. So:

    * lockstep: :data:`LOCKSTEP_QOS` (reliable, depth 100): the plant waits for the command
      answering each sample, every sample must arrive;
    * real time: :data:`REALTIME_QOS` (best effort, depth 1): the newest sample, never a
      repaired stale one; the plant's ZOH and command timeout cover a lost one;
    * real time with a ``bag``: reliable (:data:`LOCKSTEP_QOS`), because the recorder
      subscribes reliable, and a reliable reader does not match a best-effort writer (it
      would record nothing, and the plant, waiting for its readers, would never start).
      Until the recorder subscribes with the suite's ``qos_reliability``, a recorded
      real-time run keeps the reliable topics: it records every sample, at the price of the
      reliable behaviour under loss.

    * hardware mode without a bag: :data:`HARDWARE_QOS` (best effort, depth 100);
    * hardware mode, either way: the command writers reliable (:data:`HARDWARE_COMMAND_QOS`,
      parameter ``command_qos_reliability``; elsewhere it is empty: as ``qos_reliability``). A
      rig's command reader may be reliable (ros2_control's are), and a reliable writer matches
      it and a best-effort one; the readers stay best effort, to match a best-effort rig.

    ``write_params(qos=...)`` overrides the choice; ``extra`` overrides it per node.
    """
    base = LOCKSTEP_QOS if lockstep or bag else HARDWARE_QOS if hardware else REALTIME_QOS
    return dict(base) | (HARDWARE_COMMAND_QOS if hardware else {})


def suite_nodes(*, estimator: bool, hardware: bool) -> list[str]:
    """The managed nodes of a suite, in bring-up order: :data:`NODES`, without the estimator
    (direct output feedback) or, in hardware mode, without ``plant_sim`` (a rig, which is not
    ours, publishes ``sensors`` and takes ``command``)."""
    return [n for n in NODES if (estimator or n != "estimator") and not (hardware and n == PLANT)]


def hardware_supervisor_params(supervisor: Mapping[str, Any], dt_s: float, *, duration_s: float,
                               rig_timeout_s: float = RIG_TIMEOUT_S,
                               stuck_sensor_periods: float | None = None) -> dict[str, Any]:
    """``supervisor`` (:func:`supervisor_params`) for hardware mode: the run ends
    ``duration_s`` after it first ran (or on ``~/finish``) and the supervisor then exits; it
    waits ``rig_timeout_s`` for the rig after arming; a rig silent for the freshness limit, and
    a sensor channel constant to the bit for ``stuck_sensor_periods`` periods (default: as
    the freshness limit; 0 = off), are latched faults.

    Raises
    ------
    ConfigError
        ``--duration``, ``--rig-timeout`` not > 0, or ``--stuck-sensor-periods`` < 0.
    """
    for name, value in (("--duration", duration_s), ("--rig-timeout", rig_timeout_s)):
        if not (math.isfinite(value) and value > 0):
            raise ConfigError(name, f"expected a positive number of seconds, got {value}", source="argument")
    stale = float(supervisor["stale_after_periods"])
    if stuck_sensor_periods is None:
        stuck_sensor_periods = max(stale, STALE_WALL_S / dt_s)
    elif not (math.isfinite(stuck_sensor_periods) and stuck_sensor_periods >= 0):
        raise ConfigError("--stuck-sensor-periods", f"expected >= 0 (0 = off), got {stuck_sensor_periods}",
                          source="argument")
    return dict(supervisor) | {"run_duration_s": float(duration_s), "bringup_timeout_s": float(rig_timeout_s),
                               "rig_silent_periods": stale, "stuck_sensor_periods": float(stuck_sensor_periods),
                               "exit_when_done": True}


def run_steps(scenario, duration_s: float, *, hardware: bool = False) -> int:
    """Samples of a run of ``duration_s`` s (0 = the config's duration) of ``scenario``; in
    ``hardware`` mode a run may be longer than the config's (the rig has its own clock).

    Raises
    ------
    ConfigError
        ``--duration`` outside ``(0, the config's duration]`` (hardware: not > 0).
    """
    if not duration_s:
        return scenario.n_steps
    n = int(round(duration_s / scenario.dt_s)) if math.isfinite(duration_s) else 0
    if hardware and n < 1:
        raise ConfigError("--duration", f"expected at least one sample period ({scenario.dt_s:g} s), got "
                          f"{duration_s} s", source="argument")
    if hardware:
        return n
    if not 1 <= n <= scenario.n_steps:
        raise ConfigError("--duration", f"{duration_s} s is outside (0, {scenario.n_steps * scenario.dt_s:g}] "
                          "s (the config's duration)", source="argument")
    return n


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
                 namespace: str = "", qos: Mapping[str, Any] | None = None,
                 topics: Mapping[str, str] | None = None, estimator_reads_command: bool = False) -> Path:
    """Per-run params YAML in the ``/**/node_name: ros__parameters:`` form.

    Readiness: each output topic is volatile, so its writer waits for every reader that must
    hear it from sample 0 (``min_output_subscribers``), counted here: ``command`` is read by
    the plant (the rig), the recorder, the supervisor (it checks every command) and, with
    ``estimator_reads_command`` (``nodes.estimator.applied_is_previous_command`` false: the
    estimator pairs ``y_k`` with the command itself), the estimator. A reader left out of the
    count lets the run start before it has matched: the recorder then misses the first
    commands (measured: 28 of 400 on a loaded machine, when the supervisor's reader made up the
    count). ``estimate`` is read by the controller (in process when composed), the recorder and
    the supervisor when it watches the estimate (its ``watch_topics``).

    ``qos``: the data topics' ``qos_reliability`` / ``qos_depth`` of every node (None: the
    mode's, :func:`data_qos`); the supervisor gets them too (its zero commands in safe mode
    must match the plant's subscription).

    ``supervisor``: the supervisor's parameters (:func:`supervisor_params`; None = no
    supervisor) -- it manages ``nodes`` in that order (and the recorder with ``bag_dir``).
    ``extra``: node -> parameters merged over the generated ones (fault drills).
    ``namespace``: the suite's namespace (the recorder's topic list is resolved in it).
    ``topics``: topic key -> name (:func:`check_topics`; relative names resolve in the namespace):
    the common ones in every node's topic parameters, ``command_array`` the controller's mirror
    (off without it); the recorder records them under these names.
    """
    import yaml

    check_namespace(namespace)
    renamed = check_topics(topics or {})
    common = {"config_file": str(config), "design_file": str(design), "run_dir": str(run_dir),
              "lockstep": bool(lockstep)} | {COMMON_TOPIC_PARAMS[k]: v for k, v in renamed.items()
                                             if k in COMMON_TOPIC_PARAMS}
    common |= dict(qos) if qos is not None else data_qos(lockstep=lockstep, bag=bool(bag_dir),
                                                          hardware=PLANT not in nodes)
    # the command writers' reliability: the controller's and the supervisor's parameter only
    command_qos = {key: common.pop(key) for key in HARDWARE_COMMAND_QOS if key in common}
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
                                                     "command_array_topic": renamed.get("command_array", ""),
                                                     **command_qos,
                                                     "command_authority": "supervisor" if supervisor is not None
                                                     else "any"}},
        "estimator": {"ros__parameters": common | {"min_output_subscribers": readers,
                                                    # a delay-aware design reads the previous command
                                                    "command_authority": "supervisor" if supervisor is not None
                                                    else "any"}},
    }
    if PLANT not in nodes:   # hardware: a rig on its own clock; nobody publishes plant_done
        del params[PLANT]
        for node in ("controller", "estimator"):
            params[node]["ros__parameters"]["max_first_stamp_s"] = HARDWARE_MAX_STAMP_S
        params["controller"]["ros__parameters"]["final_zero_command"] = True
    if supervisor is not None:
        params[SUPERVISOR] = {"ros__parameters": common | command_qos | {"managed_nodes": list(nodes)} | supervisor
                              | ({"recorder_node": RECORDER} if bag_dir else {})
                              | ({} if PLANT in nodes else {"plant_node": ""})}
    for node, values in (extra or {}).items():
        params.setdefault(node, {"ros__parameters": dict(common)})["ros__parameters"].update(values)
    for node, count in _output_readers(params, nodes, bag=bool(bag_dir),
                                       estimator_reads_command=estimator_reads_command).items():
        if "min_output_subscribers" not in (extra or {}).get(node, {}):
            params[node]["ros__parameters"]["min_output_subscribers"] = count
    if bag_dir:
        recorder = {"bag_dir": str(Path(bag_dir).resolve()), "ready_topic": READY_TOPIC,
                    "config_file": str(config), "design_file": str(design),
                    "topics": [f"{name}:{msg_type}" for name, msg_type in
                               suite_topics(params, nodes, lockstep=lockstep,
                                            namespace=namespace).values()]}
        params[RECORDER] = {"ros__parameters": recorder | params.get(RECORDER, {}).get("ros__parameters", {})}
    # ``/**/node``: the parameters apply to the node in whatever namespace it runs (``__ns:=``)
    path.write_text(yaml.safe_dump({f"{ANY_NAMESPACE}{node}": values for node, values in params.items()},
                                   sort_keys=False))
    return path


def _output_readers(params: Mapping[str, dict], nodes: Sequence[str], *, bag: bool,
                    estimator_reads_command: bool) -> dict[str, int]:
    """``node -> readers of its output`` (see :func:`write_params`): ``command`` (controller) and
    ``estimate`` (estimator), from the supervisor's final parameters (extras merged)."""
    sup = params.get(SUPERVISOR, {}).get("ros__parameters")
    watched = set() if sup is None else set(watch_topics(str(sup.get("watch_topics", "")), list(nodes))) | {"command"}
    out = {"controller": 1 + int(bag) + int("command" in watched)
           + int(bool(estimator_reads_command) and "estimator" in nodes)}
    if "estimator" in nodes:
        out["estimator"] = 1 + int(bag) + int("estimate" in watched)
    return out


def parse_topic_remaps(entries: Sequence[str]) -> dict[str, str]:
    """``KEY:=NAME`` entries (``structctl run --topic``) as ``key -> name``, checked (:func:`check_topics`).

    Raises
    ------
    ConfigError
        Field ``--topic``: an entry not ``KEY:=NAME``, a key given twice, or what
        :func:`check_topics` refuses.
    """
    out: dict[str, str] = {}
    for entry in entries:
        key, sep, name = entry.partition(":=")
        if not sep or not key.strip() or not name.strip():
            raise ConfigError("--topic", f"expected KEY:=NAME (e.g. sensors:=/robot_joint_states), got {entry!r}",
                              source="argument")
        if key.strip() in out:
            raise ConfigError("--topic", f"expected each key once, got {key.strip()!r} twice", source="argument")
        out[key.strip()] = name.strip()
    return check_topics(out)


def check_topics(topics: Mapping[str, str]) -> dict[str, str]:
    """``topics`` (key -> topic name) if every key is one of :data:`TOPIC_PARAMS` and every name a
    valid ROS topic name (absolute ``/robot_joint_states`` or relative ``rig/sensors``), no two
    keys on one name (defaults included: ``command:=sensors`` would feed commands to the estimator).

    Raises
    ------
    ConfigError
        Field ``--topic``: an unknown key, an invalid name or a name taken by another key.
    """
    out = dict(topics)
    for key, name in out.items():
        if key not in TOPIC_PARAMS:
            raise ConfigError("--topic", f"expected a topic key of {sorted(TOPIC_PARAMS)}, got {key!r}",
                              source="argument")
        tokens = str(name).removeprefix("/").split("/")
        if not all(re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", t) for t in tokens):
            raise ConfigError("--topic", f"expected a topic name of letters, digits and '_' separated by '/' for "
                              f"{key}, got {name!r}", source="argument")
    names = {key: key for key in COMMON_TOPIC_PARAMS} | out
    for key, name in out.items():
        other = sorted(k for k, n in names.items() if k != key and n.strip("/") == str(name).strip("/"))
        if other:
            raise ConfigError("--topic", f"expected a name of its own for {key}, got {name!r}, the name of "
                              f"{other[0]}", source="argument")
    return out


def check_namespace(namespace: str) -> str:
    """``namespace`` if it is a valid ROS namespace ("" or "/" = the root; ``bldg1``, ``/lab/bldg1``).

    Raises
    ------
    ConfigError
        Field ``namespace``: a token that is not ``[A-Za-z_][A-Za-z0-9_]*``.
    """
    tokens = namespace.strip("/").split("/") if namespace.strip("/") else []
    bad = [t for t in tokens if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", t)]
    if bad:
        raise ConfigError("namespace", f"expected names of letters, digits and '_' separated by '/' (not starting "
                          f"with a digit), got {namespace!r}", source="argument")
    return namespace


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

    def common(key: str, default: str) -> str:
        """A common topic parameter, from the first node of the suite that has it (no plant_sim
        in hardware mode)."""
        found = [p[key] for n in (PLANT, "estimator", "controller", SUPERVISOR) if key in (p := params.get(n, {}).get(
            "ros__parameters", {}))]
        return str(found[0]) if found else default

    out: dict[str, tuple[str, str]] = {
        "diagnostics": (resolve_in(namespace, "diagnostics"), "diagnostic_msgs/msg/DiagnosticArray")}
    if PLANT in nodes:   # hardware mode: no plant_done, no truth
        out["plant_done"] = (resolve_in(namespace, param(PLANT, "done_topic", "plant_done")), "std_msgs/msg/Bool")
    if lockstep:
        out["clock"] = ("/clock", "rosgraph_msgs/msg/Clock")
    if PLANT in nodes and params.get(PLANT, {}).get("ros__parameters", {}).get("publish_truth", True):
        out["truth"] = (resolve_in(namespace, param("plant_sim", "truth_topic", "truth")), JOINT_STATE)
    if PLANT in nodes:   # w_k as applied (a rig would publish its measured excitation so: docs/bags.md)
        out["disturbance"] = (resolve_in(namespace, param(PLANT, "disturbance_topic", "disturbance")), JOINT_STATE)
    array_topic = param("controller", "command_array_topic", "")
    if array_topic:
        out["command_array"] = (resolve_in(namespace, array_topic), "std_msgs/msg/Float64MultiArray")
    if "estimator" in nodes:
        out["estimate"] = (resolve_in(namespace, param("estimator", "estimate_topic", "estimate")), JOINT_STATE)
    out["command"] = (resolve_in(namespace, param("controller", "command_topic", "command")), JOINT_STATE)
    out["applied"] = (resolve_in(namespace, common("applied_topic", "applied")), JOINT_STATE)
    out["sensors"] = (resolve_in(namespace, common("sensors_topic", "sensors")), JOINT_STATE)
    return out


def recorded_topics(params_file: Path) -> dict[str, str]:
    """``key -> resolved name`` of the topics the recorder of ``params_file`` records."""
    import yaml

    params = yaml.safe_load(Path(params_file).read_text())
    entries = params[f"{ANY_NAMESPACE}{RECORDER}"]["ros__parameters"]["topics"]
    names = [e.partition(":")[0] for e in entries]
    # a renamed topic (``--topic``) is known by its key: the node parameter naming it; the
    # longest name first (``rig/sensors`` before ``sensors``)
    named = {str(values["ros__parameters"][param]): key for values in params.values()
             for key, param in TOPIC_PARAMS.items() if values["ros__parameters"].get(param)}
    ordered = sorted(named.items(), key=lambda item: -len(item[0]))

    def key_of(name: str) -> str:
        hits = [key for value, key in ordered if name == value or
                (not value.startswith("/") and name.endswith("/" + value))]
        return hits[0] if hits else name.rsplit("/", 1)[1]
    return {key_of(name): name for name in names}


def process_order(nodes: list[str], *, bag: bool, supervised: bool, composed: bool) -> list[str]:
    """Processes to start, in order: recorder, nodes (estimator+controller as one
    ``composed`` process with ``composed``), supervisor."""
    procs = list(nodes)
    if composed:
        first = min(procs.index(n) for n in COMPOSED_NODES)
        procs = [n for n in procs if n not in COMPOSED_NODES]
        procs.insert(first, COMPOSED)
    return ([RECORDER] if bag else []) + procs + ([SUPERVISOR] if supervised else [])


def autostarts(process: str, *, supervised: bool) -> bool:
    """Whether ``process`` configures and activates itself (``--autostart``): the supervisor
    always; without a supervisor every node but the recorder (it records from its start
    and has no such switch)."""
    return process == SUPERVISOR or (not supervised and process != RECORDER)


def realtime_params(nodes: list[str], priority: int) -> dict[str, dict]:
    """``realtime_priority`` for the data-path nodes (``extra`` of :func:`write_params`)."""
    if not 0 <= int(priority) <= 99:
        raise ConfigError("--realtime-priority", f"expected 0..99, got {priority}", source="argument")
    if not priority:
        return {}
    return {node: {"realtime_priority": int(priority)} for node in nodes if node in NODES}
