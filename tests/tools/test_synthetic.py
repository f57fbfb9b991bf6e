"""pprobot_tools.synthetic: one plausible message per contract topic, the contract's rates, and a
live run whose samples carry their scheduled stamps (the stamp bytes rewritten in place)."""
import copy
import json
import sys

import numpy as np
import pytest
from rclpy.serialization import deserialize_message

from pprobot_interfaces.contract import TOPICS
from pprobot_interfaces import image_to_array, point_to_pixel, stamp_to_ns
from pprobot_tools.synthetic import _PERIOD_TICKS, TICK_S, template_messages


def test_given_the_templates_then_one_per_topic_of_its_type_with_the_marker_at_the_centre():
    msgs = template_messages()
    assert set(msgs) == set(TOPICS)
    for name, msg in msgs.items():
        assert isinstance(msg, TOPICS[name].msg_type), name
    img = image_to_array(msgs['camera/image_raw']).astype(float)
    bright = img > 100
    rows, cols = np.nonzero(bright)
    assert bright.sum() == 25 and (rows.mean(), cols.mean()) == (64.0, 64.0)
    np.testing.assert_array_equal(point_to_pixel(msgs['end_effector_px']), (64.0, 64.0))


def test_given_the_schedule_then_each_period_is_the_contracts_rate():
    for name, spec in TOPICS.items():
        period = _PERIOD_TICKS[name] * TICK_S
        if spec.rate_hz:
            assert period == pytest.approx(1.0 / spec.rate_hz, rel=1e-12), name
    assert _PERIOD_TICKS['reference_px'] * TICK_S == 2.5       # the 0.4 Hz square wave's half period


@pytest.mark.node
def test_given_a_run_then_every_sample_carries_its_scheduled_stamp_and_the_template(node_procs, ros_probe):
    probe = ros_probe()
    got = {}
    for n in ('end_effector_px', 'joint_states_absolute'):
        qos = copy.copy(TOPICS[n].qos)
        qos.depth = 1000             # the contract's best-effort, a history the whole run fits in
        got[n] = probe.collect(TOPICS[n].msg_type, TOPICS[n].full_name, qos, raw=True)
    proc = node_procs([sys.executable, '-m', 'pprobot_tools.synthetic', '--duration', '0.3', '--wait', '10',
                       '--topics', 'end_effector_px', '/pprobot/joint_states_absolute'], name='synthetic')
    assert probe.spin_until(lambda: proc.poll() is not None, timeout_s=60.0)
    probe.spin_until(lambda: False, timeout_s=0.3)
    assert proc.returncode == 0, node_procs.log(proc, 'stderr')
    summary = json.loads(node_procs.log(proc, 'stdout').strip().splitlines()[-1])
    # 600 ticks of 0.5 ms: every 10th and every 30th
    assert summary['sent'] == {'/pprobot/end_effector_px': 60, '/pprobot/joint_states_absolute': 20}
    assert summary['period_s'] == {'/pprobot/end_effector_px': 0.005, '/pprobot/joint_states_absolute': 0.015}
    templates = template_messages()
    for name, every_ns in (('end_effector_px', 5_000_000), ('joint_states_absolute', 15_000_000)):
        msgs = [deserialize_message(data, TOPICS[name].msg_type) for _, data in got[name]]
        # how many arrive is the transport's, not the publisher's schedule: best-effort samples
        # sent before the probe's reader matched the writer are gone (28 of 60 once, on a quiet
        # machine), and so, once, were 6 of 20 right after the first (a loaded CI run), so the
        # samples that came are judged: each on its tick, in order, the last tick's among them
        sent = summary['sent'][TOPICS[name].full_name]
        offsets = [stamp_to_ns(m.header.stamp) - summary['start_ns'] for m in msgs]
        print(name, f'{len(msgs)} of {sent} received, offsets [ms]', [o / 1e6 for o in offsets])
        assert len(msgs) >= 5, (name, len(msgs), sent)
        assert all(o % every_ns == 0 and 0 <= o < 300_000_000 for o in offsets), offsets[:5]
        assert offsets == sorted(set(offsets))
        assert offsets[-1] == (sent - 1) * every_ns, (name, offsets)
        ref = templates[name]
        for m in msgs:
            m.header.stamp = ref.header.stamp
            assert m == ref
