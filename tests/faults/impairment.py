#!/usr/bin/env python3
"""Forward Ethernet frames between two interfaces, dropping some and delaying the rest.

A user-space stand-in for ``tc qdisc ... netem loss <p> delay <d>`` on kernels built without
``sch_netem``: run it in a network namespace holding the two ends ``A`` and ``B`` of two veth
pairs whose other ends are in the namespaces to join; every frame received on one interface is
dropped with probability ``--loss`` (independently per frame, seeded) or sent out of the other
``--delay-ms`` later, in both directions.  The two namespaces then share one Ethernet segment
(ARP, multicast and DDS discovery included), as through a lossy switch.  UDP checksums are
cleared on the way (see :func:`clear_udp_checksum`).

``python impairment.py A B --loss 0.05 --delay-ms 1 [--seed 1]``; on SIGINT or SIGTERM it
prints one JSON object (frames forwarded and dropped per direction, delay p50/p99 as achieved
[ms]) and exits 0.  Needs Linux and CAP_NET_RAW (root).
"""
from __future__ import annotations

import argparse
import heapq
import json
import random
import select
import signal
import socket
import sys
import time

__all__ = ['clear_udp_checksum', 'main']

ETH_P_ALL = 0x0003
PACKET_OUTGOING = 4
"""``sll_pkttype`` of a frame this host sent (a packet socket sees them too)."""


def clear_udp_checksum(frame: bytes) -> bytes:
    """The frame with the checksum of an IPv4 UDP datagram set to 0 ("none", RFC 768).

    A veth leaves the UDP checksum of a locally sent datagram to be filled by checksum offload
    (CHECKSUM_PARTIAL); a packet socket reads it unfilled, and once re-sent as a fresh frame
    the receiver would drop it as corrupt.  Other frames are returned unchanged.
    """
    if len(frame) < 34 or frame[12:14] != b'\x08\x00' or frame[23] != 17:
        return frame
    if (frame[20] << 8 | frame[21]) & 0x1FFF:          # not the first fragment: no UDP header
        return frame
    at = 14 + (frame[14] & 0x0F) * 4 + 6
    if len(frame) < at + 2:
        return frame
    return frame[:at] + b'\x00\x00' + frame[at + 2:]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('a', help='first interface')
    parser.add_argument('b', help='second interface')
    parser.add_argument('--loss', type=float, default=0.0, help='drop probability per frame [-]')
    parser.add_argument('--delay-ms', type=float, default=0.0, help='delay of every frame [ms]')
    parser.add_argument('--seed', type=int, default=1, help='seed of the drops [-]')
    args = parser.parse_args(argv)
    if not 0.0 <= args.loss < 1.0 or args.delay_ms < 0.0:
        parser.error('--loss must be in [0, 1) and --delay-ms >= 0')

    socks = {}
    for dev in (args.a, args.b):
        s = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(ETH_P_ALL))
        s.bind((dev, 0))
        s.setblocking(False)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        socks[dev] = s
    peer = {socks[args.a]: (socks[args.b], f'{args.a}->{args.b}'),
            socks[args.b]: (socks[args.a], f'{args.b}->{args.a}')}
    stats = {direction: {'forwarded': 0, 'dropped': 0} for _, direction in peer.values()}
    rng = random.Random(args.seed)
    delay_ns = int(args.delay_ms * 1e6)
    queue: list = []             # (due ns, sequence, out socket, frame, received ns)
    achieved: list[int] = []
    seq = 0
    stopping = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stopping.append(True))

    while not stopping:
        now = time.monotonic_ns()
        timeout = max(0.0, (queue[0][0] - now) * 1e-9) if queue else 0.1
        try:
            ready, _, _ = select.select(list(socks.values()), [], [], timeout)
        except InterruptedError:
            continue
        for s in ready:
            out, direction = peer[s]
            while True:
                try:
                    frame, address = s.recvfrom(65536)
                except (BlockingIOError, InterruptedError):
                    break
                if address[2] == PACKET_OUTGOING:
                    continue
                if rng.random() < args.loss:
                    stats[direction]['dropped'] += 1
                    continue
                t = time.monotonic_ns()
                heapq.heappush(queue, (t + delay_ns, seq, out, clear_udp_checksum(frame), t,
                                       direction))
                seq += 1
        now = time.monotonic_ns()
        while queue and queue[0][0] <= now:
            _, _, out, frame, received, direction = heapq.heappop(queue)
            try:
                out.send(frame)
                stats[direction]['forwarded'] += 1
            except OSError:          # e.g. a frame above the MTU: counted as a loss
                stats[direction]['dropped'] += 1
            if len(achieved) < 200_000:
                achieved.append(time.monotonic_ns() - received)
    achieved.sort()
    result = {'loss': args.loss, 'delay_ms': args.delay_ms, 'directions': stats}
    if achieved:
        result['achieved_delay_ms'] = {
            'p50': round(achieved[len(achieved) // 2] * 1e-6, 3),
            'p99': round(achieved[int(len(achieved) * 0.99)] * 1e-6, 3)}
    print(json.dumps(result), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
