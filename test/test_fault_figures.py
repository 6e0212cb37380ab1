"""The drill figures (``structctl_ros.suite.drills``) computed from recorded samples, without ROS.

``safe_command`` must count the plant's command timeout from the last command the plant
applied, also when the probe missed that command (in flight at a SIGKILL)."""
from __future__ import annotations

from structctl_ros.core.errors import SimulationError
from structctl_ros.suite.drills import safe_command

DT_S = 0.001
NS = 1_000_000_000


class RecordedProbe:
    """The probe's query interface over fixed samples."""

    def __init__(self, applied: dict[int, float], commands: dict[int, float]) -> None:
        # applied of stamp k carries u_{k-1}
        self.samples = {"applied": [(0.0, int((j + 1) * DT_S * NS), (u,)) for j, u in sorted(applied.items())],
                        "command": [(0.0, int(k * DT_S * NS), (u,)) for k, u in sorted(commands.items())]}

    def k(self, stamp_ns: int) -> int:
        return int(round(stamp_ns / (DT_S * NS)))

    def wait(self, cond, what, timeout_s=0.0):
        value = cond()
        if not value:
            raise SimulationError(f"{what} never came")   # as Probe.wait
        return value


def _zoh(commands: dict[int, float], n: int, timeout_periods: int) -> dict[int, float]:
    """The plant's held force u_j: the latest command at or before j, zero once it is older
    than ``timeout_periods`` samples (plant_sim's rule)."""
    held, last = {}, None
    for j in range(n):
        if j in commands:
            last = j
        held[j] = 0.0 if last is None or j - last > timeout_periods else commands[last]
    return held


def test_counts_from_the_last_command_the_probe_saw():
    commands = {k: 1.0 + 0.1 * k for k in range(10)}
    fig = safe_command(RecordedProbe(_zoh(commands, 30, 5), commands), 9)
    assert fig == {"safe_applied": True, "safe_after_periods": 6, "plant_ahead_of_probe": 0}


def test_counts_from_a_command_the_plant_applied_and_the_probe_missed():
    plant_got = {k: 1.0 + 0.1 * k for k in range(11)}     # sample 10 answered, then SIGKILL
    probe_saw = {k: v for k, v in plant_got.items() if k < 10}
    fig = safe_command(RecordedProbe(_zoh(plant_got, 30, 5), probe_saw), 9)
    assert fig == {"safe_applied": True, "safe_after_periods": 6, "plant_ahead_of_probe": 1}


def test_a_late_zero_is_reported_late():
    commands = {k: 1.0 + 0.1 * k for k in range(10)}
    fig = safe_command(RecordedProbe(_zoh(commands, 30, 8), commands), 9)
    assert fig["safe_after_periods"] == 9 and fig["plant_ahead_of_probe"] == 0
