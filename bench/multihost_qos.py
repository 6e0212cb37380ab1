"""Which data QoS survives a lossy link: reliable (today's default) against best effort,
per mode, with the plant and the rest of the suite in two network namespaces.

Needs root (network namespaces, SCHED_FIFO). Every run: ``config/two_mass.yaml`` (1 kHz),
plant in one namespace, estimator + controller + supervisor in the other, every frame
through ``bench.lossy_forwarder`` (multicast blocked, static peers). Real-time runs use
SCHED_FIFO 50 for the nodes' hot loops and 60 for the relay: time-shared, five Python
processes and the relay on two cores miss the 5-period command timeout by themselves.

Cases: real time without loss (latency across namespaces); real time at 2 % loss, reliable
(with and without the 50 ms heartbeat profile) vs best effort keep_last 1 and 10, seeds
1..3 for the two main candidates; lockstep at 2 % loss (reliable with / without the
profile, best effort); a 1 s link cut in real time (both QoS). Figures per case: zero-force
fraction, answered fraction, latency p50/p99 of answered samples, supervisor faults, top-DOF
rms reduction; the offline closed loop's reduction for reference. Results:
``bench/results/multihost_qos.json`` (git-ignored); nothing is asserted.

    sudo -E .venv/bin/python -m bench.multihost_qos [--quick] [--out FILE]
"""
from __future__ import annotations

import argparse
import json
import signal
import sys
import tempfile
import time
from pathlib import Path

from bench.multihost import (LOCKSTEP_QOS, LinkPlan, SuitePlan, fifo_allowed, realtime_qos, run_across,
                             write_fastdds_profile)
from bench.netns_lab import LabError, NetnsLab, unavailable_reason

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config" / "two_mass.yaml"
OUT = REPO / "bench" / "results" / "multihost_qos.json"
LOSS = 0.02


def cases(profile: Path, *, quick: bool) -> list[tuple[str, SuitePlan, LinkPlan]]:
    """``(name, plan, link)`` of every run."""
    rt = dict(config=CONFIG, duration_s=4.0, realtime_priority=50)
    link = dict(realtime_priority=60)
    reliable = dict(qos_reliability="reliable", qos_depth=100)
    be1 = dict(qos_reliability="best_effort", qos_depth=realtime_qos()["qos_depth"])
    be10 = dict(qos_reliability="best_effort", qos_depth=10)
    seeds = (1,) if quick else (1, 2, 3)
    out = [("rt lossless reliable", SuitePlan(**rt, **reliable), LinkPlan(**link)),
           ("rt lossless best_effort", SuitePlan(**rt, **be1, fastdds_profile=profile), LinkPlan(**link))]
    for seed in seeds:
        out += [(f"rt loss reliable seed{seed}", SuitePlan(**rt, **reliable), LinkPlan(**link, loss=LOSS, seed=seed)),
                (f"rt loss best_effort+profile seed{seed}", SuitePlan(**rt, **be1, fastdds_profile=profile),
                 LinkPlan(**link, loss=LOSS, seed=seed))]
    if not quick:
        out += [("rt loss reliable+profile seed1", SuitePlan(**rt, **reliable, fastdds_profile=profile),
                 LinkPlan(**link, loss=LOSS, seed=1)),
                ("rt loss best_effort depth10+profile seed1", SuitePlan(**rt, **be10, fastdds_profile=profile),
                 LinkPlan(**link, loss=LOSS, seed=1)),
                ("rt loss best_effort no profile seed1", SuitePlan(**rt, **be1), LinkPlan(**link, loss=LOSS, seed=1)),
                ("lockstep loss reliable", SuitePlan(config=CONFIG, duration_s=0.5, lockstep=True, **LOCKSTEP_QOS),
                 LinkPlan(loss=LOSS, seed=1))]
    out += [("lockstep loss reliable+profile", SuitePlan(config=CONFIG, duration_s=2.0, lockstep=True,
                                                         **LOCKSTEP_QOS, fastdds_profile=profile),
             LinkPlan(loss=LOSS, seed=1)),
            ("lockstep loss best_effort+profile", SuitePlan(config=CONFIG, duration_s=0.5, lockstep=True, **be1,
                                                            fastdds_profile=profile), LinkPlan(loss=LOSS, seed=1))]
    cut = dict(**link, cut_after_s=1.0, cut_s=1.0)
    out += [("rt cut 1 s best_effort+profile", SuitePlan(**rt, **be1, fastdds_profile=profile,
                                                         stale_after_periods=300), LinkPlan(**cut)),
            ("rt cut 1 s reliable", SuitePlan(**rt, **reliable, stale_after_periods=300), LinkPlan(**cut))]
    return out


def offline_reduction(duration_s: float) -> float:
    """Top-DOF rms reduction (%) of the offline closed loop over ``duration_s``."""
    import numpy as np

    from structctl_ros.core.control.from_scenario import design_for_scenario
    from structctl_ros.core.scenario import load_scenario
    from structctl_ros.core.sim.closed_loop import simulate_closed_loop

    sc = load_scenario(CONFIG)
    n = int(round(duration_s / sc.dt_s))
    ctl = simulate_closed_loop(sc, design_for_scenario(sc), n_steps=n)
    unc = simulate_closed_loop(sc, None, n_steps=n)
    return float(100 * (1 - ctl.rms[-1] / unc.rms[-1])) if np.all(unc.rms > 0) else float("nan")


def record(name: str, plan: SuitePlan, link: LinkPlan, summary: dict, wall_s: float) -> dict:
    sup = summary.get("supervisor") or {}
    return {"case": name, "wall_s": wall_s, "lockstep": plan.lockstep,
            "qos": {"reliability": plan.qos_reliability, "depth": plan.qos_depth,
                    "heartbeat_profile": plan.fastdds_profile is not None},
            "link": {"loss": link.loss, "seed": link.seed, "cut_s": link.cut_s},
            "healthy": summary["healthy"], "problems": summary["problems"][:6],
            "figures": summary.get("figures", {}), "timing": summary.get("timing", {}),
            "safety": summary.get("safety", {}),
            "supervisor": {"faults_total": sup.get("faults_total"),
                           "fault_kinds": sorted({f.get("kind") for f in sup.get("faults", [])}),
                           "state": sup.get("state"), "reason": sup.get("reason")},
            "top_rms_reduction_pct": (summary.get("response") or {}).get("top_rms_reduction_pct")}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.multihost_qos", description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="one seed, fewer cases")
    p.add_argument("--out", type=Path, default=OUT)
    args = p.parse_args(argv)
    reason = unavailable_reason() or (None if fifo_allowed() else "SCHED_FIFO is not allowed here")
    if reason:
        print(f"multihost_qos: skipped: {reason}", file=sys.stderr)
        return 0
    # SIGTERM must still run the finally blocks (processes stopped, namespaces deleted)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    records: list[dict] = []
    work = Path(tempfile.mkdtemp(prefix="structctl_multihost_"))
    profile = write_fastdds_profile(work / "lossy_link.xml")
    try:
        with NetnsLab() as lab:
            for i, (name, plan, link) in enumerate(cases(profile, quick=args.quick)):
                t0 = time.monotonic()
                summary = run_across(lab, work / f"run{i:02d}", plan, link, timeout_s=90.0)
                records.append(record(name, plan, link, summary, time.monotonic() - t0))
                f = records[-1]["figures"]
                print(f"{name:45s} zero-force {f.get('zero_force_fraction')}  answered "
                      f"{f.get('answered_fraction')}  p50 {f.get('latency_ms_p50')} ms  "
                      f"faults {records[-1]['supervisor']['fault_kinds']}", flush=True)
    except LabError as exc:
        print(f"multihost_qos: {exc}", file=sys.stderr)
        return 1
    finally:
        if records:
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(json.dumps({"config": str(CONFIG.relative_to(REPO)), "loss": LOSS,
                                            "offline_top_rms_reduction_pct": {
                                                "4.0 s": offline_reduction(4.0), "2.0 s": offline_reduction(2.0)},
                                            "work_dir": str(work), "records": records}, indent=1, default=str))
    print(f"results: {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
