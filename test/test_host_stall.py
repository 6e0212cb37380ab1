"""A stall of the host is not a failure of the controller (real-time plant simulator).

When the machine does not run the simulator for a while (a stopped VM, a page-fault storm),
its overdue ticks used to run back to back: the controller, event driven on the sensors, had
no wall time to answer them, and the plant counted the host's stall as command timeouts
(seen on CI: one 56 ms stall of the demo gave 7 command timeouts and an unhealthy run). Now
a tick more than ``slip_after_periods`` late re-anchors the deadlines (``slips``,
``slipped_s``). The drill stops the *plant* (SIGSTOP: the host stalling the simulator)
for many command timeouts' worth of wall time: with the slip no command times out and the
slipped time covers the stop; with ``slip_after_periods = 0`` (always catch up) the same
stop gives command timeouts, the burst the slip removes.
"""
from __future__ import annotations

import signal
import time

import pytest

from _paths import REPO
from structctl_ros.nodes.timing import PeriodicSchedule
from structctl_ros.suite.drills import Drill

CONFIG = REPO / "config" / "two_mass.yaml"
WALL_PERIOD_S = 0.05
TIMEOUT_PERIODS = 5
#: the injected host stall: four command timeouts' worth of wall time
STALL_S = 4 * TIMEOUT_PERIODS * WALL_PERIOD_S


# ---- the schedule, without ROS -------------------------------------------------------
def test_short_lateness_is_caught_up_on_the_grid():
    s = PeriodicSchedule(100, 1000, slip_after_ns=250)
    assert s.advance(1000) == 0 and s.next_ns == 1100
    assert s.advance(1340) == 240 and s.next_ns == 1200   # 2.4 periods late: catch up
    assert s.advance(1345) == 145 and s.next_ns == 1300
    assert s.slips == 0 and s.slipped_ns == 0


def test_a_stall_re_anchors_the_grid_at_the_late_tick():
    s = PeriodicSchedule(100, 1000, slip_after_ns=250)
    s.advance(1000)
    assert s.advance(1900) == 800 and s.next_ns == 2000   # the next tick a whole period later
    assert s.slips == 1 and s.slipped_ns == 800
    assert s.advance(2000) == 0 and s.next_ns == 2100


def test_without_a_slip_rule_every_overdue_tick_follows_at_once():
    s = PeriodicSchedule(100, 1000)
    s.advance(1000)
    assert s.advance(1900) == 800
    # the 8 overdue deadlines are all in the past: each tick runs at once
    assert [s.advance(1900) for _ in range(8)] == [700, 600, 500, 400, 300, 200, 100, 0]
    assert s.slips == 0 and s.next_ns == 2000


# ---- the live suite ------------------------------------------------------------------
def _drill(tmp_path, slip_after_periods: int) -> Drill:
    return Drill(CONFIG, tmp_path / "run", wall_period_s=WALL_PERIOD_S,
                 command_timeout_periods=TIMEOUT_PERIODS,
                 # the supervisor must not act on the stopped plant: only the plant's counts matter
                 stale_after_periods=10_000.0,
                 node_params={"supervisor": {"heartbeat_timeout_s": 60.0, "service_timeout_s": 60.0},
                              "plant_sim": {"diagnostics_period_s": 2 * WALL_PERIOD_S,
                                            "slip_after_periods": slip_after_periods}}).start()


def _stall_plant(drill: Drill) -> dict:
    """Stop the plant's process for STALL_S, continue it, and return its counts before
    the stop and 20 samples after it (from its diagnostics)."""
    p = drill.probe
    drill.wait_running(min_k=20)
    before = p.wait(lambda: (d := p.diag("plant_sim")) and "slips" in d and d, "the plant's diagnostics")
    t0 = drill.signal("plant_sim", signal.SIGSTOP)
    time.sleep(STALL_S)   # the injected fault's length, not a wait for an outcome
    t1 = drill.signal("plant_sim", signal.SIGCONT)
    k_stop = int(before["samples"])
    after = p.wait(lambda: (d := p.diag("plant_sim")) and int(d["samples"]) >= k_stop + 40 and d,
                   "20 samples after the stall")
    return {"stopped_s": t1 - t0, "timeouts_before": int(before["command_timeouts"]),
            "timeouts_after": int(after["command_timeouts"]), "slips_before": int(before["slips"]),
            "slips_after": int(after["slips"]), "slipped_s": float(after["slipped_s"])}


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize("slip_after_periods", [2, 0], ids=["slip", "catch_up"])
def test_a_host_stall_of_the_simulator(tmp_path, ros_domain, slip_after_periods):
    drill = _drill(tmp_path, slip_after_periods)
    try:
        fig = _stall_plant(drill)
    finally:
        drill.close()
    print(f"\nhost stall, slip_after_periods {slip_after_periods}: {fig}")
    timeouts = fig["timeouts_after"] - fig["timeouts_before"]
    if slip_after_periods:
        assert fig["slips_after"] > fig["slips_before"], fig
        # the grid moved by the stop (less the slip threshold it waited before slipping)
        assert fig["slipped_s"] >= fig["stopped_s"] - 2 * (slip_after_periods + 1) * WALL_PERIOD_S, fig
        assert timeouts == 0, fig   # no command timed out
    else:
        # overdue ticks back to back, no command taken between them: ages 1, 2, ... past the timeout
        assert fig["slips_after"] == 0 and timeouts >= 1, fig
