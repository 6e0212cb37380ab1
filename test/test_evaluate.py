"""``structctl evaluate``: designs x records x scales on Dask, resumable, scored like the benchmarks.

The study: the two-mass chain of ``config/two_mass.yaml`` (Meirovitch Fig. 2.4) at a lower
plant rate, excited at its base, with the scenario's LQR + Kalman design and the uncontrolled
structure as the two designs, El Centro (first seconds) and two seeded Kanai-Tajimi records,
and two or three scales.
"""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from structctl_ros.cli import main
from structctl_ros.core.errors import ConfigError
from structctl_ros.core.evaluation.criteria import CRITERIA_NAMES
from structctl_ros.core.sim.closed_loop import simulate_closed_loop
from structctl_ros.suite.runs import COLUMNS, KEY_COLUMNS, response_history, scaled_scenario
from structctl_ros.suite.study import load_study, parse_study, prepare_study, run_study
from structctl_ros.suite.table import ResultsTable, read_rows

from _paths import REPO

RESPONSE = ("J1_peak_interstory_drift", "J2_peak_floor_acceleration", "J3_peak_base_shear",
            "J4_rms_interstory_drift", "J5_rms_floor_acceleration", "J6_rms_base_shear", "peak_floor_displacement")
DEVICE = ("J11_peak_control_force", "J12_peak_device_stroke", "J13_peak_control_power", "J14_total_control_power",
          "J15_n_devices", "J16_n_sensors")
DEADLINE_S = 120.0


def _env() -> dict:
    return dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
                MPLBACKEND="Agg")


def _study(directory: Path, *, rate_hz: float = 200.0, duration_s: float = 2.0, scales=(0.5, 1.5)) -> dict:
    """Write the tiny scenario into ``directory``; return the study mapping (2 designs x 3 records)."""
    scenario = yaml.safe_load((REPO / "config" / "two_mass.yaml").read_text())
    scenario["simulation"] = {**scenario["simulation"], "rate_hz": rate_hz}
    (directory / "scenario.yaml").write_text(yaml.safe_dump(scenario))
    return {"name": "tiny", "scenario": "scenario.yaml",
            "designs": [{"name": "lqr", "controller": {"control_weight": 1.0e-3}},
                        {"name": "uncontrolled", "controller": {"method": "none"}}],
            "records": ["el_centro_1940"],
            "synthetic": {"model": "kanai_tajimi", "n_records": 2, "seed": 11, "duration_s": duration_s,
                          "dt_s": 0.005, "target_pga_g": 0.3},
            "scales": list(scales), "duration_s": duration_s}


def _write(directory: Path, study: dict) -> Path:
    path = directory / "study.yaml"
    path.write_text(yaml.safe_dump(study))
    return path


def _assert_same_table(a, b) -> None:
    assert [tuple(r[k] for k in KEY_COLUMNS) for r in a] == [tuple(r[k] for k in KEY_COLUMNS) for r in b]
    for ra, rb in zip(a, b):
        for key in COLUMNS:
            if isinstance(ra[key], float):
                assert math.isclose(ra[key], rb[key], rel_tol=1e-12, abs_tol=1e-12), (ra["design"], key)
            else:
                assert ra[key] == rb[key], key


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """(study file, rows of an in-process run)."""
    directory = tmp_path_factory.mktemp("tiny")
    path = _write(directory, _study(directory))
    result = run_study(load_study(path), out_dir=directory / "serial", workers=0, progress=False, report=False)
    return path, result


def test_one_worker_and_two_workers_give_the_same_table(tiny, tmp_path):
    path, serial = tiny
    study = load_study(path)
    one = run_study(study, out_dir=tmp_path / "one", workers=1, progress=False, report=False)
    two = run_study(study, out_dir=tmp_path / "two", workers=2, progress=False)
    order = [(d, r, s) for d in ("lqr", "uncontrolled") for r in ("el_centro_1940", "kanai_tajimi_11_000",
                                                                  "kanai_tajimi_11_001") for s in (0.5, 1.5)]
    assert [tuple(r[k] for k in KEY_COLUMNS) for r in one.rows] == order
    _assert_same_table(one.rows, two.rows)
    _assert_same_table(one.rows, serial.rows)
    _assert_same_table(read_rows(two.table_path), two.rows)     # the file is the table, canonical order
    assert one.n_workers == 1 and two.n_workers == 2 and one.n_run == two.n_run == 12
    assert one.n_reference == two.n_reference == 6              # one uncontrolled run per (record, scale)
    assert os.getpid() not in one.executors + two.executors     # simulated in the worker processes
    assert two.report_path.read_text().count("data:image/png;base64,") == 1
    assert two.png_path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_uncontrolled_design_scores_one_and_the_criteria_follow_the_physics(tiny):
    _, result = tiny
    rows = {(r["design"], r["record"], r["scale"]): r for r in result.rows}
    for (design, record, scale), row in rows.items():
        if design == "uncontrolled":
            # its own simulation, in the same process as the reference only by chance: exactly 1
            assert all(row[c] == 1.0 for c in RESPONSE), row
            assert all(row[c] == 0 for c in DEVICE) and row["law"] == "none"
        else:
            assert row["J15_n_devices"] == 1 and row["J16_n_sensors"] == 2 and row["law"] == "lqr"
            assert row["J1_peak_interstory_drift"] < 1.0 and row["peak_floor_displacement"] < 1.0
            assert 0 < row["J11_peak_control_force"] <= 50.0 / (9.80665 * 30.0) * (1 + 1e-12)  # |u| <= 50 N, W = 30 g
        assert row["n_steps"] == 400
    for record in ("el_centro_1940", "kanai_tajimi_11_000", "kanai_tajimi_11_001"):
        low, high = rows[("uncontrolled", record, 0.5)], rows[("uncontrolled", record, 1.5)]
        # linear plant at rest: the uncontrolled response is proportional to the scale
        assert math.isclose(high["uncontrolled_peak_displacement_m"] / low["uncontrolled_peak_displacement_m"], 3.0,
                            rel_tol=1e-10)
        assert math.isclose(high["pga_m_s2"] / low["pga_m_s2"], 3.0, rel_tol=1e-12)
        # closed loop linear too while unsaturated (peak force < 50 N): the normalized displacement criteria
        # do not depend on the scale, the force grows with it -- up to the sensor noise (1e-5 m vs ~1e-2 m;
        # the accelerations, which the noise-driven force reaches unfiltered, are left out)
        low, high = rows[("lqr", record, 0.5)], rows[("lqr", record, 1.5)]
        assert high["peak_force_n"] < 50.0
        for c in ("J1_peak_interstory_drift", "J4_rms_interstory_drift", "peak_floor_displacement"):
            assert math.isclose(high[c], low[c], rel_tol=1e-2), c
        assert 1.5 < high["J11_peak_control_force"] / low["J11_peak_control_force"] < 3.0 * (1 + 1e-2)
    synthetic = rows[("lqr", "kanai_tajimi_11_000", 0.5)]
    assert math.isclose(synthetic["pga_m_s2"], 0.5 * 0.3 * 9.80665, rel_tol=0.05)  # 0.3 g resampled 200 Hz


def test_response_history_reads_the_plant_states(tiny):
    path, _ = tiny
    prepared = prepare_study(load_study(path))
    run = scaled_scenario(prepared.scenarios["kanai_tajimi_11_000"], 1.5)
    assert np.array_equal(run.disturbance, 1.5 * prepared.scenarios["kanai_tajimi_11_000"].disturbance)
    result = simulate_closed_loop(run, prepared.designs["lqr"])
    h = response_history(run, result, story_heights_m=prepared.story_heights_m, name="kt", controlled=True)
    # velocities are states, not differences: central differences of q agree to O((w dt)^2) ~ 1e-3
    dq = np.gradient(h.displacement_m, h.time_s, axis=0)[1:-1]
    assert np.max(np.abs(h.velocity_m_s[1:-1] - dq)) < 1e-2 * np.max(np.abs(h.velocity_m_s))
    # the actuator acts on m2 against the ground: its stroke is q2, its force the applied command
    assert np.array_equal(h.device_stroke_m[:, 0], h.displacement_m[:, 1])
    assert np.array_equal(h.device_velocity_m_s[:, 0], h.velocity_m_s[:, 1])
    assert np.array_equal(h.device_force_n, result.u) and h.n_sensors == 2
    assert np.array_equal(h.floor_masses_kg, [20.0, 10.0])
    assert np.array_equal(h.ground_acceleration_m_s2, run.disturbance[:, 0])


def test_one_writer_per_table_and_torn_lines_are_cut(tiny, tmp_path):
    _, result = tiny
    table = ResultsTable(tmp_path)
    with pytest.raises(ConfigError) as err:
        ResultsTable(tmp_path)
    assert err.value.field == "--out"
    for row in result.rows[:2]:
        table.append(row)
    table.close()
    with open(tmp_path / "results.csv", "ab") as fh:        # a crash of the machine mid-line
        fh.write(b"lqr,el_centro_1940,0.5,0.27")
    again = ResultsTable(tmp_path)
    _assert_same_table(again.rows, result.rows[:2])
    again.close()
    assert (tmp_path / "results.csv").read_bytes().endswith(b"\n")


def _wait_for_rows(path: Path, proc: subprocess.Popen, n: int) -> int:
    """Poll ``path`` until it holds ``n`` data rows; returns the count seen."""
    deadline = time.monotonic() + DEADLINE_S
    while time.monotonic() < deadline:
        if path.exists():
            rows = path.read_bytes().count(b"\n") - 1
            if rows >= n:
                return rows
        if proc.poll() is not None:
            pytest.fail(f"evaluate exited ({proc.returncode}) before writing {n} rows")
        time.sleep(0.001)
    pytest.fail(f"no {n} rows in {path} within {DEADLINE_S} s")


def _group_gone(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return True
    return False


def test_killed_halfway_then_resumed_equals_an_uninterrupted_run(tmp_path):
    study = _study(tmp_path, rate_hz=500.0, duration_s=3.0)
    path = _write(tmp_path, study)
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "structctl_ros.cli", "evaluate", str(path), "-o", str(out), "--no-progress",
           "--no-report"]
    with open(tmp_path / "killed.log", "wb") as log:
        proc = subprocess.Popen(cmd + ["--workers", "1"], cwd=tmp_path, env=_env(), start_new_session=True,
                                stdout=log, stderr=subprocess.STDOUT)
    try:
        _wait_for_rows(out / "results.csv", proc, 1)
        os.killpg(proc.pid, signal.SIGKILL)          # the CLI and its cluster's processes, mid-study
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
    deadline = time.monotonic() + 30
    while not _group_gone(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert _group_gone(proc.pid), "processes of the killed study survived"
    before = read_rows(out / "results.csv")          # whole rows only
    total = 12
    assert 1 <= len(before) < total, f"kill landed after {len(before)} of {total} runs"

    resumed = subprocess.run(cmd + ["--workers", "0", "--json"], cwd=tmp_path, env=_env(), capture_output=True,
                             text=True, timeout=DEADLINE_S)
    assert resumed.returncode == 0, resumed.stderr
    summary = json.loads(resumed.stdout)
    assert summary["skipped"] == len(before) and summary["run_now"] == total - len(before)
    final = read_rows(out / "results.csv")
    fresh = run_study(load_study(path), out_dir=tmp_path / "fresh", workers=0, progress=False, report=False)
    _assert_same_table(final, fresh.rows)
    done_keys = {(r["design"], r["record"], r["scale"]) for r in before}
    assert summary["uncontrolled_references"] == len({(r["record"], r["scale"]) for r in fresh.rows
                                                      if (r["design"], r["record"], r["scale"]) not in done_keys})

    again = run_study(load_study(path), out_dir=out, workers=0, progress=False, report=False)
    assert again.n_run == 0 and again.n_skipped == total and again.n_reference == 0


def _stop(procs) -> None:
    for proc in procs:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
    for proc in procs:
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=20)


def test_existing_scheduler_with_two_worker_processes(tiny, tmp_path, capsys):
    path, serial = tiny
    dask = str(Path(sys.executable).with_name("dask"))
    scheduler_file = tmp_path / "scheduler.json"
    procs = []

    def start(*args):
        procs.append(subprocess.Popen([dask, *args], cwd=tmp_path, env=_env(), start_new_session=True,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        return procs[-1]

    try:
        start("scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
              "--scheduler-file", str(scheduler_file))
        deadline = time.monotonic() + DEADLINE_S
        while not (scheduler_file.exists() and scheduler_file.read_text().strip().endswith("}")):
            assert time.monotonic() < deadline and procs[0].poll() is None, "scheduler did not start"
            time.sleep(0.05)
        address = json.loads(scheduler_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        workers = [start("worker", "--scheduler-file", str(scheduler_file), "--nthreads", "1", "--no-nanny",
                         "--no-dashboard", "--name", f"w{i}") for i in range(2)]
        from dask.distributed import Client

        with Client(address, timeout=60) as client:
            client.wait_for_workers(2, timeout=DEADLINE_S)
        capsys.readouterr()
        assert main(["evaluate", str(path), "-o", str(tmp_path / "remote"), "--scheduler", address,
                     "--no-progress", "--no-report", "--json"]) == 0
        summary = json.loads(capsys.readouterr().out)
        assert summary["backend"] == address and summary["workers"] == 2 and summary["run_now"] == 12
        assert summary["executor_pids"] and set(summary["executor_pids"]) <= {w.pid for w in workers}
        _assert_same_table(read_rows(Path(summary["table"])), serial.rows)
    finally:
        _stop(procs[1:])
        _stop(procs[:1])
    assert all(p.poll() is not None for p in procs)
    assert all(_group_gone(p.pid) for p in procs), "a scheduler or worker process survived"


@pytest.mark.parametrize("change, field", [
    (lambda s: s.pop("designs"), "designs"),
    (lambda s: s["designs"][1].update(name="lqr"), "designs[1].name"),
    (lambda s: s["designs"][0].update(colour="red"), "designs[0].colour"),
    (lambda s: s["designs"][0]["controller"].update(control_wieght=1.0), "designs[0].controller.control_wieght"),
    (lambda s: s["designs"][0]["controller"].update(method="h_infinity"), "designs[0].controller.method"),
    (lambda s: s["designs"][0]["controller"].update(control_weight=-1.0), "designs[0]"),
    (lambda s: s.update(records=[{"source": "el_centro_1940", "target_pga_g": -1}]), "records[0].target_pga_g"),
    (lambda s: s["synthetic"].update(n_records=0), "synthetic.n_records"),
    (lambda s: s.update(records=None, synthetic=None), "records"),
    (lambda s: s.update(scales=[0.5, 0.0]), "scales[1]"),
    (lambda s: s.update(scales=[0.5, 0.5]), "scales[1]"),
    (lambda s: s.update(scales=[]), "scales"),
    (lambda s: s.update(duration_s=-2.0), "duration_s"),
    (lambda s: s.update(story_heights_m=[3.0, 3.0, 3.0]), "story_heights_m"),
    (lambda s: s.update(scenario="missing.yaml"), "scenario"),
    (lambda s: s.update(scenario=str(REPO / "config" / "cantilever_beam_20.yaml")), "scenario.structure"),
    (lambda s: s.update(colour="red"), "colour"),
])
def test_bad_fields_are_named(tmp_path, change, field):
    study = _study(tmp_path)
    change(study)
    with pytest.raises(ConfigError) as err:
        prepare_study(parse_study(study, base_dir=tmp_path))
    assert err.value.field == field, str(err.value)


def test_cli_reports_bad_input_in_one_line(tmp_path, capsys):
    study = _study(tmp_path)
    study["scales"] = [1.0, "big"]
    assert main(["evaluate", str(_write(tmp_path, study)), "-o", str(tmp_path / "o"), "--workers", "0"]) == 2
    assert "'scales[1]'" in capsys.readouterr().err
    study["scales"] = [1.0]
    assert main(["evaluate", str(_write(tmp_path, study)), "-o", str(tmp_path / "o"), "--workers", "-1"]) == 2
    assert "'--workers'" in capsys.readouterr().err
    assert not (tmp_path / "o" / "results.csv").exists()


def test_example_study_parses():
    study = load_study(REPO / "config" / "study_two_mass.yaml")
    assert [d.name for d in study.designs] == ["lqr_r1e-3", "lqr_r1e-1"] and study.scales == (0.5, 1.0)
    assert len(study.records) + sum(s.n_records for s in study.synthetic) == 3
    assert np.isfinite(study.duration_s) and set(CRITERIA_NAMES) <= set(COLUMNS)
