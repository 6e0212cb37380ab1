"""SIGTERM / SIGHUP to ``structctl run`` (issue "Command authority ..."): every process it
started is stopped, and the summary and trace of what ran are written, marked aborted. Before,
SIGTERM left all four nodes running and commanding, with no summary."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from _node_helpers import REPO, node_env

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def _alive_for(run_dir) -> list[str]:
    """Command lines of live processes that belong to this run (their params file is in it)."""
    out = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            cmd = open(f"/proc/{pid}/cmdline", "rb").read().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if str(run_dir) in cmd and "structctl_ros.nodes" in cmd:
            out.append(cmd)
    return out


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_signal_stops_the_suite_and_reports_what_ran(tmp_path, ros_domain, sig):
    run_dir = tmp_path / "run"
    out, err = open(tmp_path / "out.json", "wb"), open(tmp_path / "err.log", "wb")
    proc = subprocess.Popen([sys.executable, "-m", "structctl_ros.cli", "run", str(REPO / "config/two_mass.yaml"),
                             "--run-dir", str(run_dir), "--json"], stdout=out, stderr=err, env=node_env(),
                            cwd=REPO, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        plant_log = run_dir / "plant_sim.log"
        while time.monotonic() < deadline and proc.poll() is None:
            if plant_log.exists() and "starting" in plant_log.read_text(errors="replace"):
                break
            time.sleep(0.05)
        assert proc.poll() is None, (tmp_path / "err.log").read_text()
        proc.send_signal(sig)   # to structctl alone, as a service manager or a closed terminal does
        code = proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        out.close()
        err.close()
    summary = json.loads((tmp_path / "out.json").read_text())
    assert code == 1
    assert summary["aborted"] == signal.Signals(sig).name, summary
    assert not summary["healthy"] and f"aborted by {signal.Signals(sig).name}" in summary["problems"]
    assert summary["samples_run"] >= 1 and "response" in summary, summary
    assert _alive_for(run_dir) == []
    for node in ("plant_sim", "controller", "estimator", "supervisor"):
        assert (run_dir / f"{node}.json").exists(), node
