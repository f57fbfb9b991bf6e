"""Cost of the recorder's canonical-CDR cut at the graph's rates; prints ONE JSON object.

Every contract topic's message as the nodes publish it (``serialize_message`` of the synthetic
graph's templates, i.e. rclpy's layout, padding included) goes ``--messages`` times through the
recorder's :class:`~pprobot_tools.canonical.Canonicalizer`, ``--repeats`` times; the CPU time
of this process per message [µs] (``time.process_time``: on a shared machine the wall time also
counts the time others ran) times the topic's nominal rate [Hz] is its share of one core.  Reported:

- ``per_topic``: ``bytes_in`` / ``bytes_out`` (as rclpy serializes it / as the recorder writes
  it), ``us_per_message`` (median of the repeats) and ``us_per_message_min`` (the fastest repeat:
  the cost without other processes' interference), ``rate_hz`` (contract), ``cpu_percent`` and
  ``cpu_percent_min``;
- ``cpu_percent_of_one_core`` (and ``_min``): the sum over the topics at the graph's rates
  (2 kHz joint_states, motor_torques and ground_truth, 200 Hz images and end_effector_px,
  66.7 Hz joint_states_absolute, 1 Hz diagnostics from each of 3 nodes);
- ``machine``: cores, load average before / after, steal time.

Usage: ``.venv/bin/python bench/canonical.py [--messages 20000] [--repeats 5]``.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

from benchproc import Machine  # bench/ is on sys.path

RATES_HZ = {'/diagnostics': 1.0 * 3}     # one DiagnosticArray a second from each of 3 nodes


def measure(messages: int, repeats: int) -> dict:
    """Figures of every contract topic (see the module docstring)."""
    from rclpy.serialization import serialize_message

    from pprobot_interfaces.contract import TOPICS
    from pprobot_tools.bagfile import msgtype_of
    from pprobot_tools.canonical import Canonicalizer
    from pprobot_tools.synthetic import template_messages

    out = {}
    for name, msg in template_messages().items():
        spec = TOPICS[name]
        msgtype = msgtype_of(spec.msg_type)
        data = serialize_message(msg)
        cut = Canonicalizer(msgtype)
        times = []
        for _ in range(repeats):
            t0 = time.process_time()
            for _ in range(messages):
                cut(data)
            times.append((time.process_time() - t0) / messages * 1e6)
        us, us_min = statistics.median(times), min(times)
        rate = RATES_HZ.get(spec.full_name, spec.rate_hz or 0.0)
        out[spec.full_name] = {'msgtype': msgtype, 'bytes_in': len(data),
                               'bytes_out': len(cut(data)), 'us_per_message': round(us, 3),
                               'us_per_message_min': round(us_min, 3), 'rate_hz': rate,
                               'cpu_percent': round(us * rate * 1e-4, 3),
                               'cpu_percent_min': round(us_min * rate * 1e-4, 3)}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--messages', type=int, default=20000, help='messages per repeat and topic')
    ap.add_argument('--repeats', type=int, default=5, help='repeats per topic (median reported)')
    a = ap.parse_args(argv)
    if a.messages < 1:
        ap.error('--messages must be >= 1')
    if a.repeats < 1:
        ap.error('--repeats must be >= 1')
    machine = Machine()
    per_topic = measure(a.messages, a.repeats)
    print(json.dumps({
        'per_topic': per_topic,
        'cpu_percent_of_one_core': round(sum(t['cpu_percent'] for t in per_topic.values()), 3),
        'cpu_percent_of_one_core_min': round(
            sum(t['cpu_percent_min'] for t in per_topic.values()), 3),
        'machine': machine.finish(),
    }, indent=2))
    return 0


if __name__ == '__main__':
    sys.exit(main())
