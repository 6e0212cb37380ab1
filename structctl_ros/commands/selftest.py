"""``structctl selftest [--json]``: a short fault drill on this machine (about a minute).

Starts the supervised node suite on ``config/two_mass.yaml`` with a slowed plant (one
sample period = ``--wall-period`` s of wall time) and injects, one after the other:
a controller SIGKILL + restart, an estimator SIGSTOP / SIGCONT stall and a NaN flood on
``command`` (then an operator ``arm``). Prints a table: what was injected, detected
(yes/no), detection time, what the plant did (zero command applied? response bounded?),
recovered. Exit code 0 only if every fault was detected and handled.
"""
from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from structctl_ros.core.errors import ConfigError, StructCtlError

REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_CONFIG = REPO_ROOT / "config" / "two_mass.yaml"


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("selftest", help="short fault drill of the live node suite on this machine",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.add_argument("--config", default=str(DEFAULT_CONFIG), help="scenario YAML (default: two_mass)")
    p.add_argument("--wall-period", type=float, default=0.05, metavar="S",
                   help="wall time of one sample period (default 0.05 s: 20 Hz)")
    p.add_argument("--domain-id", type=int, default=None, metavar="N", help="ROS_DOMAIN_ID (default: fresh)")
    p.add_argument("--run-dir", help="directory for params and logs (default: temporary)")
    return p


def _ok(row: dict) -> bool:
    return bool(row.get("detected") and row.get("safe_applied") and row.get("bounded", True)
                and row.get("recovered"))


def run(args: argparse.Namespace) -> int:
    from structctl_ros.suite.drills import Drill, drill_kill_restart, drill_nan_flood, drill_stall

    if not (0.005 <= args.wall_period <= 1.0):
        raise ConfigError("--wall-period", f"expected 0.005..1 s, got {args.wall_period}", source="argument")
    run_dir = Path(args.run_dir) if args.run_dir else Path(tempfile.mkdtemp(prefix="structctl_selftest_"))
    drill = Drill(Path(args.config), run_dir / "run", wall_period_s=args.wall_period, domain_id=args.domain_id)
    rows: list[dict] = []
    error = None
    try:
        drill.start()
        drill.wait_running(min_k=120)
        for step in (lambda: drill_kill_restart(drill, "controller"),
                     lambda: drill_stall(drill, "estimator", stall_periods=20),
                     lambda: drill_nan_flood(drill)):
            rows.append(step())
    except StructCtlError as exc:
        error = str(exc)
    finally:
        drill.close()
    result = {"wall_period_s": args.wall_period, "run_dir": str(run_dir), "faults": rows,
              "error": error, "passed": error is None and len(rows) == 3 and all(_ok(r) for r in rows)}
    print(json.dumps(result, indent=2, default=str) if args.json else format_table(result))
    return 0 if result["passed"] else 1


def _yn(v) -> str:
    return "yes" if v else "no"


def format_table(result: dict) -> str:
    period = result["wall_period_s"]
    lines = [f"structctl selftest: supervised suite, one sample period = {1e3 * period:g} ms wall time",
             f"{'injected':<44} {'detected':<8} {'after':>14} {'zero force':<11} {'bounded':<8} recovered"]
    for r in result["faults"]:
        after = ("-" if r.get("detection_s") is None else
                 f"{1e3 * r['detection_s']:.0f} ms/{r['detection_periods']:.1f}T")
        safe = _yn(r.get("safe_applied"))
        if r.get("safe_after_periods") is not None:
            safe += f" +{r['safe_after_periods']}T"
        lines.append(f"{r['injected']:<44} {_yn(r.get('detected')):<8} {after:>14} {safe:<11} "
                     f"{_yn(r.get('bounded')):<8} {_yn(r.get('recovered'))}")
    if result["error"]:
        lines.append(f"error: {result['error']}")
    lines.append(("PASSED" if result["passed"] else "FAILED") + f"  (logs in {result['run_dir']})")
    return "\n".join(lines)
