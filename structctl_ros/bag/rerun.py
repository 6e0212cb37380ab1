"""What another design would have commanded on a recorded run (``structctl bag rerun``).

The recorded ``sensors`` stream (``y_k``, JointState position) and the recorded
``applied`` forces (``u_{k-1}``, JointState effort, paired by stamp exactly as the
live estimator pairs them) are fed, sample by sample in stamp order, through the
:class:`~structctl_ros.core.sim.controller_runtime.ControllerRuntime` of a NEW design (the
per-sample step the live nodes and the offline closed loop run)::

    u_k = runtime.step(t_k, y_k, u_{k-1})     # xhat_k, then saturation(law(xhat_k or y_k))

and ``u_k`` is compared with the recorded ``command`` of the same stamp.

OPEN LOOP: the plant is not re-simulated. The new commands are computed on the
recorded measurements, which the recorded (old) commands produced; they show what the
new design would have answered to that data, not how the structure would have moved.

No ROS runtime is used (messages are decoded from the bag with ``mcap_ros2``).
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from structctl_ros.bag.reader import BagReader
from structctl_ros.bag.errors import BagError
from structctl_ros.core.errors import ConfigError

__all__ = ["RerunTopics", "ActuatorComparison", "RerunResult", "rerun", "resolve_topic",
           "write_csv", "write_plot", "format_table", "OPEN_LOOP_NOTE"]

NS_PER_S = 1_000_000_000
JOINT_STATE = "sensor_msgs/msg/JointState"
OPEN_LOOP_NOTE = ("open loop: the new design's commands are computed on the recorded data; "
                  "the plant is not re-simulated")


@dataclass(frozen=True)
class RerunTopics:
    """Topic names (or suffixes) of the recorded streams.

    A name starting with ``/`` must match exactly; otherwise it matches a bag topic
    equal to it or ending in ``/<name>`` (any namespace). ``applied = ""`` uses the
    previous recorded command as ``u_{k-1}`` (like the live estimator without
    ``applied_topic``).
    """

    sensors: str = "sensors"
    applied: str = "applied"
    command: str = "command"


@dataclass(frozen=True)
class ActuatorComparison:
    """New vs recorded command of one actuator over the matched samples."""

    name: str
    rms_recorded: float
    rms_new: float
    max_abs_diff: float
    rms_diff: float
    correlation: float  # nan when either signal is constant

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "rms_recorded": self.rms_recorded, "rms_new": self.rms_new,
                "max_abs_diff": self.max_abs_diff, "rms_diff": self.rms_diff,
                "correlation": _json_float(self.correlation)}


@dataclass(frozen=True, eq=False)
class RerunResult:
    """Outcome of :func:`rerun`.

    Attributes
    ----------
    stamps_ns : (N,) int64, stamps of the samples the new design answered
    t_s : (N,) ``stamps_ns / 1e9`` (the time passed to the runtime)
    u_new : (N, m) commands of the new design
    u_recorded : (N, m) recorded commands of the same stamps (nan where none was recorded)
    matched : (N,) bool, a recorded command exists for the stamp
    actuator_names : tuple of str
    law : str, law of the new design that was run
    actuators : per-actuator comparison over the matched samples
    unmatched : counts: ``sensors_without_applied`` (skipped: no ``u_{k-1}``),
        ``applied_without_sensors``, ``new_without_recorded`` (answered, no recorded
        command), ``recorded_without_new`` (recorded command of a stamp not answered),
        ``duplicate_sensor_stamps`` (ignored, as the live decoder drops stale stamps)
    topics : bag topic names used (``applied`` "" when the previous command was used)
    note : :data:`OPEN_LOOP_NOTE`
    """

    stamps_ns: np.ndarray
    t_s: np.ndarray
    u_new: np.ndarray
    u_recorded: np.ndarray
    matched: np.ndarray
    actuator_names: tuple[str, ...]
    law: str
    actuators: tuple[ActuatorComparison, ...]
    unmatched: Mapping[str, int]
    topics: Mapping[str, str]
    physical_saturation: bool = False
    note: str = OPEN_LOOP_NOTE

    @property
    def max_abs_diff(self) -> float:
        """Largest ``|u_new - u_recorded|`` over matched samples and actuators (nan if none)."""
        return max((a.max_abs_diff for a in self.actuators), default=math.nan)

    def to_dict(self) -> dict[str, Any]:
        return {
            "note": self.note,
            "law": self.law,
            "samples": int(self.stamps_ns.size),
            "matched": int(np.count_nonzero(self.matched)),
            "max_abs_diff": _json_float(self.max_abs_diff),
            "physical_saturation": self.physical_saturation,
            "topics": dict(self.topics),
            "unmatched": dict(self.unmatched),
            "actuators": [a.to_dict() for a in self.actuators],
        }


def _json_float(x: float) -> float | None:
    return None if not math.isfinite(x) else float(x)


# --------------------------------------------------------------------------------------
# reading the bag
# --------------------------------------------------------------------------------------
def resolve_topic(available: Mapping[str, Any], role: str, name: str) -> str:
    """The bag topic for ``name`` (exact if it starts with ``/``, else by suffix)."""
    if name in available:
        return name
    hits = [] if name.startswith("/") else sorted(
        t for t in available if t == f"/{name}" or t.endswith(f"/{name}"))
    if len(hits) == 1:
        return hits[0]
    have = ", ".join(sorted(available)) or "(none)"
    if not hits:
        raise BagError(f"rerun {role} topic '{name}': expected in the bag, found only {have}")
    raise BagError(f"rerun {role} topic '{name}': expected one match, got {', '.join(hits)} "
                   f"(pass --{role}-topic with the full name)")


def _channel_order(topic: str, field_name: str, msg_names: Sequence[str],
                   names: Sequence[str]) -> np.ndarray | None:
    """Index array mapping message values onto ``names`` (None: positional, identity)."""
    msg_names = tuple(str(x) for x in msg_names)
    if not msg_names or not names or msg_names == tuple(names):
        return None
    if sorted(msg_names) != sorted(names):
        raise BagError(f"rerun topic '{topic}' {field_name} names: expected {list(names)}, "
                       f"got {list(msg_names)}")
    index = {nm: i for i, nm in enumerate(msg_names)}
    return np.array([index[nm] for nm in names], dtype=np.intp)


def _read_stream(reader: BagReader, topic: str, msg_type: str, field_name: str,
                 names: Sequence[str], n: int) -> tuple[dict[int, np.ndarray], int]:
    """``(stamp_ns -> values (n,), duplicates)`` of one JointState topic.

    The first message of a stamp wins; later ones are counted as duplicates.
    """
    if msg_type != JOINT_STATE:
        raise BagError(f"rerun topic '{topic}': expected type {JOINT_STATE}, got {msg_type}")
    out: dict[int, np.ndarray] = {}
    duplicates = 0
    for _raw, msg in reader.decoded(topics=[topic]):
        values = np.asarray(getattr(msg, field_name), dtype=np.float64).reshape(-1)
        if values.size != n:
            raise BagError(f"rerun topic '{topic}' {field_name}: expected {n} values, "
                           f"got {values.size}")
        perm = _channel_order(topic, field_name, msg.name, names)
        stamp = int(msg.header.stamp.sec) * NS_PER_S + int(msg.header.stamp.nanosec)
        if stamp in out:
            duplicates += 1
            continue
        out[stamp] = values if perm is None else values[perm]
    return out, duplicates


def _check_rate(stamps: np.ndarray, dt_s: float) -> None:
    if stamps.size < 2:
        return
    spacing = float(np.median(np.diff(stamps))) / NS_PER_S
    if abs(spacing - dt_s) > 1e-6 * dt_s:
        raise ConfigError("design dt_s", f"expected the bag's sample spacing {spacing:g} s, "
                          f"got {dt_s:g} s", source="rerun")


# --------------------------------------------------------------------------------------
# the rerun
# --------------------------------------------------------------------------------------
def _compare(names: Sequence[str], u_new: np.ndarray, u_rec: np.ndarray,
             matched: np.ndarray) -> tuple[ActuatorComparison, ...]:
    out = []
    a_all, b_all = u_rec[matched], u_new[matched]
    for j, name in enumerate(names):
        a, b = a_all[:, j], b_all[:, j]
        if a.size == 0:
            out.append(ActuatorComparison(name, *(math.nan,) * 5))
            continue
        d = b - a
        corr = math.nan
        if np.std(a) > 0 and np.std(b) > 0:
            corr = float(np.corrcoef(a, b)[0, 1])
        out.append(ActuatorComparison(
            name=name, rms_recorded=float(np.sqrt(np.mean(a ** 2))),
            rms_new=float(np.sqrt(np.mean(b ** 2))), max_abs_diff=float(np.max(np.abs(d))),
            rms_diff=float(np.sqrt(np.mean(d ** 2))), correlation=corr))
    return tuple(out)


def rerun(bag_dir, design, *, law: str | None = None,
          topics: RerunTopics | Mapping[str, str] = RerunTopics(),
          saturation_n: np.ndarray | None = None) -> RerunResult:
    """Feed a recorded run through ``design``; compare with the recorded commands.

    Parameters
    ----------
    bag_dir : str or Path
        Bag directory (or ``.mcap`` file) with ``sensors``, ``applied`` and ``command``.
    design : control Design (``control.artifact.load_design``)
    law : str, optional
        Law of ``design`` (its default when None).
    topics : RerunTopics or mapping role -> name
    saturation_n : (m,) optional
        Physical actuator limits applied on top of the law (``scenario.saturation_n``,
        as the live controller does). The design's own ``input_limits`` always apply.

    Returns
    -------
    RerunResult
        Open loop: the plant is not re-simulated (see :data:`OPEN_LOOP_NOTE`).

    Raises
    ------
    BagError
        Missing/ambiguous topic, wrong type, channel names or sizes.
    ConfigError
        The design's sample time differs from the bag's sample spacing.
    """
    from structctl_ros.core.sim.controller_runtime import ControllerRuntime

    if not isinstance(topics, RerunTopics):
        topics = RerunTopics(**dict(topics))
    runtime = ControllerRuntime.from_design(design, law=law, saturation_n=saturation_n)
    control_law, estimator = runtime.law, runtime.estimator
    needs_estimate = control_law.signal == "state"
    if needs_estimate and estimator is None:
        raise ConfigError("law", f"law {control_law.name!r} needs the state estimate, but the "
                          "design has no estimator (estimator_kind 'none')", source="rerun")
    m = runtime.n_inputs
    p = estimator.n_outputs if needs_estimate else control_law.n_signal
    names_u = tuple(design.input_names) or tuple(f"u{i + 1}" for i in range(m))
    names_y = tuple(design.output_names)

    reader = BagReader(bag_dir)
    available = reader.topics()
    t_sensors = resolve_topic(available, "sensors", topics.sensors)
    t_command = resolve_topic(available, "command", topics.command)
    use_applied = bool(topics.applied) and needs_estimate
    t_applied = resolve_topic(available, "applied", topics.applied) if use_applied else ""

    def stream(topic: str, field_name: str, names, n):
        return _read_stream(reader, topic, available[topic].msg_type, field_name, names, n)

    y_by, dup_y = stream(t_sensors, "position", names_y, p)
    cmd_by, _ = stream(t_command, "effort", names_u, m)
    u_by = stream(t_applied, "effort", names_u, m)[0] if use_applied else {}

    stamps_y = np.array(sorted(y_by), dtype=np.int64)
    _check_rate(stamps_y, float(design.dt_s))
    runtime.reset()
    answered: list[int] = []
    rows: list[np.ndarray] = []
    skipped = 0
    last_cmd = np.zeros(m)
    for stamp in stamps_y:
        t = int(stamp) / NS_PER_S
        y = y_by[int(stamp)]
        u_prev = u_by.get(int(stamp)) if use_applied else last_cmd
        if u_prev is None:
            skipped += 1
            continue
        u = runtime.step(t, y, u_prev).copy()
        answered.append(int(stamp))
        rows.append(u)
        if int(stamp) in cmd_by:
            last_cmd = cmd_by[int(stamp)]

    stamps = np.array(answered, dtype=np.int64)
    u_new = np.array(rows, dtype=np.float64).reshape(len(rows), m)
    u_rec = np.full_like(u_new, np.nan)
    matched = np.zeros(stamps.size, dtype=bool)
    for i, s in enumerate(answered):
        rec = cmd_by.get(s)
        if rec is not None:
            u_rec[i], matched[i] = rec, True
    answered_set = set(answered)
    unmatched = {
        "sensors_without_applied": skipped,
        "applied_without_sensors": sum(1 for s in u_by if s not in y_by),
        "new_without_recorded": int(stamps.size - np.count_nonzero(matched)),
        "recorded_without_new": sum(1 for s in cmd_by if s not in answered_set),
        "duplicate_sensor_stamps": int(dup_y),
    }
    for arr in (stamps, u_new, u_rec, matched):
        arr.setflags(write=False)
    t_s = stamps / NS_PER_S
    t_s.setflags(write=False)
    return RerunResult(
        stamps_ns=stamps, t_s=t_s, u_new=u_new, u_recorded=u_rec, matched=matched,
        actuator_names=names_u, law=control_law.name,
        actuators=_compare(names_u, u_new, u_rec, matched), unmatched=unmatched,
        topics={"sensors": t_sensors, "applied": t_applied, "command": t_command},
        physical_saturation=runtime.saturation is not None)


# --------------------------------------------------------------------------------------
# outputs
# --------------------------------------------------------------------------------------
def write_csv(result: RerunResult, path) -> Path:
    """``t_s, recorded.<a>..., new.<a>...`` per answered sample (empty where not recorded)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    names = result.actuator_names
    with open(path, "w", newline="", encoding="utf-8") as fh:
        out = csv.writer(fh)
        out.writerow(["t_s", *(f"recorded.{n}" for n in names), *(f"new.{n}" for n in names)])
        for t, rec, new in zip(result.t_s, result.u_recorded, result.u_new):
            out.writerow([repr(float(t)), *("" if np.isnan(v) else repr(float(v)) for v in rec),
                          *(repr(float(v)) for v in new)])
    return path


def write_plot(result: RerunResult, path) -> Path:
    """Recorded vs new command time histories, one panel per actuator."""
    from structctl_ros.core.plots import _pyplot, _save

    plt = _pyplot()
    m = len(result.actuator_names)
    fig, axes = plt.subplots(max(m, 1), 1, sharex=True, figsize=(8, 2.2 + 2.0 * max(m, 1)),
                             squeeze=False)
    t = result.t_s - (result.t_s[0] if result.t_s.size else 0.0)
    for j, ax in enumerate(axes[:, 0]):
        if j >= m:
            break
        ax.plot(t, result.u_recorded[:, j], lw=0.9, label="recorded")
        ax.plot(t, result.u_new[:, j], lw=0.9, ls="--", label=f"new ({result.law})")
        ax.set_ylabel(f"{result.actuator_names[j]} [N]")
        ax.grid(True, lw=0.3)
        ax.legend(fontsize=8)
    axes[0, 0].set_title("command: recorded vs new design (open loop on recorded data)", fontsize=9)
    axes[-1, 0].set_xlabel("t - t_0 [s]")
    return _save(fig, path)


def format_table(result: RerunResult) -> str:
    """Per-actuator table plus counts and the open-loop note."""
    head = f"{'actuator':<16}{'RMS recorded':>14}{'RMS new':>14}{'max |diff|':>14}{'corr':>8}"
    lines = [f"law {result.law}: {result.stamps_ns.size} samples, "
             f"{int(np.count_nonzero(result.matched))} matched to a recorded command", head,
             "-" * len(head)]
    for a in result.actuators:
        lines.append(f"{a.name:<16}{a.rms_recorded:>14.6g}{a.rms_new:>14.6g}"
                     f"{a.max_abs_diff:>14.6g}{a.correlation:>8.3f}")
    bad = {k: v for k, v in result.unmatched.items() if v}
    lines.append("unmatched: " + (", ".join(f"{k}={v}" for k, v in bad.items()) or "none"))
    lines.append(f"NOTE: {result.note}")
    return "\n".join(lines)
