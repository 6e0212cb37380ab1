"""``structctl bag rerun``: a recorded run through a new design, offline, no ROS runtime.

The synthetic bag is the offline closed loop (``simulate_closed_loop``) serialized with
the live nodes' conventions (``applied`` u_{k-1} then ``sensors`` y_k at stamp t_k, then
``estimate`` and ``command`` u_k with the same stamp), written with ``BagWriter``.
"""
from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState

from structctl_ros.bag.rerun import OPEN_LOOP_NOTE, RerunTopics, rerun
from structctl_ros.bag.writer import BagWriter
from structctl_ros.cli import main as structctl
from structctl_ros.core.control.from_scenario import design_for_scenario as design_for
from structctl_ros.core.sim.closed_loop import simulate_closed_loop
from structctl_ros.core.scenario import load_scenario
from structctl_ros.core.control.artifact import save_design
from structctl_ros.bag.errors import BagError
from structctl_ros.nodes.codecs import JointStateEncoder
from structctl_ros.nodes.stamps import sample_stamp_ns

from _paths import REPO

N_STEPS = 1500            # 1.5 s of two_mass at 1 kHz (impulse at 0.1 s)
T0_NS = 1_760_000_000_000_000_000
TYPE = "sensor_msgs/msg/JointState"
N_LIVE = 500              # samples of the live run (0.5 s at 1 kHz)


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    scenario = load_scenario(REPO / "config/two_mass.yaml")
    design = design_for(scenario)
    ref = simulate_closed_loop(scenario, design, n_steps=N_STEPS)
    return scenario, design, ref


def write_bag(path: Path, scenario, design, ref, *, ns: str = "/sc",
              skip_topics: tuple[str, ...] = (), drop_applied: tuple[int, ...] = ()) -> Path:
    names_u = [a.name for a in scenario.actuators]
    names_y = [s.name for s in scenario.sensors]
    enc = {"applied": JointStateEncoder(names_u, field="effort"),
           "sensors": JointStateEncoder(names_y, field="position"),
           "estimate": JointStateEncoder(list(design.state_names), field="position"),
           "command": JointStateEncoder(names_u, field="effort")}
    writer = BagWriter(path)
    for topic in enc:
        if topic not in skip_topics:
            writer.add_topic(f"{ns}/{topic}", TYPE)
    u_prev = np.zeros(len(names_u))
    for k in range(ref.t_s.size):
        stamp = sample_stamp_ns(k, scenario.dt_s)
        values = {"applied": u_prev, "sensors": ref.y[k], "estimate": ref.xhat[k],
                  "command": ref.u[k]}
        for j, (topic, e) in enumerate(enc.items()):
            if topic in skip_topics or (topic == "applied" and k in drop_applied):
                continue
            data = e.encode(stamp, values[topic])
            msg = deserialize_message(data, JointState)
            assert len(getattr(msg, e.field)) == len(msg.name)  # sizes exact
            writer.write(f"{ns}/{topic}", data,
                         log_time_ns=T0_NS + stamp + 1000 * j)
        u_prev = ref.u[k]
    writer.close()
    return path


@pytest.fixture(scope="module")
def bag(case, tmp_path_factory):
    return write_bag(tmp_path_factory.mktemp("rerun") / "run", *case)


def test_same_design_reproduces_recorded_commands(case, bag):
    scenario, design, ref = case
    result = rerun(bag, design)
    assert result.u_new.shape == ref.u.shape
    assert bool(np.all(result.matched))
    assert np.max(np.abs(ref.u)) > 1.0                    # the controller really acted
    assert result.max_abs_diff <= 1e-9
    np.testing.assert_array_equal(result.u_recorded, ref.u)
    np.testing.assert_allclose(result.t_s - result.t_s[0], ref.t_s, atol=1e-12)
    assert all(v == 0 for v in result.unmatched.values()), result.unmatched
    assert result.topics == {"sensors": "/sc/sensors", "applied": "/sc/applied",
                             "command": "/sc/command"}
    (a,) = result.actuators
    assert a.name == "u1" and a.correlation > 1 - 1e-12
    assert a.rms_new == pytest.approx(float(np.sqrt(np.mean(ref.u[:, 0] ** 2))), rel=1e-12)
    assert result.note == OPEN_LOOP_NOTE and "not re-simulated" in result.note
    with pytest.raises(Exception):
        result.u_new[0, 0] = 1.0                          # frozen arrays


def test_other_design_gives_a_different_command(case, bag):
    scenario, design, ref = case
    other = design_for(scenario, control_weight=1.0)      # 1000x the config's weight
    result = rerun(bag, other)
    (a,) = result.actuators
    assert a.max_abs_diff > 0.1 * np.max(np.abs(ref.u))
    assert a.rms_new < 0.5 * a.rms_recorded               # cheaper control -> smaller force
    # the new command is open loop on the recorded data: it still reacts to the impulse
    assert a.rms_new > 0 and np.isfinite(a.correlation)


def test_unpaired_samples_are_counted_and_skipped(case, tmp_path):
    scenario, design, ref = case
    path = write_bag(tmp_path / "gappy", scenario, design, ref, drop_applied=(7, 8, 9))
    result = rerun(path, design)
    assert result.unmatched["sensors_without_applied"] == 3
    assert result.unmatched["recorded_without_new"] == 3
    assert result.u_new.shape == (N_STEPS - 3, 1)
    assert 7 not in set(np.round((result.t_s - result.t_s[0]) / scenario.dt_s).astype(int))


def test_topic_resolution(case, bag):
    _, design, _ = case
    exact = rerun(bag, design, topics={"sensors": "/sc/sensors"})
    assert exact.max_abs_diff <= 1e-9
    with pytest.raises(BagError, match="'/sensors'.*/sc/sensors"):
        rerun(bag, design, topics=RerunTopics(sensors="/sensors"))


def test_cli_writes_csv_png_and_json(case, bag, tmp_path, capsys):
    scenario, design, ref = case
    design_path = save_design(design, tmp_path / "design.json")
    out = tmp_path / "out"
    assert structctl(["bag", "rerun", str(bag), "--design", str(design_path), "-o", str(out),
                      "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["samples"] == N_STEPS and doc["matched"] == N_STEPS
    assert doc["max_abs_diff"] <= 1e-9 and "not re-simulated" in doc["note"]
    (row,) = doc["actuators"]
    assert row["name"] == "u1" and row["max_abs_diff"] <= 1e-9
    assert row["rms_recorded"] == pytest.approx(row["rms_new"], rel=1e-12)
    with open(out / "rerun.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["t_s", "recorded.u1", "new.u1"]
    table = np.array(rows[1:], dtype=float)
    assert table.shape == (N_STEPS, 3)
    np.testing.assert_array_equal(table[:, 1], ref.u[:, 0])
    assert np.max(np.abs(table[:, 2] - ref.u[:, 0])) <= 1e-9
    assert (out / "rerun.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    other_path = save_design(design_for(scenario, control_weight=1.0), tmp_path / "other.json")
    assert structctl(["bag", "rerun", str(bag), "--design", str(other_path), "-o", str(out),
                      "--config", str(REPO / "config/two_mass.yaml")]) == 0
    text = capsys.readouterr().out
    assert "RMS recorded" in text and "max |diff|" in text and "not re-simulated" in text


def test_rerun_uses_no_ros_runtime(case, bag, tmp_path):
    design_path = save_design(case[1], tmp_path / "design.json")
    code = ("import sys; from structctl_ros.bag.rerun import rerun, write_csv, write_plot; "
            "from structctl_ros.core.control.artifact import load_design; "
            f"r = rerun({str(bag)!r}, load_design({str(design_path)!r})); "
            f"write_plot(r, {str(tmp_path / 'p.png')!r}); "
            "assert r.max_abs_diff <= 1e-9; "
            "assert not any(m == 'rclpy' or m.startswith('rclpy.') for m in sys.modules), 'rclpy'")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=dict(os.environ, PYTHONPATH=str(REPO)), timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]


def test_missing_sensors_topic_is_exit_2_one_line(case, tmp_path, capsys):
    scenario, design, ref = case
    path = write_bag(tmp_path / "nosensors", scenario, design, ref, skip_topics=("sensors",))
    design_path = save_design(design, tmp_path / "design.json")
    assert structctl(["bag", "rerun", str(path), "--design", str(design_path),
                      "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert "'sensors'" in err and "/sc/command" in err
    assert not (tmp_path / "o" / "rerun.csv").exists()


def test_live_lockstep_bag_reruns_exactly(tmp_path, ros_domain):
    """``structctl run --lockstep --bag``: rerun with the run's own design reproduces it."""
    from structctl_ros.suite.processes import load_trace
    from structctl_ros.core.control.artifact import load_design

    run_dir, cwd = tmp_path / "run", tmp_path / "cwd"
    cwd.mkdir()
    env = dict(os.environ, AMENT_PREFIX_PATH=os.environ.get("AMENT_PREFIX_PATH", sys.prefix),
               PYTHONPATH=str(REPO))
    proc = subprocess.run(
        [sys.executable, "-m", "structctl_ros.cli", "run", str(REPO / "config/two_mass.yaml"),
         "--lockstep", "--duration", str(N_LIVE / 1000), "--run-dir", str(run_dir),
         "--bag", str(tmp_path / "bag"), "--json"],
        capture_output=True, text=True, timeout=240, env=env, cwd=cwd)
    assert proc.returncode == 0, proc.stderr[-2000:]
    bag = tmp_path / "bag"
    assert (bag / "metadata.yaml").is_file(), "the recorder did not write the bag into --bag DIR"
    assert not (cwd / "bags").exists()
    design = load_design(run_dir / "design.json")
    result = rerun(bag, design)
    # nothing lost: every sample 0..N-1 of the run is in the bag, each one paired
    k = np.round(result.stamps_ns / (design.dt_s * 1e9)).astype(int)
    assert np.array_equal(k, np.arange(N_LIVE)), (
        f"live bag has samples {k[:3]}..{k[-3:]} of 0..{N_LIVE - 1} ({result.unmatched})")
    assert all(v == 0 for v in result.unmatched.values()), result.unmatched
    assert bool(np.all(result.matched))
    # the rerun answers exactly like the live controller: recorded commands and plant trace
    assert np.max(np.abs(result.u_recorded)) > 0
    assert result.max_abs_diff <= 1e-9
    u_live = load_trace(run_dir)["u"]
    assert u_live.shape == result.u_new.shape and np.max(np.abs(u_live)) > 0
    np.testing.assert_array_equal(result.u_recorded, u_live)
    assert np.max(np.abs(result.u_new - u_live)) <= 1e-9
