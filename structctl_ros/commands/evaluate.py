"""``structctl evaluate STUDY [-o DIR] [--workers N | --scheduler ADDRESS] [--no-progress] [--no-report] [--json]``.

Runs a study (:mod:`structctl_ros.suite.study`): every design on every record at every scale,
one closed-loop simulation each, scored with the benchmark criteria against the uncontrolled
response to the same scaled record. Writes ``DIR/results.csv`` (one row per run, every
criterion a column; ``results.parquet`` too when pyarrow is installed), ``DIR/report.html``
and ``DIR/report.png`` (box plots per design), and prints the benchmark score (worst case)
of each design. Re-running into the same DIR resumes: finished runs are skipped.

``--workers 0`` runs in this process; ``--workers N`` on a local Dask cluster of N processes
(default: one per CPU); ``--scheduler tcp://HOST:PORT`` on an existing Dask cluster.
"""
from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

__all__ = ["add_parser", "run"]

#: criteria printed in the summary table
_SHOWN = ("J1_peak_interstory_drift", "J2_peak_floor_acceleration", "J3_peak_base_shear",
          "J4_rms_interstory_drift", "J5_rms_floor_acceleration", "J6_rms_base_shear", "J11_peak_control_force")


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``evaluate`` subcommand."""
    p = subparsers.add_parser("evaluate", help="evaluate designs x records x scales (benchmark criteria)",
                              description=__doc__.split("\n\n")[1])
    p.add_argument("study", help="study YAML file")
    p.add_argument("-o", "--out", metavar="DIR", help="results directory (default: out/evaluate/<study name>)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, default=os.cpu_count() or 1, metavar="N",
                       help="local Dask worker processes; 0: run in this process (default: %(default)s)")
    where.add_argument("--scheduler", metavar="ADDRESS", help="existing Dask scheduler, e.g. tcp://127.0.0.1:8786")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-report", action="store_true", help="write the table only (no report.html / .png)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    return p


def _path(path) -> str | None:
    return None if path is None else str(path)


def run(args: argparse.Namespace) -> int:
    from ..suite.report import benchmark_scores
    from ..suite.study import load_study, run_study

    study = load_study(args.study)
    out = Path(args.out) if args.out else Path("out") / "evaluate" / study.name
    result = run_study(study, out_dir=out, workers=args.workers, scheduler=args.scheduler,
                       progress=not args.no_progress, report=not args.no_report)
    designs = [d.name for d in study.designs]
    scores = {d: c.as_dict() for d, c in benchmark_scores(result.rows, designs).items()}
    summary = {"study": study.name, "runs": len(result.rows), "run_now": result.n_run,
               "skipped": result.n_skipped, "uncontrolled_references": result.n_reference,
               "backend": result.backend, "workers": result.n_workers, "executor_pids": list(result.executors),
               "wall_s": round(result.wall_s, 3),
               "table": str(result.table_path), "parquet": _path(result.parquet_path),
               "report": _path(result.report_path), "benchmark_score": scores}
    if args.json:
        print(json.dumps(summary, indent=1))
        return 0
    print(f"{study.name}: {len(result.rows)} runs ({result.n_run} run now, {result.n_skipped} already done, "
          f"{result.n_reference} uncontrolled references) on {result.backend} ({result.n_workers} workers) "
          f"in {result.wall_s:.1f} s")
    print(f"table:  {result.table_path}" + (f"  (+ {result.parquet_path})" if result.parquet_path else ""))
    if result.report_path is not None:
        print(f"report: {result.report_path}")
    print("benchmark score (worst case over records and scales):")
    width = max(len(d) for d in designs)
    print("  " + "design".ljust(width) + "".join(f"{c.split('_')[0]:>9}" for c in _SHOWN))
    for d in designs:
        if d in scores:
            print("  " + d.ljust(width) + "".join(f"{scores[d][c]:9.4f}" for c in _SHOWN))
    return 0
