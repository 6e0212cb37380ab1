"""``structctl model``: JSON output against closed forms; bad configs give one clear line."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np

from _paths import REPO


def run_cli(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "structctl_ros.cli", "model", *args], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=120)


def test_json_frequencies_match_uniform_shear_building(tmp_path):
    n, m, k = 6, 2.0e5, 4.0e8
    cfg = tmp_path / "b.yaml"
    cfg.write_text(f"name: six\nstructure: {{type: shear_building, floors: {n}, mass_kg: {m}, stiffness_n_m: {k}}}\n"
                   "damping: {type: modal, ratio: 0.03}\n"
                   "actuators: [{name: a1, dof: 0}]\n"
                   "sensors: [{name: s6, dof: 5}]\n")
    proc = run_cli(str(cfg), "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    for key in ("frequencies_rad_s", "frequencies_hz", "damping_ratios", "controllability", "observability",
                "n_dof", "name"):
        assert key in out
    j = np.arange(1, n + 1)
    closed = 2 * np.sqrt(k / m) * np.sin((2 * j - 1) * np.pi / (2 * (2 * n + 1)))
    np.testing.assert_allclose(out["frequencies_rad_s"], closed, rtol=1e-10)
    np.testing.assert_allclose(out["frequencies_hz"], closed / (2 * np.pi), rtol=1e-10)
    np.testing.assert_allclose(out["damping_ratios"], 0.03, rtol=1e-8)
    assert out["n_dof"] == n and out["name"] == "six"
    # a force at floor 1 and a sensor at the top reach every mode of a shear building
    assert min(out["controllability"]) > 0 and max(out["controllability"]) == 1.0
    assert min(out["observability"]) > 0


def test_modes_option_and_table(tmp_path):
    proc = run_cli("config/yang_8_story.yaml", "--modes", "3", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert len(out["frequencies_rad_s"]) == 3 and out["n_dof"] == 8
    assert abs(out["frequencies_rad_s"][0] - 5.79) < 0.01
    table = run_cli("config/two_mass.yaml")
    assert table.returncode == 0 and "omega [rad/s]" in table.stdout
    assert "7.07107" in table.stdout and "14.1421" in table.stdout  # sqrt(k/2m), sqrt(2k/m)


def test_uncontrollable_mode_is_reported_as_zero(tmp_path):
    # symmetric free-free 3-mass chain, force on the middle mass: the antisymmetric mode is not reached
    cfg = tmp_path / "sym.yaml"
    cfg.write_text("structure: {type: chain, masses_kg: [1.0, 1.0, 1.0], stiffnesses_n_m: [10.0, 10.0, 10.0, 10.0],"
                   " fixed_left: true, fixed_right: true}\n"
                   "actuators: [{name: mid, dof: 1}]\nsensors: [{name: mid, dof: 1}]\n")
    out = json.loads(run_cli(str(cfg), "--json").stdout)
    ctrb = np.array(out["controllability"])
    assert np.sum(ctrb < 1e-9) == 1 and np.sum(np.array(out["observability"]) < 1e-9) == 1


def test_bad_config_exits_2_with_one_line_naming_the_field(tmp_path):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text("structure: {type: shear_building, floors: 20, mass_kg: 1.0, stiffness_n_m: 1.0}\n"
                   "actuators: [{name: a, dof: 0}, {name: b, dof: 42}]\n")
    proc = run_cli(str(cfg))
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert lines == ["structctl: error: config 'actuators[1].dof': 42 is outside 0..19"]
    assert "Traceback" not in proc.stderr and proc.stdout == ""
    typo = tmp_path / "typo.yaml"
    typo.write_text("structure: {type: shear_building, floors: 2, mass_kg: 1.0, stifness_n_m: 1.0}\n")
    proc = run_cli(str(typo), "--json")
    assert proc.returncode == 2 and "'structure.stifness_n_m': unknown key" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    missing = run_cli(str(tmp_path / "none.yaml"))
    assert missing.returncode == 2 and "Traceback" not in missing.stderr
