"""``structctl design``: artifact, JSON summary against an independently rebuilt closed loop,
plots, and one-line errors."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from structctl_ros.core.scenario import load_scenario
from structctl_ros.core.control.artifact import load_design
from structctl_ros.core.scenario import design_arguments

from _paths import REPO

CONFIG = REPO / "config" / "ten_story_el_centro.yaml"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _cli(*args, cwd=None) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO), MPLBACKEND="Agg")
    return subprocess.run([sys.executable, "-m", "structctl_ros.cli", "design", *map(str, args)],
                          capture_output=True, text=True, env=env, cwd=cwd or REPO, timeout=120)


def _variant(tmp_path: Path, name: str, **sections) -> Path:
    cfg = yaml.safe_load(CONFIG.read_text())
    cfg.update(sections)
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


@pytest.fixture(scope="module")
def designed(tmp_path_factory):
    out = tmp_path_factory.mktemp("design")
    proc = _cli(CONFIG, "-o", out / "design.json", "--json", "--plots", out / "plots")
    return proc, out


def test_json_summary_is_the_full_closed_loop(designed):
    proc, out = designed
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["verdict"] == "stable"
    assert summary["method"] == "lqr" and set(summary["laws"]) == {"lqr"}
    poles = np.array([p["real"] + 1j * p["imag"] for p in summary["closed_loop_poles"]])
    assert np.all(poles.real < 0)
    assert summary["least_stable_real"] == pytest.approx(poles.real.max())

    # rebuild the closed loop from the saved design and the scenario, independently
    scenario = load_scenario(CONFIG)
    design = load_design(out / "design.json")
    plant, _ = design_arguments(scenario)
    A, B, C = plant.A, plant.B, plant.C
    K = np.asarray(summary["gains"]["lqr"])
    assert np.array_equal(K, design.gains["lqr"])
    est = design.estimator
    T = design.design_to_model
    Ac, Bc, Cc, L = est["A"], est["B"], est["C"], est["L"]
    assert np.allclose(Ac, T.T @ A @ T) and np.allclose(Bc, T.T @ B) and np.allclose(Cc, C @ T)
    full = np.block([[A, -B @ K], [L @ C, Ac - Bc @ K - L @ Cc]])
    ref = np.linalg.eigvals(full)
    assert poles.size == ref.size == 2 * A.shape[0]
    tol = 1e-8 * np.abs(ref).max()
    assert np.max(np.abs(np.sort_complex(poles) - np.sort_complex(ref))) < tol

    # frequency / damping columns are those of the poles
    for p in summary["closed_loop_poles"]:
        s = p["real"] + 1j * p["imag"]
        assert p["frequency_rad_s"] == pytest.approx(abs(s))
        assert p["frequency_hz"] == pytest.approx(abs(s) / (2 * np.pi))
        assert p["damping_ratio"] == pytest.approx(-s.real / abs(s))
    assert all(0 <= v < 1e-6 for v in summary["residuals"].values())
    assert summary["config_sha256"] == scenario.config_sha256 == design.config_sha256
    assert Path(summary["design_file"]) == out / "design.json"


def test_plots_are_four_pngs(designed):
    proc, out = designed
    assert proc.returncode == 0, proc.stderr
    for name in ("bode", "nyquist", "root_locus", "poles"):
        data = (out / "plots" / f"{name}.png").read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 1000, name


def test_human_summary_and_stable_exit(tmp_path):
    proc = _cli(CONFIG, "-o", tmp_path / "d.json")
    assert proc.returncode == 0, proc.stderr
    text = proc.stdout
    for word in ("lqr", "controlled modes", "zeta",
                 "least-stable pole", "verdict: STABLE", "lqr_care", "filter_care"):
        assert word in text
    assert load_design(tmp_path / "d.json").stability == "stable"


@pytest.mark.parametrize("controller, field", [
    ({"method": "lqr", "control_wieght": 1.0}, "controller.control_wieght"),
    ({"method": "h_infinity"}, "controller.method"),
])
def test_invalid_controller_section_is_one_line(tmp_path, controller, field):
    cfg = _variant(tmp_path, "bad", controller=controller)
    proc = _cli(cfg, "-o", tmp_path / "d.json")
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and field in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "d.json").exists()


def test_unstable_design_refused_unless_allowed(tmp_path):
    # positive displacement feedback of 2e9 N/m at the first floor (story stiffness 6.5e8):
    # the building loses static stability -> one real pole in the right half plane
    cfg = _variant(tmp_path, "unstable", estimator={"method": "none"},
                   controller={"method": "output_feedback",
                               "output_gain": [[-2.0e9, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]]})
    proc = _cli(cfg, "-o", tmp_path / "d.json")
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr
    assert "stable" in lines[0] and "j" in lines[0]          # lists the offending eigenvalue(s)
    assert not (tmp_path / "d.json").exists()

    proc = _cli(cfg, "-o", tmp_path / "d.json", "--allow-unstable", "--json")
    assert proc.returncode == 3, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["verdict"] == "unstable" and summary["least_stable_real"] > 0
    design = load_design(tmp_path / "d.json")
    assert design.stability == "unstable"
    assert max(p.real for p in design.closed_loop_poles) == pytest.approx(summary["least_stable_real"])


def test_plot_response_writes_a_png(tmp_path):
    from structctl_ros.core import plots

    t = np.linspace(0.0, 1.0, 50)
    path = plots.plot_response(t, np.sin(6 * t), 0.3 * np.sin(6 * t), np.c_[np.cos(t), -np.cos(t)],
                               tmp_path / "sub" / "response.png", force_names=("act1", "act2"))
    assert path.read_bytes().startswith(PNG_MAGIC)
