"""A recorded bag through every common reader and through ``pprobot export``; prints ONE JSON object.

For each bag given (mcap or sqlite3, e.g. one of ``scripts/run_graph.sh --record`` or
``scripts/demo.sh``):

- ``readers``: per reader (:mod:`pprobot_tools.bagcheck`: rosbags' strict ``AnyReader`` +
  ``deserialize``, ``mcap_ros2`` for mcap, rclpy's ``deserialize_message``) the messages
  ``decoded`` and ``failed`` per topic, the first ``error``, and ``wall_s``;
- ``messages``: per topic, what rosbags' ``Reader`` lists (the count every reader must reach);
- ``all_decode``: true when every reader decoded every message;
- ``export``: ``pprobot export BAG --out <tmp>/run.parquet`` (every topic): ``wall_s`` of the
  command, ``cpu_s`` (its user + system time: what the export costs, whatever else runs),
  ``files`` and ``total_mb`` of the tables written;
- ``machine``: cores, load average before / after, steal time.

Usage: ``.venv/bin/python bench/bag_readers.py BAG [BAG ...]``.
"""
from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchproc import Machine  # bench/ is on sys.path


BIN = Path(sys.executable).parent


def _messages(bag: Path) -> dict:
    from pprobot_tools.bagfile import open_reader

    reader = open_reader(bag)
    try:
        counts: dict = {}
        for conn, _, _ in reader.messages():
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
        return counts
    finally:
        reader.close()


def _readers(bag: Path) -> dict:
    from pprobot_tools import bagcheck

    out = {}
    for reader in bagcheck.readers_for(bag):
        t0 = time.monotonic()
        counts = bagcheck.decode_counts_of(bag, reader)
        out[reader] = dict(counts, wall_s=round(time.monotonic() - t0, 2))
    return out


def _export(bag: Path) -> dict:
    with tempfile.TemporaryDirectory(prefix='pprobot-export-') as tmp:
        t0 = time.monotonic()
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        proc = subprocess.run([str(BIN / 'pprobot'), 'export', str(bag), '--out',
                               str(Path(tmp) / 'run.parquet')], capture_output=True, text=True)
        wall = time.monotonic() - t0
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
        if proc.returncode != 0:
            return {'error': proc.stderr.strip()}
        files = sorted(Path(tmp).iterdir())
        return {'wall_s': round(wall, 2), 'cpu_s': round(cpu, 2), 'files': len(files),
                'total_mb': round(sum(f.stat().st_size for f in files) / 1e6, 2)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('bags', nargs='+', type=Path, metavar='BAG')
    a = ap.parse_args(argv)
    for bag in a.bags:
        if not (bag / 'metadata.yaml').is_file():
            ap.error(f'BAG: {bag} is not a rosbag2 directory (no metadata.yaml)')
    machine = Machine()
    result = {}
    for bag in a.bags:
        messages = _messages(bag)
        readers = _readers(bag)
        result[str(bag)] = {
            'storage': sorted({f.suffix for f in bag.iterdir() if f.suffix in ('.mcap', '.db3')}),
            'messages': messages, 'total_messages': sum(messages.values()),
            'readers': readers,
            'all_decode': all(r['decoded'] == messages and not r['failed'] and not r['error']
                              for r in readers.values()),
            'export': _export(bag),
        }
    print(json.dumps({'bags': result, 'machine': machine.finish()}, indent=2))
    return 0


if __name__ == '__main__':
    sys.exit(main())
