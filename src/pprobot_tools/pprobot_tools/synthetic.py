"""A synthetic graph: every contract topic at its nominal rate, for testing and benchmarking the
recorder and the player without the real nodes.

``python -m pprobot_tools.synthetic --duration S [--topics ...]`` publishes, from one process and
with the contract's QoS, ``joint_states`` and ``motor_torques`` every 0.5 ms,
``camera/image_raw`` (mono8 128 x 128, 16 KiB), ``end_effector_px`` and ``ground_truth`` every 5 ms,
``joint_states_absolute`` every 15 ms, ``reference_px`` every 2.5 s (transient-local) and
``/diagnostics`` every second.  Each message's ``header.stamp`` is its scheduled instant; the
messages are serialised once and only their stamp bytes are rewritten, so the publisher costs
little CPU.  It waits ``--wait`` s for a subscriber to match, then prints one JSON object on
stdout: ``{"sent": {topic: count}, "start_ns": ..., "period_s": {topic: period}}``.
"""
from __future__ import annotations

import argparse
import json
import signal
import struct
import sys
import time

__all__ = ['template_messages', 'run', 'main']


def template_messages() -> dict:
    """One message per contract topic (by relative name) with plausible content."""
    import numpy as np

    from pprobot_interfaces.contract import ACTIVE_JOINTS, ALL_JOINTS, CAMERA_IMAGE, \
        DIAGNOSTICS, END_EFFECTOR_PX, GROUND_TRUTH, JOINT_STATES, JOINT_STATES_ABSOLUTE, \
        MOTOR_TORQUES, REFERENCE_PX
    from pprobot_interfaces import array_to_image, diagnostic_name, \
        make_diagnostic_array, make_diagnostic_status, make_joint_state, pixel_to_point, \
        position_to_point

    image = np.full((128, 128), 20, dtype=np.uint8)
    image[62:67, 62:67] = 230
    return {
        JOINT_STATES: make_joint_state(1, ACTIVE_JOINTS, position=[0.1, 0.2, 0.3]),
        JOINT_STATES_ABSOLUTE: make_joint_state(1, ALL_JOINTS, position=[0.1, 0.2, 0.3,
                                                                         -1.0, -1.1, -1.2]),
        CAMERA_IMAGE: array_to_image(image, 1),
        END_EFFECTOR_PX: pixel_to_point([64.0, 64.0], 1),
        REFERENCE_PX: pixel_to_point([64.0, 64.0], 1),
        MOTOR_TORQUES: make_joint_state(1, ACTIVE_JOINTS, effort=[0.01, 0.02, 0.03]),
        GROUND_TRUTH: position_to_point([0.0, 0.02], 1),
        DIAGNOSTICS: make_diagnostic_array(1, [make_diagnostic_status(
            diagnostic_name('plant', 'loop'), 'OK', {'rate_hz': 2000.0})]),
    }


_PERIOD_TICKS = {  # in 0.5 ms ticks
    'joint_states': 1, 'ground_truth': 10, 'motor_torques': 1, 'camera/image_raw': 10,
    'end_effector_px': 10, 'joint_states_absolute': 30, 'reference_px': 5000,
    '/diagnostics': 2000,
}
TICK_S = 0.0005


def run(duration_s: float, topics=None, wait_s: float = 10.0, domain_id: int | None = None
        ) -> dict:
    """Publish for ``duration_s`` (after a subscriber matched or ``wait_s`` passed).

    Returns
    -------
    dict
        ``sent`` (messages per fully qualified topic), ``start_ns`` (stamp of tick 0) and
        ``period_s`` per topic.
    """
    import rclpy
    from rclpy.serialization import serialize_message
    from rclpy.signals import SignalHandlerOptions

    from pprobot_interfaces.contract import TOPICS

    names = list(TOPICS) if not topics else [
        n for n in TOPICS if n in topics or TOPICS[n].full_name in topics]
    context = rclpy.Context()
    kwargs = {} if domain_id is None else {'domain_id': int(domain_id)}
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO, **kwargs)
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(1))
    try:
        node = rclpy.create_node('synthetic', namespace='/pprobot', context=context,
                                 start_parameter_services=False)
        templates = template_messages()
        pubs, blobs = {}, {}
        for n in names:
            spec = TOPICS[n]
            pubs[n] = node.create_publisher(spec.msg_type, n, spec.qos)
            blobs[n] = bytearray(serialize_message(templates[n]))
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline and not stop and \
                not all(p.get_subscription_count() for p in pubs.values()):
            time.sleep(0.01)
        time.sleep(0.2)                          # let the other endpoints finish matching
        sent = {TOPICS[n].full_name: 0 for n in names}
        schedule = [(n, _PERIOD_TICKS[n], pubs[n], blobs[n], TOPICS[n].full_name) for n in names]
        ticks = int(round(duration_s / TICK_S))
        t0 = time.monotonic()
        start_ns = time.time_ns()
        pack = struct.pack_into
        for k in range(ticks):
            if stop:
                break
            target = t0 + k * TICK_S
            delay = target - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            stamp = start_ns + k * 500_000
            sec, nsec = divmod(stamp, 1_000_000_000)
            for n, every, pub, blob, full in schedule:
                if k % every:
                    continue
                pack('<iI', blob, 4, sec, nsec)   # header.stamp right after the CDR header
                pub.publish(bytes(blob))
                sent[full] += 1
        time.sleep(0.3)                          # let the last samples leave
        node.destroy_node()
        return {'sent': sent, 'start_ns': start_ns,
                'period_s': {TOPICS[n].full_name: _PERIOD_TICKS[n] * TICK_S for n in names}}
    finally:
        context.try_shutdown()


def main(argv=None) -> int:
    """Command line: publish, then print the JSON summary."""
    ap = argparse.ArgumentParser(prog='python -m pprobot_tools.synthetic', description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--duration', type=float, required=True, help='seconds of publishing')
    ap.add_argument('--topics', nargs='+', default=None, help='subset (relative or full names)')
    ap.add_argument('--wait', type=float, default=10.0,
                    help='seconds to wait for subscribers before starting (default 10)')
    a = ap.parse_args(argv)
    print(json.dumps(run(a.duration, a.topics, a.wait)), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
