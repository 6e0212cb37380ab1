"""Smoke run of the benchmark harness (P3, P4): files and fields, never timing thresholds."""
from __future__ import annotations

import json
import os
import subprocess
import sys

from _paths import REPO

FIELDS = ("name", "case", "value", "unit", "baseline", "baseline_value", "ratio", "target", "met", "limit",
          "limit_met")


def test_smoke_run_writes_results_and_summary(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(REPO), MPLBACKEND="Agg")
    proc = subprocess.run([sys.executable, "-m", "bench.run_all", "--smoke", "--only", "P3,P4",
                           "--results-dir", str(tmp_path)], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    docs = {name: json.loads((tmp_path / f"{name}.json").read_text())
            for name in ("p3_design_scale", "p4_estimator_step")}
    summary = (tmp_path / "SUMMARY.md").read_text()
    assert "| benchmark | case | ours | baseline | ratio | target (ratio) | met | absolute target | met |" in summary
    for name, doc in docs.items():
        assert doc["smoke"] is True and doc["environment"]["versions"]["numpy"]
        assert doc["records"], name
        for rec in doc["records"]:
            for field in FIELDS:
                assert field in rec, (name, field)
            assert name in summary
    p3 = docs["p3_design_scale"]["records"]
    assert {r["baseline_status"] for r in p3} <= {"ok", "failed", "unstable", "timeout", "crashed"}
    assert all(r["ours_stable"] for r in p3)
    kalman = [r for r in docs["p4_estimator_step"]["records"] if "max_estimate_rel_diff" in r]
    assert kalman
    for rec in kalman:
        assert rec["max_estimate_rel_diff"] <= 1e-9 and rec["estimates_equal"] is True
        assert rec["value"] > 0 and rec["baseline_value"] > 0 and rec["ratio"] > 0


def test_latency_stats_leave_out_warmup_and_unanswered_samples():
    import numpy as np

    from bench.common import latency_stats

    latency = np.r_[np.full(5, 1.0), np.linspace(0.001, 0.002, 101), np.nan, np.nan]
    out = latency_stats(latency, warmup_samples=5)
    assert out["samples"] == 103 and out["answered"] == 101 and out["warmup_samples"] == 5
    assert out["latency_s_p50"] == 0.0015 and out["latency_s_max"] == 0.002
    assert abs(out["latency_s_p99"] - 0.00199) < 1e-12
    assert latency_stats(np.full(3, np.nan), warmup_samples=0)["latency_s_p99"] is None
