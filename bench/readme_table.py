"""Regenerate the README's "Real-time figures on a 2-core machine" tables from the results.

``python -m bench.readme_table [--check] [--readme README.md] [--results-dir bench/results]``

The text between the marker lines ``<!-- bench-table:start -->`` and
``<!-- bench-table:end -->`` of the README is generated from ``bench/results/p1_latency.json``
(1 kHz latency, p50 / p99, against the relay chain and the two-hop ping-pong floor) and
``bench/results/p2_deadline.json`` (1 kHz deadline misses against the relay chain and the
bare tick loop floor), with the ratios to the floors and whether each target is met. Without
``--check`` the README is rewritten in place; with ``--check`` nothing is written and the
exit status is 1 when the README's block differs from the results (the difference is
printed), 2 when the markers are missing, 0 otherwise.
"""
from __future__ import annotations

import argparse
import difflib
import sys
import textwrap
from pathlib import Path

from .common import RESULTS_DIR, load_results

START = "<!-- bench-table:start -->"
END = "<!-- bench-table:end -->"
README = Path(__file__).resolve().parents[1] / "README.md"
RATE_HZ = 1000
WIDTH = 100  # caption line length, as the README's prose
# (row label, composed, SCHED_FIFO priority) of the latency table
P1_ROWS = (("time-shared", False, 0), ("`--realtime-priority 50`", False, 50),
           ("`--composed`", True, 0), ("`--composed --realtime-priority 50`", True, 50))
# (row label, P2 variant) of the deadline table
P2_ROWS = (("time-shared", "time-shared"), ("`--realtime-priority 50`", "rt"),
           ("`--composed --realtime-priority 50`", "composed rt"),
           ("`--no-supervisor --realtime-priority 50`", "no supervisor rt"))


def _ms(value) -> str:
    return "-" if value is None else f"{value * 1e3:.3g}"


def _pct(value) -> str:
    return "-" if value is None else f"{value * 100:.2g} %"


def _x(value) -> str:
    return "-" if value is None else f"{value:.2f}x"


def _yes(value) -> str:
    return "-" if value is None else ("yes" if value else "no")


def _pair(a: str, b: str, unit: str = "") -> str:
    return "-" if a == b == "-" else f"{a} / {b}{unit}"


def _p1_composed(rec: dict) -> bool:
    return bool(rec.get("composed", "composed" in str(rec.get("case", ""))))


def _p2_variant(rec: dict) -> str:
    """``time-shared``, ``rt``, ``composed rt``, ``no supervisor rt`` from the record."""
    if rec.get("variant"):
        return str(rec["variant"])
    suffix = str(rec.get("case", "")).split(" s", 1)[-1].strip()
    return suffix or "time-shared"


def _doc(docs: list[dict], name: str) -> dict | None:
    return next((d for d in docs if d.get("benchmark") == name), None)


def latency_table(doc: dict | None) -> list[str]:
    """The 1 kHz latency table (P1) in Markdown lines."""
    head = ["| | p50 | p99 | bare rclpy relay chain, same scheduling (p50 / p99) "
            "| two-hop ping-pong floor (p50 / p99) | ours / floor (p50 / p99) | within 1.5x / 2x of the floor |",
            "|---|---|---|---|---|---|---|"]
    if doc is None:
        return head + ["| not measured (no `bench/results/p1_latency.json`) | - | - | - | - | - | - |"]
    recs = [r for r in doc.get("records", []) if r.get("rate_hz") == RATE_HZ]
    rows = []
    for label, composed, prio in P1_ROWS:
        stat = {r["name"]: r for r in recs
                if _p1_composed(r) == composed and r.get("realtime_priority") == prio}
        p50, p99 = stat.get("latency_p50", {}), stat.get("latency_p99", {})
        if not p50 and not p99:
            continue
        rows.append("| " + " | ".join([
            label, f"{_ms(p50.get('value'))} ms", f"{_ms(p99.get('value'))} ms",
            _pair(_ms(p50.get("baseline_value")), _ms(p99.get("baseline_value")), " ms"),
            _pair(_ms(p50.get("floor_value")), _ms(p99.get("floor_value")), " ms"),
            _pair(_x(p50.get("ratio_to_floor")), _x(p99.get("ratio_to_floor"))),
            _pair(_yes(p50.get("floor_met")), _yes(p99.get("floor_met")))]) + " |")
    return head + rows


def deadline_table(doc: dict | None) -> list[str]:
    """The 1 kHz deadline-miss table (P2) in Markdown lines."""
    head = ["| | deadline misses | bare rclpy relay chain | bare tick loop (floor) | ours / floor "
            "| within 1.2x of the floor |", "|---|---|---|---|---|---|"]
    if doc is None:
        return head + ["| not measured (no `bench/results/p2_deadline.json`) | - | - | - | - | - |"]
    recs = {_p2_variant(r): r for r in doc.get("records", [])
            if r.get("name") == "deadline_miss_fraction" and r.get("rate_hz") == RATE_HZ}
    rows = []
    for label, variant in P2_ROWS:
        rec = recs.get(variant)
        if rec is None:
            continue
        rows.append("| " + " | ".join([label, _pct(rec.get("value")), _pct(rec.get("baseline_value")),
                                       _pct(rec.get("floor_value")), _x(rec.get("ratio_to_floor")),
                                       _yes(rec.get("floor_met"))]) + " |")
    return head + rows


def _caption(p1: dict | None, p2: dict | None) -> str:
    env = (p1 or p2 or {}).get("environment", {})
    smoke = any(d.get("smoke") for d in (p1, p2) if d)
    durations = sorted({r.get("duration_s") for r in (p2 or {}).get("records", [])
                        if r.get("name") == "deadline_miss_fraction" and r.get("duration_s")})
    over = f" over {durations[-1]:g} s" if durations else ""
    text = (f"Measured by `make bench` ({env.get('cpu', '?')} x{env.get('cpu_count', '?')}, "
            f"{str(env.get('utc', '?'))[:10]}; `bench/results/SUMMARY.md`): sensor -> command latency "
            f"at {RATE_HZ / 1000:g} kHz in the steady state (the first 0.5 s left out), then the deadline "
            f"misses of the full chain (with the supervisor) at {RATE_HZ / 1000:g} kHz{over}. Each floor is "
            f"measured in the same run with the same scheduling (`bench/README.md`).")
    text += " **Smoke run: not representative.**" if smoke else ""
    return textwrap.fill(text, width=WIDTH, break_on_hyphens=False, break_long_words=False)


def render(docs: list[dict]) -> str:
    """The generated block (without the marker lines)."""
    p1, p2 = _doc(docs, "p1_latency"), _doc(docs, "p2_deadline")
    lines = [_caption(p1, p2), "", *latency_table(p1), "", *deadline_table(p2)]
    return "\n".join(lines) + "\n"


def split(text: str) -> tuple[str, str, str] | None:
    """``(before incl. START line, block, END line and after)`` of a README, or None."""
    i = text.find(START)
    j = text.find(END, i + len(START)) if i >= 0 else -1
    if i < 0 or j < 0:
        return None
    head_end = text.find("\n", i) + 1 or len(text)
    if head_end > j:
        return None
    return text[:head_end], text[head_end:j], text[j:]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.readme_table", description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="compare only; exit 1 when the README differs")
    ap.add_argument("--readme", type=Path, default=README)
    ap.add_argument("--results-dir", type=Path, default=RESULTS_DIR)
    args = ap.parse_args(argv)
    text = args.readme.read_text(encoding="utf-8")
    parts = split(text)
    if parts is None:
        print(f"{args.readme}: expected the marker lines {START!r} and then {END!r}", file=sys.stderr)
        return 2
    before, block, after = parts
    expected = render(load_results(args.results_dir))
    if args.check:
        if block == expected:
            return 0
        sys.stdout.writelines(difflib.unified_diff(block.splitlines(True), expected.splitlines(True),
                                                   f"{args.readme} (bench table)", "from the results"))
        return 1
    if block != expected:
        args.readme.write_text(before + expected + after, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
