"""Stale Fast DDS shared-memory files: only those whose lock nobody holds are removed."""
from __future__ import annotations

import subprocess
import sys

from structctl_ros.nodes.dds_shm import remove_zombie_shm

HOLD = """
import fcntl, sys
fd = open(sys.argv[1], "ab")
fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
print("locked", flush=True)
sys.stdin.read()
"""


def _touch(d, *names):
    for name in names:
        (d / name).write_bytes(b"x")


def test_removes_dead_owners_files_and_keeps_live_ones(tmp_path):
    dead, live = "fastdds_0123456789abcdef", "fastdds_fedcba9876543210"
    _touch(tmp_path, dead, dead + "_el", live, live + "_el",
           "fastdds_port7411", "fastdds_port7411_el", "sem.fastdds_port7411_mutex",
           "fastdds_port7413", "fastdds_port7413_sl", "sem.fastdds_port7413_mutex", "unrelated_file")
    holders = [subprocess.Popen([sys.executable, "-c", HOLD, str(tmp_path / name)], stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE, text=True)
               for name in (live + "_el", "fastdds_port7413_sl")]
    try:
        for h in holders:
            assert h.stdout.readline().strip() == "locked"
        assert remove_zombie_shm(tmp_path) == 5
        assert sorted(p.name for p in tmp_path.iterdir()) == sorted([
            live, live + "_el", "fastdds_port7413", "fastdds_port7413_sl", "sem.fastdds_port7413_mutex",
            "unrelated_file"])
    finally:
        for h in holders:
            h.communicate("")
    # the owners are gone now: their files go too
    assert remove_zombie_shm(tmp_path) == 5
    assert [p.name for p in tmp_path.iterdir()] == ["unrelated_file"]


def test_missing_directory_is_nothing_to_do(tmp_path):
    assert remove_zombie_shm(tmp_path / "absent") == 0


def test_cli_shm_clean(tmp_path, capsys):
    from structctl_ros.cli import main

    _touch(tmp_path, "fastdds_0123456789abcdef", "fastdds_0123456789abcdef_el")
    assert main(["shm", "clean", "--dir", str(tmp_path)]) == 0
    assert "removed 2 file(s)" in capsys.readouterr().out
    assert list(tmp_path.iterdir()) == []
