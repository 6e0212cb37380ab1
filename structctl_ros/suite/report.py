"""Summary report of a study: box plots per design and the benchmark score, as PNG and self-contained HTML.

``report.png``: one panel per criterion (J1-J6, the peak floor displacement, J11-J14), one
box per design over every record and scale of the study (whiskers 1.5 IQR), the runs drawn
on top, coloured by scale. ``report.html``: the same image embedded (base64), the benchmark
score of each design -- the worst case over the record set and the scales,
:func:`~structctl_ros.core.evaluation.criteria.worst_case` -- and the medians.
"""
from __future__ import annotations

import base64
import html
import io
import os
from pathlib import Path
from typing import Sequence

import numpy as np

from ..core.evaluation.criteria import CRITERIA_NAMES, Criteria, worst_case

__all__ = ["PLOTTED", "write_report", "benchmark_scores"]

#: criteria drawn as panels (the counts J15 / J16 are in the tables only)
PLOTTED = tuple(n for n in CRITERIA_NAMES if n not in ("J15_n_devices", "J16_n_sensors"))


def benchmark_scores(rows: Sequence[dict], designs: Sequence[str]) -> dict[str, Criteria]:
    """Per design, the worst case of every criterion over its rows (all records and scales)."""
    out = {}
    for name in designs:
        mine = [Criteria(*(r[c] for c in CRITERIA_NAMES), record=f"{r['record']}x{r['scale']:g}")
                for r in rows if r["design"] == name]
        if mine:
            out[name] = worst_case(mine)
    return out


def _png(rows: Sequence[dict], designs: Sequence[str], scales: Sequence[float], title: str) -> bytes:
    from matplotlib.figure import Figure

    n_cols = 4
    n_rows = -(-len(PLOTTED) // n_cols)
    fig = Figure(figsize=(4.0 * n_cols, 3.0 * n_rows + 0.6), layout="constrained")
    fig.suptitle(title)
    axes = fig.subplots(n_rows, n_cols, squeeze=False).ravel()
    colours = {s: f"C{k % 10}" for k, s in enumerate(scales)}
    spread = np.linspace(-0.18, 0.18, len(scales)) if len(scales) > 1 else np.zeros(1)
    for ax, crit in zip(axes, PLOTTED):
        data = [[r[crit] for r in rows if r["design"] == d] for d in designs]
        ax.boxplot(data, tick_labels=list(designs), widths=0.5, showfliers=False,
                   medianprops={"color": "k"})
        for i, d in enumerate(designs):
            for k, s in enumerate(scales):
                y = [r[crit] for r in rows if r["design"] == d and r["scale"] == s]
                ax.plot(np.full(len(y), i + 1 + spread[k]), y, "o", ms=3.5, color=colours[s], alpha=0.8,
                        label=f"scale {s:g}" if i == 0 else None)
        if crit in ("J1_peak_interstory_drift", "J2_peak_floor_acceleration", "J3_peak_base_shear",
                    "J4_rms_interstory_drift", "J5_rms_floor_acceleration", "J6_rms_base_shear",
                    "peak_floor_displacement"):
            ax.axhline(1.0, color="0.5", lw=0.8, ls="--")
        ax.set_title(crit, fontsize=9)
        ax.tick_params(axis="x", labelrotation=20, labelsize=8)
        ax.grid(axis="y", alpha=0.3)
    for ax in axes[len(PLOTTED):]:
        ax.set_visible(False)
    axes[0].legend(fontsize=7, loc="best")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    return buf.getvalue()


def _table(header: Sequence[str], body: Sequence[Sequence]) -> str:
    def cell(v):
        return f"{v:.4g}" if isinstance(v, float) else html.escape(str(v))

    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    lines = "".join("<tr>" + "".join(f"<td>{cell(v)}</td>" for v in row) + "</tr>" for row in body)
    return f"<table><tr>{head}</tr>{lines}</table>"


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def write_report(prepared, rows: Sequence[dict], out_dir: Path) -> tuple[Path, Path]:
    """Write ``out_dir/report.png`` and ``out_dir/report.html``; returns both paths."""
    study = prepared.study
    designs = [d.name for d in study.designs]
    title = f"{study.name}: {len(designs)} designs x {len(prepared.scenarios)} records x {len(study.scales)} scales"
    png = _png(rows, designs, study.scales, title)
    scores = benchmark_scores(rows, designs)
    score_rows = [[d, *(scores[d].as_dict()[c] for c in CRITERIA_NAMES)] for d in designs if d in scores]
    medians = [[d, *(float(np.median([r[c] for r in rows if r["design"] == d])) for c in CRITERIA_NAMES)]
               for d in designs if d in scores]
    header = ["design", *(c.split("_")[0] if c.startswith("J") else c for c in CRITERIA_NAMES)]
    records = "".join(f"<li>{html.escape(name)}: {gm.n_samples} samples at {gm.dt_s:g} s, PGA {gm.pga_g:.3g} g "
                      f"(runs of {prepared.scenarios[name].n_steps} samples)</li>"
                      for name, gm in prepared.motions.items())
    doc = f"""<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>{html.escape(study.name)}</title>
<style>body{{font-family:sans-serif;margin:1.5em}}table{{border-collapse:collapse;font-size:0.85em}}
td,th{{border:1px solid #bbb;padding:2px 6px;text-align:right;white-space:nowrap}}th{{background:#eee}}</style></head>
<body><h1>{html.escape(title)}</h1>
<p>{html.escape(study.description)}</p>
<p>Scenario <code>{html.escape(study.scenario_path)}</code>; scales {', '.join(f'{s:g}' for s in study.scales)};
{len(rows)} runs. Response criteria (J1-J6, peak floor displacement) are controlled / uncontrolled response
to the same record at the same scale (1 = no reduction); J11-J14 are normalized by the seismic weight and
the uncontrolled response (Ohtori et al. 2004).</p>
<ul>{records}</ul>
<img alt="box plots per design" src="data:image/png;base64,{base64.b64encode(png).decode('ascii')}">
<h2>Benchmark score (worst case over records and scales)</h2>
{_table(header, score_rows)}
<h2>Median over records and scales</h2>
{_table(header, medians)}
</body></html>
"""
    png_path, html_path = out_dir / "report.png", out_dir / "report.html"
    _atomic_write(png_path, png)
    _atomic_write(html_path, doc.encode("utf-8"))
    return html_path, png_path
