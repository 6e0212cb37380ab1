"""The summary of a live run: what the nodes did, against the uncontrolled structure.

:func:`summarize` reads what a run left in its run dir (the plant's ``trace.npz``, each
node's ``<node>.json``) and returns a :class:`RunSummary`; :meth:`RunSummary.as_dict` is
the JSON of ``structctl run --json`` and :func:`format_summary` its text. A run is healthy
when every sample ran, no safe-mode counter moved and (supervised) there was no fault and
the supervisor ended ``disarmed`` for ``plant done``. :func:`published_counts` says how
many messages the nodes published per recorded topic; :func:`write_plot` draws the response.

With a bag, the summary counts what is on disk, read back from the bag
(:func:`on_disk_counts`), not what the recorder believed it wrote: every published message
missing from the bag is a problem, and a failed recorder (a write the disk refused) is
reported with its error and the messages lost after it.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from structctl_ros.bag.errors import BagError
from structctl_ros.bag.reader import BagReader
from structctl_ros.bag.recover import readable_counts
from structctl_ros.core.evaluation.scenario_criteria import trace_criteria
from structctl_ros.nodes.recorder_config import FAILURE_KEYS
from structctl_ros.suite.composition import RECORDER, SUPERVISOR
from structctl_ros.suite.processes import load_trace, node_stats

#: plant statistics of the ``timing`` part (seconds)
TIMING_KEYS = ("latency_s_p50", "latency_s_p99", "latency_s_max", "period_s_mean", "period_s_std",
               "period_s_max")
#: plant statistics of the ``safety`` part (counts)
SAFETY_KEYS = ("command_timeouts", "lockstep_timeouts", "late_commands", "clipped_commands",
               "foreign_commands", "authority_zero_samples")


@dataclass(frozen=True)
class RunSummary:
    """What a live run did (:func:`summarize`).

    Attributes
    ----------
    scenario, law, lockstep, n_steps, dt_s, run_dir, ros_domain_id, nodes : the run
    timing : plant latency / period statistics (s, None = not measured), ``deadline_misses``,
        ``<node>_compute_s_p99`` of controller and estimator
    safety : plant safe-mode and drop counters, ``<node>_update_failures``
    dropped, dropped_by_reason : node -> messages dropped (total / per reason)
    problems : why the run is not healthy (empty: healthy)
    aborted : what aborted the run: a signal name, ``"supervisor exited (signal 9 SIGKILL)"``,
        ... (None: not aborted)
    samples_run : samples in the plant's trace (None: no trace)
    response : per DOF peak / rms displacement (m), controlled and uncontrolled, their
        ratios and the top DOF's reductions (%) (None: no trace)
    effort : per actuator peak / rms force (N) (None: no trace)
    criteria : the benchmark criteria of the run against the uncontrolled structure under the same
        disturbance (``RunCriteria.as_dict()``: ``available``, ``reason``, ``values`` J1..J16, ...;
        :mod:`~structctl_ros.core.evaluation.scenario_criteria`) (None: no trace)
    bag : messages per topic ``published`` (by the nodes), ``recorded`` (the recorder's last
        report) and ``on_disk`` (read back from the bag), and the recorder's ``write_error`` and
        ``lost_after_write_error`` if a write failed (None: no bag)
    supervisor : state, reason, faults, detection delay of the supervisor (None: unsupervised)
    plot : the response plot written (None: none)
    processes : process -> its ``pid`` and ``exit_code`` (an exit code None: still running when stopped)
    """

    scenario: str
    law: str
    lockstep: bool
    n_steps: int
    dt_s: float
    run_dir: str
    ros_domain_id: int
    nodes: tuple[str, ...]
    timing: Mapping[str, Any]
    safety: Mapping[str, Any]
    dropped: Mapping[str, Any]
    dropped_by_reason: Mapping[str, Mapping[str, Any]]
    problems: tuple[str, ...] = ()
    aborted: str | None = None
    samples_run: int | None = None
    response: Mapping[str, Any] | None = None
    effort: Mapping[str, Any] | None = None
    criteria: Mapping[str, Any] | None = None
    bag: Mapping[str, Any] | None = None
    supervisor: Mapping[str, Any] | None = None
    plot: str | None = None
    processes: Mapping[str, Mapping[str, Any]] | None = None

    @property
    def healthy(self) -> bool:
        return not self.problems

    @property
    def has_trace(self) -> bool:
        """The plant left a trace (complete, or the samples an aborted run ran)."""
        return self.samples_run is not None

    def with_plot(self, path: str | Path) -> "RunSummary":
        return replace(self, plot=str(path))

    def as_dict(self) -> dict[str, Any]:
        """The JSON of ``structctl run --json`` (absent parts left out)."""
        out: dict[str, Any] = {"scenario": self.scenario, "law": self.law, "lockstep": self.lockstep,
                               "n_steps": self.n_steps, "dt_s": self.dt_s, "run_dir": self.run_dir,
                               "ros_domain_id": self.ros_domain_id, "nodes": list(self.nodes)}
        if self.aborted is not None:
            out["aborted"] = self.aborted
        if self.has_trace:
            out |= {"samples_run": self.samples_run, "response": dict(self.response or {}),
                    "effort": dict(self.effort or {}), "criteria": dict(self.criteria or {})}
        out |= {"timing": dict(self.timing), "safety": dict(self.safety), "dropped": dict(self.dropped),
                "dropped_by_reason": {n: dict(d) for n, d in self.dropped_by_reason.items()}}
        if self.bag is not None:
            out["bag"] = dict(self.bag)
        if self.supervisor is not None:
            out["supervisor"] = dict(self.supervisor)
        out |= {"problems": list(self.problems), "healthy": self.healthy}
        if self.plot is not None:
            out["plot"] = self.plot
        if self.processes is not None:
            out["processes"] = {n: dict(p) for n, p in self.processes.items()}
        return out


def finite_or_none(value) -> float | None:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def summarize(scenario, design, law: str, run_dir: Path, nodes: list[str], n_steps: int, outcome: dict,
              exit_codes: dict, *, lockstep: bool, domain_id: str, supervised: bool = False) -> RunSummary:
    """The summary of the run in ``run_dir``.

    ``outcome``: ``done`` (the plant finished), ``reason`` (why not), ``aborted`` (what
    aborted it), ``bag_expected`` / ``bag_counts`` (published / recorded messages per topic),
    ``bag_dir`` (the bag, read back for the counts on disk), ``pids`` (process -> pid).
    ``exit_codes``: process -> exit code (None: still running when stopped).
    """
    from structctl_ros.core.sim.closed_loop import physical_displacement, simulate_closed_loop

    run_dir = Path(run_dir)
    problems: list[str] = []
    if not outcome["done"]:
        problems.append(outcome["reason"])
    stats = {n: node_stats(run_dir, n) for n in nodes}
    for node, code in exit_codes.items():
        if code not in (0, None) and node in nodes:
            problems.append(f"node {node} exit code {code}")
    for node, data in stats.items():
        if data is None:
            problems.append(f"node {node} wrote no final stats")
        elif data.get("failure"):
            problems.append(f"node {node}: {data['failure']}")
    plant = (stats.get("plant_sim") or {}).get("stats", {})
    parts: dict[str, Any] = {}
    if outcome["done"] or (outcome.get("aborted") and (run_dir / "trace.npz").exists()):
        trace = load_trace(run_dir)   # aborted: the samples that ran
        parts["samples_run"] = int(trace["u"].shape[0])
        unc = simulate_closed_loop(scenario, None, n_steps=max(1, int(trace["u"].shape[0])))
        disp = physical_displacement(scenario, trace["x"][:-1])
        peak, rms = np.max(np.abs(disp), axis=0), np.sqrt(np.mean(disp ** 2, axis=0))
        names = list(scenario.structure.dof_names)
        top = len(names) - 1
        with np.errstate(divide="ignore", invalid="ignore"):
            peak_ratio = np.where(unc.peak_abs > 0, peak / unc.peak_abs, np.nan)
            rms_ratio = np.where(unc.rms > 0, rms / unc.rms, np.nan)
        parts["response"] = {
            "dof_names": names,
            "peak_m": peak.tolist(), "peak_uncontrolled_m": unc.peak_abs.tolist(),
            "rms_m": rms.tolist(), "rms_uncontrolled_m": unc.rms.tolist(),
            "peak_ratio": peak_ratio.tolist(), "rms_ratio": rms_ratio.tolist(),
            "top_dof": names[top],
            "top_peak_reduction_pct": finite_or_none(100 * (1 - peak_ratio[top])),
            "top_rms_reduction_pct": finite_or_none(100 * (1 - rms_ratio[top])),
        }
        u = trace["u"]
        parts["effort"] = {"actuators": [str(a.name) for a in scenario.actuators],
                           "peak_n": np.max(np.abs(u), axis=0).tolist(),
                           "rms_n": np.sqrt(np.mean(u ** 2, axis=0)).tolist()}
        parts["criteria"] = trace_criteria(scenario, trace).as_dict()
    timing: dict[str, Any] = {k: finite_or_none(plant.get(k)) for k in TIMING_KEYS}
    timing["deadline_misses"] = plant.get("deadline_misses")
    timing["slips"], timing["slipped_s"] = plant.get("slips"), finite_or_none(plant.get("slipped_s"))
    for node in ("controller", "estimator"):
        s = (stats.get(node) or {}).get("stats", {})
        if s:
            timing[f"{node}_compute_s_p99"] = finite_or_none(s.get("compute_s_p99"))
    safety = {k: plant.get(k) for k in SAFETY_KEYS}
    for node in ("controller", "estimator"):
        s = (stats.get(node) or {}).get("stats", {})
        safety[f"{node}_update_failures"] = s.get("update_failures")
    dropped = {n: (d or {}).get("stats", {}).get("dropped_total") for n, d in stats.items()}
    dropped_by_reason = {n: {k[len("dropped_"):]: v for k, v in (d or {}).get("stats", {}).items()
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
        parts["bag"] = bag_summary(outcome, node_stats(run_dir, RECORDER), exit_codes.get(RECORDER), problems)
    if "pids" in outcome:
        parts["processes"] = {n: {"pid": pid, "exit_code": exit_codes.get(n)} for n, pid in outcome["pids"].items()}
    if supervised:
        parts["supervisor"] = supervisor_summary(node_stats(run_dir, SUPERVISOR), problems)
    return RunSummary(scenario=scenario.name, law=law, lockstep=lockstep, n_steps=n_steps, dt_s=scenario.dt_s,
                      run_dir=str(run_dir), ros_domain_id=int(domain_id), nodes=tuple(nodes), timing=timing,
                      safety=safety, dropped=dropped, dropped_by_reason=dropped_by_reason,
                      problems=tuple(problems), aborted=outcome.get("aborted"), **parts)


def on_disk_counts(bag_dir: str | Path) -> tuple[dict[str, int], str | None]:
    """Messages per topic in the bag as read back, and why the bag is not complete (None:
    it is). A bag without footer (its writer was killed, or could not write it) is counted
    from its readable records."""
    try:
        return {t.name: t.message_count for t in BagReader(bag_dir).topics().values()}, None
    except BagError as exc:
        incomplete = str(exc)
    try:
        return readable_counts(bag_dir), incomplete
    except BagError as exc:
        return {}, str(exc)


def bag_summary(outcome: Mapping[str, Any], recorder: Mapping[str, Any] | None, exit_code: int | None,
                problems: list[str]) -> dict[str, Any]:
    """The ``bag`` part of the summary; appends problems: messages published but not on disk,
    a failed recorder (with the messages lost after its write error), an incomplete bag, a
    recorder that exited with an error."""
    published, recorded = outcome["bag_expected"], outcome.get("bag_counts") or {}
    out: dict[str, Any] = {"published": published, "recorded": recorded}
    if "bag_dir" in outcome:
        on_disk, incomplete = on_disk_counts(outcome["bag_dir"])
        out["on_disk"] = on_disk
        if incomplete:
            problems.append(f"bag not complete: {incomplete}")
    else:   # not read back: the recorder's word
        on_disk = recorded
    missing = {t: n - on_disk.get(t, 0) for t, n in published.items() if on_disk.get(t, 0) < n}
    stats = (recorder or {}).get("stats", {})
    error = stats.get(FAILURE_KEYS[0])
    if error:
        out |= {k: stats.get(k) for k in FAILURE_KEYS}
        lost = sum(missing.values())
        problems.append(f"recorder failed: {error}: lost {lost} messages after write error "
                        f"({sum(on_disk.get(t, 0) for t in published)} of {sum(published.values())} "
                        f"published messages on disk; missing per topic {missing})")
    elif missing:
        problems.append(f"recorder missed messages (topic: count) {missing}")
    if not error and exit_code not in (0, None):
        problems.append(f"node recorder exit code {exit_code}")
    return out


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
           "detection_delay_s_max": finite_or_none(st.get("detection_delay_s_max")),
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


def published_counts(run_dir: Path, topics: dict[str, str]) -> dict[str, int]:
    """Messages the nodes published per recorded topic (resolved name -> count), from the
    plant's trace (one ``clock``/``applied``/``sensors``/``truth`` per sample) and the
    ``<node>.json`` counters (a command or estimate per update, failed ones included).
    Topics without a publish count (``diagnostics``, ``plant_done``) are left out."""
    out: dict[str, int] = {}
    trace = Path(run_dir) / "trace.npz"
    if trace.exists():
        with np.load(trace) as data:
            samples = int(data["n_done"])
        for key in ("clock", "applied", "sensors", "truth", "disturbance"):
            if key in topics:
                out[topics[key]] = samples
    for node, keys, counters in (("controller", ("command", "command_array"), ("commands", "update_failures")),
                                 ("estimator", ("estimate",), ("updates", "update_failures"))):
        stats = (node_stats(run_dir, node) or {}).get("stats", {})
        if all(c in stats for c in counters):
            for key in keys:
                if key in topics:
                    out[topics[key]] = sum(int(stats[c]) for c in counters)
    return out


def format_summary(s: RunSummary) -> str:
    """Human-readable summary."""
    lines = [f"structctl run: {s.scenario}  law={s.law}  {'lockstep' if s.lockstep else 'real time'}"
             f"  {s.n_steps} samples at {1 / s.dt_s:g} Hz  (run dir {s.run_dir})"]
    r = s.response
    if r:
        lines.append("  DOF            peak [m] (uncontrolled)      rms [m] (uncontrolled)")
        for i, name in enumerate(r["dof_names"]):
            mark = " <- top" if name == r["top_dof"] else ""
            lines.append(f"  {name:<12} {r['peak_m'][i]:11.4e} ({r['peak_uncontrolled_m'][i]:10.4e})"
                         f"   {r['rms_m'][i]:11.4e} ({r['rms_uncontrolled_m'][i]:10.4e}){mark}")
        lines.append(f"  top DOF {r['top_dof']}: peak reduction {_pct(r['top_peak_reduction_pct'])}, "
                     f"rms reduction {_pct(r['top_rms_reduction_pct'])}")
        e = s.effort or {}
        for i, name in enumerate(e["actuators"]):
            lines.append(f"  force {name}: peak {e['peak_n'][i]:.4g} N, rms {e['rms_n'][i]:.4g} N")
    lines += criteria_lines(s.criteria)
    t = s.timing

    def ms(v):
        return "n/a" if v is None else f"{1e3 * v:.3f} ms"

    lines.append(f"  latency p50 {ms(t['latency_s_p50'])}, p99 {ms(t['latency_s_p99'])}, "
                 f"max {ms(t['latency_s_max'])}; period mean {ms(t['period_s_mean'])}, "
                 f"std {ms(t['period_s_std'])}, max {ms(t['period_s_max'])}; "
                 f"deadline misses {t['deadline_misses']}"
                 + (f"; simulator slipped {t['slips']}x, {ms(t['slipped_s'])} (the host stalled it)"
                    if t.get("slips") else ""))
    lines.append(f"  safety {dict(s.safety)}")
    lines.append(f"  dropped {dict(s.dropped)}")
    sup = s.supervisor
    if sup:
        delay = sup.get("detection_delay_s_max")
        lines.append(f"  supervisor: {sup.get('state')} ({sup.get('reason')}), faults {sup.get('faults_total')}"
                     + (f", max detection delay {1e3 * delay:.1f} ms" if delay is not None else ""))
        for f in sup.get("faults", []):
            lines.append(f"    fault {f.get('kind')}({f.get('source')}): {f.get('detail')}")
    if s.bag and "on_disk" in s.bag:
        published, on_disk = s.bag["published"], s.bag["on_disk"]
        lines.append(f"  bag: {sum(on_disk.get(t, 0) for t in published)} of {sum(published.values())} "
                     f"published messages on disk ({sum(on_disk.values())} messages in all)")
    if s.plot:
        lines.append(f"  response plot (uncontrolled vs controlled, force): {Path(s.plot).resolve()}")
    lines.append("  HEALTHY" if s.healthy else "  UNHEALTHY: " + "; ".join(s.problems))
    return "\n".join(lines)


def criteria_lines(criteria: Mapping[str, Any] | None, *, indent: str = "  ") -> list[str]:
    """Text lines of a run's criteria (``RunCriteria.as_dict()``; None: no lines)."""
    if criteria is None:
        return []
    if not criteria.get("available"):
        return [f"{indent}criteria: none ({criteria.get('reason')})"]
    out = [f"{indent}criteria (vs the uncontrolled structure, same disturbance; response criteria 1 = uncontrolled):"]
    items = [f"{name} {value:.4g}" for name, value in criteria["values"].items()]
    out += [indent + "  " + ", ".join(items[i:i + 3]) for i in range(0, len(items), 3)]
    return out


def criteria_table(columns: Mapping[str, Mapping[str, Any] | None]) -> list[str]:
    """Text table of several runs' criteria (label -> ``RunCriteria.as_dict()``, None: the run has
    none), one row per criterion, e.g. the recorded run against its closed-loop re-run."""
    values = {label: (c or {}).get("values") or {} for label, c in columns.items()}
    names = list(dict.fromkeys(n for v in values.values() for n in v))
    lines = [f"{'criterion':<28}" + "".join(f"{label:>14}" for label in columns)]
    lines += [f"{name:<28}" + "".join(f"{v[name]:>14.4g}" if name in v else f"{'n/a':>14}" for v in values.values())
              for name in names]
    lines += [f"criteria of {label}: none ({'not in the bag' if c is None else c.get('reason')})"
              for label, c in columns.items() if c is None or not c.get("available")]
    return lines


def _pct(value) -> str:
    return "n/a" if value is None else f"{value:.1f}%"


def write_plot(path: str | Path, scenario, run_dir: Path, n_steps: int) -> None:
    """Top-DOF displacement (uncontrolled vs live) and actuator forces (:func:`plots.plot_response`)."""
    from structctl_ros.core.plots import plot_response
    from structctl_ros.core.sim.closed_loop import physical_displacement, simulate_closed_loop

    trace = load_trace(run_dir)
    unc = simulate_closed_loop(scenario, None, n_steps=n_steps)
    disp = physical_displacement(scenario, trace["x"][:-1])
    plot_response(trace["t"], unc.displacement[:, -1], disp[:, -1], trace["u"], path,
                  dof_name=scenario.structure.dof_names[-1],
                  force_names=[a.name for a in scenario.actuators])
