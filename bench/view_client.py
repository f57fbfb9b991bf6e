#!/usr/bin/env python3
"""A Foxglove WebSocket client for the benches: subscribes every channel of ``pprobot view``.

``python bench/view_client.py PORT [--save-markers FILE]``: connects to ws://127.0.0.1:PORT
(subprotocol ``foxglove.sdk.v1``), subscribes every advertised channel and counts the messages
until SIGINT / SIGTERM, then prints one JSON object: ``{"messages": {topic: n}, "bytes": n,
"seconds": s}``.  ``--save-markers FILE`` writes the last ``robot_markers`` payload (CDR bytes)
to FILE.  It stands for a person watching in Foxglove, so the viewer is measured serving one.
"""
from __future__ import annotations

import sys


import argparse
import asyncio
import json
import signal
import struct
import time

import websockets


async def watch(port: int, stop: asyncio.Event, save_markers: str | None) -> dict:
    counts: dict = {}
    total = 0
    subs = {}
    last_markers = None
    t0 = time.monotonic()
    async with websockets.connect(f'ws://127.0.0.1:{port}', subprotocols=['foxglove.sdk.v1'],
                                  max_size=None) as ws:
        while not stop.is_set():
            try:
                raw = await asyncio.wait_for(ws.recv(), 0.2)
            except asyncio.TimeoutError:
                continue
            except websockets.ConnectionClosed:      # the server stopped first
                break
            if isinstance(raw, str):
                msg = json.loads(raw)
                if msg.get('op') == 'advertise':
                    for ch in msg['channels']:
                        sid = len(subs) + 1
                        subs[sid] = ch['topic']
                        await ws.send(json.dumps({'op': 'subscribe', 'subscriptions': [
                            {'id': sid, 'channelId': ch['id']}]}))
            elif raw[0] == 0x01:
                topic = subs[struct.unpack_from('<I', raw, 1)[0]]
                counts[topic] = counts.get(topic, 0) + 1
                total += len(raw)
                if topic.endswith('robot_markers'):
                    last_markers = raw[13:]
    if save_markers and last_markers is not None:
        with open(save_markers, 'wb') as f:
            f.write(last_markers)
    return {'messages': counts, 'bytes': total, 'seconds': round(time.monotonic() - t0, 2)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('port', type=int)
    p.add_argument('--save-markers', default=None)
    a = p.parse_args(argv)

    async def run():
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        return await watch(a.port, stop, a.save_markers)

    print(json.dumps(asyncio.run(run())))
    return 0


if __name__ == '__main__':
    sys.exit(main())
