"""A user-space Ethernet relay between two interfaces that drops, delays and cuts.

This kernel has no ``netem`` qdisc, so loss and delay between two network namespaces
come from this relay. It runs in a third namespace (``bench.netns_lab``) that holds one
end of each of two veth pairs and has *no IP address and no forwarding*: the kernel there
cannot route or bridge anything, so the only path between the two sides is this process.
It opens one ``AF_PACKET`` socket per interface and copies every frame received on one to
the other (a user-space bridge: ARP, unicast and multicast all pass; both sides share one
IPv4 subnet), after applying, per frame and in this order:

``cut``
    while the cut file exists (``--cut-file``; or between two ``SIGUSR1``), every frame
    is dropped in both directions: a pulled cable (ARP included).
``--block-multicast``
    IPv4 multicast frames (224.0.0.0/4) are dropped: a network without multicast, as on
    Wi-Fi, VPNs and clouds.
``--loss P``
    every IPv4 frame is dropped with probability ``P`` (independent, Bernoulli; one draw
    per IPv4 frame from ``random.Random(--seed)``; ARP is never dropped by loss).
``--delay-ms D`` (``--jitter-ms J``)
    the frame is sent ``D`` (+ uniform ``[0, J)``) ms after it arrived.

Frames a socket sees going *out* (its own transmissions) are ignored. veth offloads the
UDP checksum (a captured frame carries only a partial sum), so the relay sets the UDP
checksum of IPv4 first fragments to 0 (RFC 768: "no checksum"); without that the receiving
kernel drops every relayed datagram.

Counters (per direction ``a_to_b`` / ``b_to_a``: ``frames``, ``forwarded``,
``dropped_loss``, ``dropped_cut``, ``dropped_multicast``, ``kernel_drops`` -- frames the
socket buffer lost, i.e. loss the relay did not choose), the cut intervals (``cuts``:
``[start, end]`` in ``time.monotonic()`` seconds, the clock of the plant's wall stamps) and
the frames dropped by loss (``loss_log``: ``[t, 0 (a->b) | 1 (b->a), UDP source port,
destination port]``, the first 20000) go to ``--stats-file`` (JSON) every second and on
exit (SIGINT / SIGTERM, or after ``--max-runtime-s``).

    ip netns exec FWD python -m bench.lossy_forwarder --a vf0 --b vf1 --loss 0.02 \
        --seed 1 --cut-file /tmp/cut --stats-file /tmp/fwd.json
"""
from __future__ import annotations

import argparse
import heapq
import json
import os
import random
import select
import signal
import socket
import struct
import sys
import time
from dataclasses import dataclass
from pathlib import Path

ETH_P_ALL = 0x0003
ETH_P_IP = 0x0800
SOL_PACKET = 263
PACKET_STATISTICS = 6
PACKET_OUTGOING = 4
IPPROTO_UDP = 17
RCVBUF_BYTES = 8 << 20
MAX_FRAME = 65536 + 64
CUT_CHECK_S = 0.001          # the cut file is looked at no more often than this
STATS_PERIOD_S = 1.0
MAX_LOGGED_DROPS = 20000     # loss drops listed in the stats (time, direction, UDP ports)


@dataclass
class Direction:
    """Counters of one direction of the relay."""

    frames: int = 0
    forwarded: int = 0
    dropped_loss: int = 0
    dropped_cut: int = 0
    dropped_multicast: int = 0
    kernel_drops: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass(frozen=True)
class Impairment:
    """What the relay does to frames: ``loss`` probability in [0, 1), ``delay_s`` and
    ``jitter_s`` >= 0, ``block_multicast``."""

    loss: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0
    block_multicast: bool = False

    def __post_init__(self) -> None:
        if not 0.0 <= self.loss < 1.0:
            raise ValueError(f"loss: expected a probability in [0, 1), got {self.loss}")
        if self.delay_s < 0 or self.jitter_s < 0:
            raise ValueError(f"delay/jitter: expected >= 0 s, got {self.delay_s}, {self.jitter_s}")


def is_ipv4(frame: bytes) -> bool:
    return len(frame) >= 34 and frame[12:14] == b"\x08\x00"


def is_ipv4_multicast(frame: bytes) -> bool:
    """IPv4 with a destination in 224.0.0.0/4 (frame: Ethernet II, no VLAN tag)."""
    return is_ipv4(frame) and 224 <= frame[30] <= 239


def udp_ports(frame: bytes) -> tuple[int, int]:
    """(source, destination) UDP port of an IPv4 first fragment; (0, 0) otherwise."""
    if not is_ipv4(frame) or frame[23] != IPPROTO_UDP or struct.unpack_from("!H", frame, 20)[0] & 0x1FFF:
        return 0, 0
    at = 14 + (frame[14] & 0x0F) * 4
    return struct.unpack_from("!HH", frame, at) if len(frame) >= at + 4 else (0, 0)


def clear_udp_checksum(frame: bytes) -> bytes:
    """``frame`` with the UDP checksum zeroed if it is the first fragment of an IPv4 UDP
    datagram (unchanged otherwise)."""
    if not is_ipv4(frame) or frame[23] != IPPROTO_UDP:
        return frame
    frag = struct.unpack_from("!H", frame, 20)[0]
    if frag & 0x1FFF:               # a later fragment: no UDP header in it
        return frame
    ihl = (frame[14] & 0x0F) * 4
    at = 14 + ihl + 6
    if len(frame) < at + 2 or frame[at:at + 2] == b"\x00\x00":
        return frame
    return frame[:at] + b"\x00\x00" + frame[at + 2:]


class Relay:
    """The two-socket relay; :meth:`run` until :meth:`stop` or ``max_runtime_s``."""

    def __init__(self, iface_a: str, iface_b: str, impairment: Impairment, *, seed: int,
                 cut_file: Path | None = None, stats_file: Path | None = None) -> None:
        self.names = (iface_a, iface_b)
        self.imp = impairment
        self.rng = random.Random(seed)
        self.cut_file = cut_file
        self.stats_file = stats_file
        self.socks = [self._open(iface_a), self._open(iface_b)]
        self.dirs = (Direction(), Direction())          # index = receiving side
        self.cuts: list[list[float | None]] = []
        self._signal_cut = False
        self._file_cut = False
        self._cut_checked = 0.0
        self._queue: list[tuple[float, int, int, bytes]] = []   # (due, seq, out side, frame)
        self.loss_log: list[tuple[float, int, int, int]] = []     # (t, receiving side, sport, dport)
        self._seq = 0
        self._running = True
        self.started = time.monotonic()

    @staticmethod
    def _open(iface: str) -> socket.socket:
        sock = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(ETH_P_ALL))
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, RCVBUF_BYTES)
        sock.bind((iface, 0))
        sock.setblocking(False)
        return sock

    # ---- control ---------------------------------------------------------------------
    def toggle_cut(self) -> None:
        """SIGUSR1: start or end a cut."""
        self._signal_cut = not self._signal_cut

    def stop(self) -> None:
        self._running = False

    def cut_active(self, now: float) -> bool:
        if self.cut_file is not None and now - self._cut_checked >= CUT_CHECK_S:
            self._cut_checked = now
            self._file_cut = self.cut_file.exists()
        active = self._signal_cut or self._file_cut
        if active and (not self.cuts or self.cuts[-1][1] is not None):
            self.cuts.append([now, None])
        elif not active and self.cuts and self.cuts[-1][1] is None:
            self.cuts[-1][1] = now
        return active

    # ---- data path -------------------------------------------------------------------
    def _admit(self, side: int, frame: bytes, now: float) -> None:
        d = self.dirs[side]
        d.frames += 1
        if self.cut_active(now):
            d.dropped_cut += 1
            return
        if self.imp.block_multicast and is_ipv4_multicast(frame):
            d.dropped_multicast += 1
            return
        if self.imp.loss and is_ipv4(frame) and self.rng.random() < self.imp.loss:
            d.dropped_loss += 1
            if len(self.loss_log) < MAX_LOGGED_DROPS:
                self.loss_log.append((now, side, *udp_ports(frame)))
            return
        frame = clear_udp_checksum(frame)
        delay = self.imp.delay_s + (self.rng.random() * self.imp.jitter_s if self.imp.jitter_s else 0.0)
        if delay <= 0.0 and not self._queue:
            self._send(1 - side, frame, d)
            return
        self._seq += 1
        heapq.heappush(self._queue, (now + delay, self._seq, 1 - side, frame))

    def _send(self, out: int, frame: bytes, d: Direction) -> None:
        try:
            self.socks[out].send(frame)
            d.forwarded += 1
        except (BlockingIOError, OSError):
            d.kernel_drops += 1

    def _flush(self, now: float) -> None:
        while self._queue and self._queue[0][0] <= now:
            _, _, out, frame = heapq.heappop(self._queue)
            self._send(out, frame, self.dirs[1 - out])

    def _drain(self, side: int) -> None:
        sock = self.socks[side]
        for _ in range(256):            # bounded per wake-up: the other side gets its turn
            try:
                frame, addr = sock.recvfrom(MAX_FRAME)
            except BlockingIOError:
                return
            if addr[2] == PACKET_OUTGOING:
                continue
            self._admit(side, frame, time.monotonic())

    def run(self, max_runtime_s: float) -> None:
        poller = select.poll()
        for sock in self.socks:
            poller.register(sock, select.POLLIN)
        fds = {sock.fileno(): i for i, sock in enumerate(self.socks)}
        end = self.started + max_runtime_s
        next_stats = self.started + STATS_PERIOD_S
        try:
            while self._running:
                now = time.monotonic()
                if now >= end:
                    break
                wait = min(end, next_stats) - now
                if self._queue:
                    wait = min(wait, self._queue[0][0] - now)
                if self.cut_file is not None:
                    wait = min(wait, 0.05)       # notice a cut file while the link is idle
                try:
                    events = poller.poll(max(0.0, wait) * 1e3)
                except InterruptedError:
                    events = []
                for fd, _ in events:
                    self._drain(fds[fd])
                now = time.monotonic()
                self.cut_active(now)
                self._flush(now)
                if now >= next_stats:
                    self.write_stats()
                    next_stats = now + STATS_PERIOD_S
        finally:
            self.cut_active(time.monotonic())
            self.write_stats()
            for sock in self.socks:
                sock.close()

    # ---- reporting -------------------------------------------------------------------
    def _kernel_drops(self) -> None:
        for sock, d in zip(self.socks, self.dirs):
            try:
                _, drops = struct.unpack("II", sock.getsockopt(SOL_PACKET, PACKET_STATISTICS, 8))
            except OSError:
                continue
            d.kernel_drops += drops      # the counters reset on every read

    def stats(self) -> dict:
        return {"interfaces": list(self.names), "loss": self.imp.loss, "delay_s": self.imp.delay_s,
                "jitter_s": self.imp.jitter_s, "block_multicast": self.imp.block_multicast,
                "a_to_b": self.dirs[0].as_dict(), "b_to_a": self.dirs[1].as_dict(),
                "cuts": [list(c) for c in self.cuts], "pid": os.getpid(),
                "loss_log": [list(e) for e in self.loss_log],
                "uptime_s": time.monotonic() - self.started}

    def write_stats(self) -> None:
        if self.socks[0].fileno() >= 0:
            self._kernel_drops()
        if self.stats_file is None:
            return
        tmp = self.stats_file.with_name(self.stats_file.name + f".tmp{os.getpid()}")
        tmp.write_text(json.dumps(self.stats(), indent=1))
        os.replace(tmp, self.stats_file)


def read_stats(path: Path) -> dict:
    """The last stats a relay wrote to ``path``."""
    return json.loads(Path(path).read_text())


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.lossy_forwarder", description=__doc__.split("\n\n")[0])
    p.add_argument("--a", required=True, help="first interface")
    p.add_argument("--b", required=True, help="second interface")
    p.add_argument("--loss", type=float, default=0.0, help="drop probability per IPv4 frame")
    p.add_argument("--delay-ms", type=float, default=0.0, help="one-way delay added per frame")
    p.add_argument("--jitter-ms", type=float, default=0.0, help="uniform extra delay [0, J) per frame")
    p.add_argument("--seed", type=int, default=0, help="seed of the loss / jitter draws")
    p.add_argument("--block-multicast", action="store_true", help="drop IPv4 multicast frames")
    p.add_argument("--cut-file", type=Path, help="while this file exists the link is cut")
    p.add_argument("--stats-file", type=Path, help="JSON counters, every second and on exit")
    p.add_argument("--max-runtime-s", type=float, default=3600.0, help="exit after this long")
    p.add_argument("--realtime-priority", type=int, default=0, metavar="P",
                   help="run under SCHED_FIFO priority P (1..99; 0 = time-shared)")
    args = p.parse_args(argv)
    if args.realtime_priority:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.realtime_priority))
        except OSError as exc:
            print(f"lossy_forwarder: SCHED_FIFO {args.realtime_priority} refused: {exc}", file=sys.stderr)
            return 2
    try:
        imp = Impairment(loss=args.loss, delay_s=args.delay_ms / 1e3, jitter_s=args.jitter_ms / 1e3,
                         block_multicast=args.block_multicast)
        relay = Relay(args.a, args.b, imp, seed=args.seed, cut_file=args.cut_file,
                      stats_file=args.stats_file)
    except (ValueError, OSError) as exc:
        print(f"lossy_forwarder: {exc}", file=sys.stderr)
        return 2
    signal.signal(signal.SIGTERM, lambda *_: relay.stop())
    signal.signal(signal.SIGINT, lambda *_: relay.stop())
    signal.signal(signal.SIGUSR1, lambda *_: relay.toggle_cut())
    relay.write_stats()                  # the stats file exists once the relay is up
    relay.run(args.max_runtime_s)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
