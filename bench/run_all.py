"""Run the benchmarks: ``python -m bench.run_all [--smoke] [--only P3,P4]``.

Every module ``bench/p<k>_<name>.py`` present is a benchmark exposing
``run(smoke: bool) -> list[dict]`` (records from :func:`bench.common.figure`); its
records go to ``bench/results/p<k>_<name>.json`` and ``bench/results/SUMMARY.md`` is
regenerated from all result files present. Missed targets are reported, not failures:
the exit status is non-zero only if a benchmark raised.
"""
from __future__ import annotations

import argparse
import importlib
import re
import sys
import time
import traceback
from pathlib import Path

from .common import RESULTS_DIR, write_results, write_summary

_MODULE = re.compile(r"^(p\d+)_\w+\.py$")


def discover(bench_dir: Path = Path(__file__).resolve().parent) -> dict[str, str]:
    """``{"P3": "p3_design_scale", ...}`` for every ``p<k>_<name>.py`` in ``bench_dir``."""
    found = {}
    for path in sorted(bench_dir.glob("p*_*.py")):
        m = _MODULE.match(path.name)
        if m:
            found[m.group(1).upper()] = path.stem
    return dict(sorted(found.items(), key=lambda kv: int(kv[0][1:])))


def _selected(available: dict[str, str], only: str | None) -> dict[str, str]:
    if not only:
        return available
    keys = [k.strip().upper() for k in only.split(",") if k.strip()]
    unknown = [k for k in keys if k not in available]
    if unknown:
        raise SystemExit(f"--only: unknown benchmark(s) {unknown}; available {sorted(available)}")
    return {k: available[k] for k in keys}


def _print_records(records: list[dict]) -> None:
    for r in records:
        ratio = "-" if r.get("ratio") is None else f"{r['ratio']:.3g}x"
        floor = ""
        if r.get("floor"):
            to_floor = "-" if r.get("ratio_to_floor") is None else f"{r['ratio_to_floor']:.3g}x"
            floor = (f" floor={r.get('floor_value')} ours/floor={to_floor} floor_target={r.get('floor_target')} "
                     f"floor_met={r.get('floor_met')}")
        print(f"  {r.get('name')}: {r.get('case')}: ours={r.get('value')} {r.get('unit')} "
              f"baseline={r.get('baseline_value')} ({r.get('baseline_status', 'ok')}) ratio={ratio} "
              f"target={r.get('target')} met={r.get('met')}{floor}", flush=True)


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status (1 if any benchmark crashed, else 0)."""
    ap = argparse.ArgumentParser(prog="python -m bench.run_all", description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="tiny, seconds-long cases (CI)")
    ap.add_argument("--only", help="comma-separated benchmark ids, e.g. P3,P4")
    ap.add_argument("--results-dir", type=Path, default=RESULTS_DIR,
                    help="where result files and SUMMARY.md go (default bench/results)")
    args = ap.parse_args(argv)
    selected = _selected(discover(), args.only)
    crashed = []
    for key, module_name in selected.items():
        print(f"[{key}] {module_name}{' (smoke)' if args.smoke else ''}", flush=True)
        t0 = time.perf_counter()
        try:
            module = importlib.import_module(f"bench.{module_name}")
            records = module.run(smoke=args.smoke)
        except Exception:  # noqa: BLE001 - a crash is reported and sets the exit status
            traceback.print_exc()
            crashed.append(key)
            continue
        path = write_results(module_name, records, smoke=args.smoke,
                             extra={"wall_s": time.perf_counter() - t0}, results_dir=args.results_dir)
        _print_records(records)
        print(f"[{key}] {len(records)} records -> {path} ({time.perf_counter() - t0:.1f} s)", flush=True)
    summary = write_summary(args.results_dir)
    print(f"summary -> {summary}")
    if crashed:
        print(f"crashed: {', '.join(crashed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
