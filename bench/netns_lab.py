"""Three network namespaces for multi-host runs on one machine: plant <-> relay <-> suite.

::

    <prefix>p (plant)            <prefix>f (relay)               <prefix>s (suite)
    vp0 10.N.M.1/24 ==veth== vf0   bench.lossy_forwarder   vf1 ==veth== vs0 10.N.M.2/24

The relay namespace has no address and no forwarding: every frame between the two sides
passes through ``bench.lossy_forwarder`` (a user-space bridge, both sides in one /24). The
veth pairs are created directly inside the namespaces (never in the caller's), the /24 is
a 10.x subnet that exists only on them, IPv6 is off in all three, and :meth:`NetnsLab.close`
kills what runs in them and deletes them (the class is a context manager; use it with
``with`` or ``try/finally``). ``<prefix>`` is ``sctl<creator pid>x<3 hex digits>``: a new lab
first deletes the labs whose creator is gone (:func:`remove_orphans`, e.g. after a SIGKILL).
Needs root (CAP_SYS_ADMIN + CAP_NET_ADMIN) and ``ip``.
"""
from __future__ import annotations

import os
import random
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PLANT, RELAY, SUITE = "p", "f", "s"
NAME_RE = re.compile(r"^sctl(\d+)x[0-9a-f]{3}[pfs]$")   # sctl<creator pid>x<tag><side>


class LabError(RuntimeError):
    """The namespaces could not be set up (no root, no ``ip``, no netns support)."""


def unavailable_reason() -> str | None:
    """Why namespaces cannot be made here (None: they can)."""
    if not sys.platform.startswith("linux"):
        return "network namespaces need Linux"
    if os.geteuid() != 0:
        return "creating network namespaces needs root (run as root to test multi-host)"
    if shutil.which("ip") is None:
        return "the 'ip' tool (iproute2) is not installed"
    return None


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    proc = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)
    if check and proc.returncode != 0:
        raise LabError(f"ip {' '.join(args)}: {proc.stderr.strip() or proc.returncode}")
    return proc


def remove_orphans() -> list[str]:
    """Delete the namespaces of labs whose creating process is gone (killed before its
    ``close``), with what still runs in them; returns their names."""
    proc = _ip("netns", "list", check=False)
    gone = []
    for line in proc.stdout.splitlines():
        name = line.split()[0] if line.split() else ""
        match = NAME_RE.match(name)
        if match is None:
            continue
        try:
            os.kill(int(match.group(1)), 0)
            continue                    # its creator still runs: not an orphan
        except ProcessLookupError:
            pass
        except PermissionError:
            continue
        NetnsLab._kill_inside(name)
        _ip("netns", "del", name, check=False)
        gone.append(name)
    return gone


class NetnsLab:
    """The three namespaces, named ``<prefix>p``, ``<prefix>f``, ``<prefix>s``.

    ``addr(PLANT)`` / ``addr(SUITE)``: the two IPv4 addresses; ``exec_prefix(ns)``: the
    command prefix that runs a program in namespace ``ns``; ``relay(...)``: start the
    lossy forwarder between the two veths of the relay namespace.
    """

    def __init__(self, *, multicast_route: bool = True) -> None:
        reason = unavailable_reason()
        if reason:
            raise LabError(reason)
        remove_orphans()
        self.prefix = f"sctl{os.getpid()}x{random.randrange(16 ** 3):03x}"
        rnd = random.Random(f"{self.prefix}")
        self.subnet = f"10.{rnd.randrange(200, 250)}.{rnd.randrange(1, 255)}"
        self.ns = {k: f"{self.prefix}{k}" for k in (PLANT, RELAY, SUITE)}
        self._relay: subprocess.Popen | None = None
        self._relay_log = None
        self._created: list[str] = []
        try:
            self._create(multicast_route)
        except BaseException:
            self.close()
            raise

    # ---- set-up / tear-down ------------------------------------------------------------
    def _create(self, multicast_route: bool) -> None:
        for ns in self.ns.values():
            _ip("netns", "add", ns)
            self._created.append(ns)
            _ip("-n", ns, "link", "set", "lo", "up")
            self._sysctl(ns, "net.ipv6.conf.all.disable_ipv6=1")
            self._sysctl(ns, "net.ipv6.conf.default.disable_ipv6=1")
        relay = self.ns[RELAY]
        self._sysctl(relay, "net.ipv4.ip_forward=0")
        for side, (end, mid) in ((PLANT, ("vp0", "vf0")), (SUITE, ("vs0", "vf1"))):
            ns = self.ns[side]
            _ip("-n", ns, "link", "add", end, "type", "veth", "peer", "name", mid, "netns", relay)
            _ip("-n", ns, "addr", "add", f"{self.addr(side)}/24", "dev", end)
            _ip("-n", ns, "link", "set", end, "up")
            _ip("-n", relay, "link", "set", mid, "up")
            if multicast_route:
                _ip("-n", ns, "route", "add", "224.0.0.0/4", "dev", end)

    @staticmethod
    def _sysctl(ns: str, setting: str) -> None:
        subprocess.run(["ip", "netns", "exec", ns, "sysctl", "-q", "-w", setting],
                       capture_output=True, timeout=30)

    def close(self) -> None:
        """Stop the relay, kill every process left in the namespaces, delete them."""
        self.stop_relay()
        for ns in self._created:
            self._kill_inside(ns)
        for ns in reversed(self._created):
            _ip("netns", "del", ns, check=False)
        self._created.clear()

    @staticmethod
    def _kill_inside(ns: str) -> None:
        """SIGKILL the processes in ``ns`` (all started by this lab's user, inside its own
        namespaces), by pid."""
        proc = _ip("netns", "pids", ns, check=False)
        for pid in (int(p) for p in proc.stdout.split() if p.strip().isdigit()):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass

    def __enter__(self) -> "NetnsLab":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- addressing / running ----------------------------------------------------------
    def addr(self, side: str) -> str:
        """IPv4 address of the plant (``PLANT``) or the suite (``SUITE``) namespace."""
        return f"{self.subnet}.{1 if side == PLANT else 2}"

    def exec_prefix(self, side: str) -> list[str]:
        return ["ip", "netns", "exec", self.ns[side]]

    def relay(self, log_dir: Path, *, loss: float = 0.0, delay_ms: float = 0.0, jitter_ms: float = 0.0,
              seed: int = 0, block_multicast: bool = False, cut_file: Path | None = None,
              realtime_priority: int = 0, timeout_s: float = 30.0) -> Path:
        """(Re)start the forwarder; returns its stats file (it exists once the relay is up)."""
        self.stop_relay()
        log_dir = Path(log_dir)
        stats = log_dir / "relay_stats.json"
        stats.unlink(missing_ok=True)
        cmd = [*self.exec_prefix(RELAY), sys.executable, "-m", "bench.lossy_forwarder",
               "--a", "vf0", "--b", "vf1", "--loss", str(loss), "--delay-ms", str(delay_ms),
               "--jitter-ms", str(jitter_ms), "--seed", str(seed), "--stats-file", str(stats)]
        if block_multicast:
            cmd.append("--block-multicast")
        if realtime_priority:
            cmd += ["--realtime-priority", str(realtime_priority)]
        if cut_file is not None:
            cmd += ["--cut-file", str(cut_file)]
        self._relay_log = open(log_dir / "relay.log", "wb")  # noqa: SIM115 - closed in stop_relay
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
        self._relay = subprocess.Popen(cmd, stdout=self._relay_log, stderr=subprocess.STDOUT, env=env,
                                       cwd=REPO, start_new_session=True)
        end = time.monotonic() + timeout_s
        while not stats.exists():
            if self._relay.poll() is not None or time.monotonic() > end:
                log = (log_dir / "relay.log").read_text(errors="replace")
                self.stop_relay()
                raise LabError(f"the forwarder did not start: {log}")
            time.sleep(0.02)
        return stats

    def stop_relay(self) -> None:
        """SIGTERM the forwarder (it writes its final stats), SIGKILL after 5 s."""
        if self._relay is None:
            return
        if self._relay.poll() is None:
            self._relay.send_signal(signal.SIGTERM)
            try:
                self._relay.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self._relay.kill()
                self._relay.wait(timeout=5.0)
        self._relay = None
        if self._relay_log is not None:
            self._relay_log.close()
            self._relay_log = None

    def reachable(self, *, timeout_s: float = 5.0) -> bool:
        """A UDP datagram from the plant namespace reaches the suite namespace (through
        the relay when it runs) within ``timeout_s``."""
        port = random.randrange(20000, 30000)
        listen = ("import socket, sys\n"
                  "s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)\n"
                  f"s.bind(('{self.addr(SUITE)}', {port})); s.settimeout({timeout_s})\n"
                  "print('ready', flush=True)\n"
                  "try:\n    s.recv(64); print('ok')\nexcept OSError:\n    print('none')\n")
        server = subprocess.Popen([*self.exec_prefix(SUITE), sys.executable, "-c", listen],
                                  stdout=subprocess.PIPE, text=True)
        try:
            server.stdout.readline()
            send = ("import socket, time\n"
                    "s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)\n"
                    f"for _ in range({int(timeout_s * 10)}):\n"
                    f"    s.sendto(b'x', ('{self.addr(SUITE)}', {port})); time.sleep(0.1)\n")
            client = subprocess.Popen([*self.exec_prefix(PLANT), sys.executable, "-c", send])
            try:
                out = server.communicate(timeout=timeout_s + 10)[0]
            finally:
                client.kill()
                client.wait()
            return out.strip().endswith("ok")
        finally:
            if server.poll() is None:
                server.kill()
            server.wait()
