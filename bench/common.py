"""Shared benchmark helpers: timing, environment capture, result records and files.

Every benchmark module ``bench/p<k>_<name>.py`` exposes ``run(smoke: bool) -> list[dict]``
returning :func:`figure` records; :func:`write_results` stores them in
``bench/results/<name>.json`` and :func:`write_summary` regenerates
``bench/results/SUMMARY.md`` from every result file present.

Timing on shared machines is noisy, so a figure is always a ratio to a baseline measured
in the same run, reported next to both absolute values, and -- where the issue defines one --
to the platform's *floor* measured in the same run (``ratio_to_floor = value / floor_value``:
what this machine cannot do better than, e.g. a bare DDS ping-pong or a bare tick loop).
"""
from __future__ import annotations

import datetime as _dt
import json
import math
import os
import platform
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable, Iterable

__all__ = ["RESULTS_DIR", "Timing", "time_call", "time_once", "environment", "figure",
           "write_results", "load_results", "write_summary", "ratio", "floor_ratio", "floor_met",
           "python_executable", "ros_env", "stop_sessions"]

RESULTS_DIR = Path(__file__).resolve().parent / "results"
REPO = Path(__file__).resolve().parents[1]


# --------------------------------------------------------------------------- timing

class Timing(dict):
    """Statistics of repeated calls, in seconds: ``min``, ``median``, ``mean``, ``max``,
    ``repeats``, ``number`` (calls per repeat; the statistics are per call)."""

    @property
    def best(self) -> float:
        """The minimum per-call time (s): the least noisy estimate on a shared machine."""
        return self["min"]


def time_call(fn: Callable[[], object], *, repeats: int = 5, number: int = 1,
              warmup: int = 1) -> Timing:
    """Time ``fn()`` with :func:`time.perf_counter_ns`.

    Parameters
    ----------
    fn : callable with no arguments
    repeats : int
        Number of timed repeats (>= 1).
    number : int
        Calls per repeat; the per-call time is the repeat time / ``number``.
    warmup : int
        Untimed calls before the first repeat.

    Returns
    -------
    Timing
        Per-call ``min`` / ``median`` / ``mean`` / ``max`` seconds over the repeats.
    """
    for _ in range(warmup):
        fn()
    per_call = []
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter_ns()
        for _ in range(number):
            fn()
        per_call.append((time.perf_counter_ns() - t0) * 1e-9 / number)
    per_call.sort()
    k = len(per_call)
    median = per_call[k // 2] if k % 2 else 0.5 * (per_call[k // 2 - 1] + per_call[k // 2])
    return Timing(min=per_call[0], median=median, mean=sum(per_call) / k, max=per_call[-1],
                  repeats=k, number=number)


def time_once(fn: Callable[[], object]) -> tuple[float, object]:
    """``(seconds, fn())`` for a single call (long-running work that cannot be repeated)."""
    t0 = time.perf_counter_ns()
    out = fn()
    return (time.perf_counter_ns() - t0) * 1e-9, out


def ratio(baseline: float | None, ours: float | None) -> float | None:
    """``baseline / ours`` (speed-up) when both are positive finite numbers, else None."""
    if baseline is None or ours is None:
        return None
    if not (math.isfinite(baseline) and math.isfinite(ours)) or ours <= 0:
        return None
    return baseline / ours


def floor_ratio(value: float | None, floor_value: float | None) -> float | None:
    """``value / floor_value`` (how far above the platform's floor; 1 = at the floor) when
    both are finite and the floor is positive, else None."""
    if value is None or floor_value is None:
        return None
    if not (math.isfinite(value) and math.isfinite(floor_value)) or floor_value <= 0:
        return None
    return value / floor_value


def floor_met(value: float | None, floor_value: float | None, floor_target: float | None) -> bool | None:
    """``value / floor_value <= floor_target``; None without a target, a value or a floor.

    A floor of exactly 0 (e.g. a bare loop that missed no deadline) admits only 0: met when
    ``value == 0``, not met otherwise (the ratio is then undefined and reported as None).
    """
    if floor_target is None or value is None or floor_value is None:
        return None
    if floor_value == 0 and math.isfinite(value):
        return bool(value == 0)
    r = floor_ratio(value, floor_value)
    return None if r is None else bool(r <= floor_target)


# --------------------------------------------------------------------------- environment

def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _versions() -> dict:
    out = {"python": platform.python_version()}
    for mod in ("numpy", "scipy", "control", "slycot", "filterpy"):
        try:
            out[mod] = str(__import__(mod).__version__)
        except Exception:  # noqa: BLE001 - absent or broken module: report, never fail
            out[mod] = None
    return out


def _blas() -> dict:
    """BLAS libraries and thread counts via threadpoolctl; environment variables otherwise."""
    env = {k: os.environ[k] for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
           if k in os.environ}
    try:
        from threadpoolctl import threadpool_info
    except ImportError:
        return {"threadpoolctl": None, "env": env}
    return {"threadpoolctl": [{k: i.get(k) for k in ("internal_api", "num_threads", "version")}
                              for i in threadpool_info()], "env": env}


def environment() -> dict:
    """Machine and library description stored with every result file."""
    return {"cpu": _cpu_model(), "cpu_count": os.cpu_count(), "platform": platform.platform(),
            "versions": _versions(), "blas": _blas(),
            "utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")}


# --------------------------------------------------------------------------- records

WARMUP_S = 0.5  # live benchmarks: latency statistics skip the first half second


def latency_stats(latency_s, *, warmup_samples: int) -> dict:
    """Steady-state statistics of per-sample latencies (NaN: the sample was never answered).

    The first ``warmup_samples`` are left out (first messages on new DDS connections, page
    faults, caches: the same for both chains of a comparison). Returns
    ``{latency_s_p50, latency_s_p99, latency_s_max, samples, answered, warmup_samples}``
    (None figures when nothing was answered).
    """
    import numpy as np

    lat = np.asarray(latency_s, dtype=np.float64)[int(warmup_samples):]
    ok = lat[np.isfinite(lat)]
    out: dict = {"samples": int(lat.size), "answered": int(ok.size), "warmup_samples": int(warmup_samples)}
    if ok.size:
        p50, p99 = np.percentile(ok, [50.0, 99.0])
        out |= {"latency_s_p50": float(p50), "latency_s_p99": float(p99), "latency_s_max": float(ok.max())}
    else:
        out |= {"latency_s_p50": None, "latency_s_p99": None, "latency_s_max": None}
    return out


def figure(name: str, case: str, value: float | None, unit: str, baseline_value: float | None, *,
           baseline: str, target: float | None = None, higher_is_better: bool = True,
           limit: float | None = None, floor: str | None = None, floor_value: float | None = None,
           floor_target: float | None = None, **details) -> dict:
    """One result record.

    Parameters
    ----------
    name : str
        Figure name, e.g. ``"design_time"``.
    case : str
        Case label, e.g. ``"beam n_el=100"``.
    value, baseline_value : float or None
        Our figure and the baseline's, in ``unit`` (None when not measured, e.g. the
        baseline failed or timed out; say why in ``details``).
    unit : str
    baseline : str
        What the baseline is.
    target : float, optional
        Target on ``ratio`` (``ratio >= target`` when ``higher_is_better``).
    limit : float, optional
        Absolute target on ``value`` itself, in ``unit``: met when ``value < limit``
        (e.g. p99 < 1 ms, miss fraction < 0.1 %); ``limit_met`` None without a value.
    floor : str, optional
        What the platform floor of this figure is (None: the figure has no floor).
    floor_value : float, optional
        The floor measured in the same run, in ``unit`` (None: not measured, say why in
        ``details``).
    floor_target : float, optional
        Target on ``ratio_to_floor = value / floor_value``: met when ``ratio_to_floor <=
        floor_target`` (:func:`floor_met`).
    **details
        Extra JSON-serializable fields (status, verdicts, accuracy, ...).

    Returns
    -------
    dict
        ``{name, case, value, unit, baseline, baseline_value, ratio, target, met, limit,
        limit_met, floor, floor_value, ratio_to_floor, floor_target, floor_met, ...}`` with
        ``ratio = baseline_value / value`` (a speed-up for times), ``ratio_to_floor =
        value / floor_value`` and ``met`` / ``floor_met`` None when there is no target or
        no ratio.
    """
    r = ratio(baseline_value, value)
    met = None if target is None or r is None else bool(r >= target if higher_is_better else r <= target)
    limit_met = None if limit is None or value is None else bool(value < limit)
    rec = {"name": name, "case": case, "value": value, "unit": unit, "baseline": baseline,
           "baseline_value": baseline_value, "ratio": r, "target": target, "met": met,
           "limit": limit, "limit_met": limit_met, "floor": floor, "floor_value": floor_value,
           "ratio_to_floor": floor_ratio(value, floor_value), "floor_target": floor_target,
           "floor_met": floor_met(value, floor_value, floor_target)}
    rec.update(details)
    return rec


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if hasattr(obj, "item") and callable(obj.item):  # numpy scalar
        obj = obj.item()
    if isinstance(obj, complex):
        return [_jsonable(obj.real), _jsonable(obj.imag)]
    if isinstance(obj, float) and not math.isfinite(obj):
        return str(obj)
    return obj


def write_results(name: str, records: list[dict], *, smoke: bool, extra: dict | None = None,
                  results_dir: Path = RESULTS_DIR) -> Path:
    """Write ``results_dir/<name>.json`` with the records and the environment."""
    results_dir.mkdir(parents=True, exist_ok=True)
    doc = {"benchmark": name, "smoke": bool(smoke), "environment": environment(),
           "records": records, **(extra or {})}
    path = results_dir / f"{name}.json"
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(_jsonable(doc), indent=1, allow_nan=False) + "\n", encoding="utf-8")
    os.replace(tmp, path)
    return path


def load_results(results_dir: Path = RESULTS_DIR) -> list[dict]:
    """Every ``*.json`` result document in ``results_dir``, sorted by file name (files of other
    formats, such as ``multihost.json``'s figures by drill, are left out)."""
    docs = []
    for path in sorted(results_dir.glob("*.json")):
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            docs.append({"benchmark": path.stem, "records": [], "error": f"unreadable: {exc}"})
            continue
        if isinstance(doc, dict) and "benchmark" in doc and "records" in doc:
            docs.append(doc)
    return docs


def _fmt(value, unit: str = "") -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, (int, float)):
        text = f"{value:.3g}" if abs(value) < 1e4 else f"{value:.3e}"
        return f"{text} {unit}".strip()
    return str(value)


def _row(doc: dict, rec: dict) -> str:
    status = rec.get("baseline_status")
    base = _fmt(rec.get("baseline_value"), rec.get("unit", ""))
    if status and status != "ok":
        base = f"{base} ({status})" if rec.get("baseline_value") is not None else status
    ours = _fmt(rec.get("value"), rec.get("unit", ""))
    if rec.get("value") is None and rec.get("ours_error"):
        ours = f"- ({str(rec['ours_error']).split(' (')[0]})"        # e.g. a timeout: why there is no figure
    cells = [doc.get("benchmark", "?") + (" (smoke)" if doc.get("smoke") else ""),
             f"{rec.get('name', '?')}: {rec.get('case', '')}",
             ours, base,
             _fmt(rec.get("ratio")) + ("x" if rec.get("ratio") is not None else ""),
             _fmt(rec.get("target")), _fmt(rec.get("met")),
             ("< " + _fmt(rec["limit"], rec.get("unit", ""))) if rec.get("limit") is not None else "-",
             _fmt(rec.get("limit_met"))]
    return "| " + " | ".join(c.replace("|", "/") for c in cells) + " |"


def _floor_row(doc: dict, rec: dict) -> str:
    unit = rec.get("unit", "")
    floor = _fmt(rec.get("floor_value"), unit)
    if rec.get("floor_value") is None and rec.get("floor_status"):
        floor = str(rec["floor_status"])
    r = rec.get("ratio_to_floor")
    cells = [doc.get("benchmark", "?") + (" (smoke)" if doc.get("smoke") else ""),
             f"{rec.get('name', '?')}: {rec.get('case', '')}",
             _fmt(rec.get("value"), unit), str(rec.get("floor")), floor,
             (_fmt(r) + "x") if r is not None else "-",
             ("<= " + _fmt(rec["floor_target"]) + "x") if rec.get("floor_target") is not None else "-",
             _fmt(rec.get("floor_met")),
             ("< " + _fmt(rec["limit"], unit)) if rec.get("limit") is not None else "-",
             _fmt(rec.get("limit_met"))]
    return "| " + " | ".join(c.replace("|", "/") for c in cells) + " |"


def write_summary(results_dir: Path = RESULTS_DIR, *, docs: Iterable[dict] | None = None) -> Path:
    """Regenerate ``results_dir/SUMMARY.md``: one table row per record of every result file,
    then one row per figure that has a platform floor (ours, the floor, ``ours / floor``,
    its target and whether it is met, next to the absolute target)."""
    docs = load_results(results_dir) if docs is None else list(docs)
    lines = ["# Benchmark summary", "",
             "Generated by `python -m bench.run_all` from `bench/results/*.json`; ratio = "
             "baseline / ours (a speed-up for times). Figures are reported, not asserted.", ""]
    envs = {json.dumps(d.get("environment", {}).get("versions", {}), sort_keys=True) for d in docs}
    for d in docs:
        env = d.get("environment", {})
        lines.append(f"- `{d.get('benchmark')}`: {env.get('utc', '?')}, {env.get('cpu', '?')} "
                     f"x{env.get('cpu_count', '?')}, versions {env.get('versions', {})}"
                     + (f" **{d['error']}**" if d.get("error") else ""))
    if len(envs) > 1:
        lines.append("- note: result files come from different library versions")
    lines += ["", "| benchmark | case | ours | baseline | ratio | target (ratio) | met | absolute target | met |",
              "|---|---|---|---|---|---|---|---|---|"]
    for d in docs:
        lines += [_row(d, rec) for rec in d.get("records", [])]
    floored = [(d, rec) for d in docs for rec in d.get("records", []) if rec.get("floor")]
    if floored:
        lines += ["", "## Against the platform floor", "",
                  "The floor is measured in the same run (see `bench/README.md`); ours / floor = "
                  "1 is the best this machine allows.", "",
                  "| benchmark | case | ours | floor | floor value | ours / floor | target (ours / floor) "
                  "| met | absolute target | met |", "|---|---|---|---|---|---|---|---|---|---|"]
        lines += [_floor_row(d, rec) for d, rec in floored]
    results_dir.mkdir(parents=True, exist_ok=True)
    path = results_dir / "SUMMARY.md"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def python_executable() -> str:
    """The interpreter running the benchmarks (for subprocess baselines)."""
    return sys.executable


# --------------------------------------------------------------------------- processes

def ros_env(*, salt: int) -> dict[str, str]:
    """Environment of benchmark ROS processes: a fresh ``ROS_DOMAIN_ID`` (1..101, from the
    pid, ``salt`` and the clock), localhost discovery unless set, this checkout importable."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(1 + (os.getpid() * int(salt) + int(time.time() * 1000)) % 101)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), *[p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]])
    return env


def stop_sessions(procs: Iterable[subprocess.Popen], *, wait_s: float = 5.0) -> None:
    """SIGINT, then SIGKILL, the process group of each still-running ``proc`` (each started
    with ``start_new_session=True``), waiting up to ``wait_s`` after each signal."""
    for proc in procs:
        for sig in (signal.SIGINT, signal.SIGKILL):
            if proc.poll() is None:
                try:
                    os.killpg(proc.pid, sig)
                    proc.wait(timeout=wait_s)
                except (ProcessLookupError, subprocess.TimeoutExpired):
                    pass
