"""``structctl report BAG [BAG ...] -o REPORT.html [--config CONFIG] [--design DESIGN] [--json]``.

Writes one self-contained HTML page (:mod:`structctl_ros.bag.report_html`; plotly.js inlined,
no network needed) with the scenario and design, the response against the simulated
uncontrolled one, the top sensor's spectrum, actuator effort and saturation, timing, the
supervisor's events and a peak / RMS comparison of the bags. The scenario and design come from
the bags' ``config.yaml`` / ``design.json`` attachments unless ``--config`` / ``--design`` are
given (then they apply to every bag); without either the page says what it cannot show.

Exit codes: 0 report written; 2 bad input (not a bag, missing output directory, bad config).
"""
from __future__ import annotations

import argparse
import json
import math

__all__ = ["add_parser", "run"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``report`` subcommand."""
    p = subparsers.add_parser("report", help="one self-contained HTML report of one or more bags",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("bags", nargs="+", metavar="BAG", help="bag directory or .mcap file")
    p.add_argument("-o", "--output", required=True, metavar="HTML", help="report file to write")
    p.add_argument("--config", help="scenario YAML (default: the bag's config.yaml attachment)")
    p.add_argument("--design", help="design artifact JSON (default: the bag's design.json attachment)")
    p.add_argument("--json", action="store_true", help="print the comparison as JSON")
    return p


def _g(x: float) -> str:
    return "n/a" if not math.isfinite(x) else f"{x:.4g}"


def run(args: argparse.Namespace) -> int:
    from ..bag.report_html import write_report

    result = write_report(args.bags, args.output, config=args.config, design=args.design)
    if args.json:
        print(json.dumps({"output": str(args.output), "rows": list(result.rows), "spectra": list(result.spectra),
                          "notes": [list(n) for n in result.notes]}, indent=1, default=str))
        return 0
    print(f"structctl report: {len(result.rows)} bag(s) -> {args.output}")
    for row, sp, notes in zip(result.rows, result.spectra, result.notes):
        forces = ", ".join(f"{a} peak {_g(v['peak_n'])} N, saturated {_g(100 * v['saturation_fraction'])}%"
                           for a, v in row["actuators"].items())
        print(f"  {row['bag']}: top DOF {row['top_dof']} peak {_g(row['peak_m'])} m "
              f"(uncontrolled {_g(row['peak_uncontrolled_m'])}), rms {_g(row['rms_m'])} m; "
              f"{forces or 'no force'}; "
              f"spectrum peak {_g(sp['peak_hz'])} Hz ({sp['sensor']}, resolution {_g(sp['resolution_hz'])} Hz)")
        for note in notes:
            print(f"    note: {note}")
    return 0
