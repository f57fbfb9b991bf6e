"""pprobot_tools.health: which topics each node must publish (the README's graph), and the
verdict on a domain where some are published and some are not."""
import io
import threading

import pytest
from geometry_msgs.msg import PointStamped

from pprobot_interfaces.contract import TOPICS
from pprobot_tools.health import check_health, node_topics

pytestmark = pytest.mark.node


def names(node):
    return sorted(spec.full_name for spec in node_topics(node))


def test_given_each_node_then_its_topics_are_those_of_the_graph_without_diagnostics():
    # README "The graph": the plant's four streams, one each for tracker, controller, reference
    assert names('plant') == ['/pprobot/camera/image_raw', '/pprobot/ground_truth', '/pprobot/joint_states',
                              '/pprobot/joint_states_absolute']
    assert names('tracker') == ['/pprobot/end_effector_px']
    assert names('controller') == ['/pprobot/motor_torques']
    assert names('reference') == ['/pprobot/reference_px']
    every = sum((names(n) for n in ('plant', 'tracker', 'controller', 'reference')), [])
    assert len(every) == len(set(every)) == len(TOPICS) - 1        # all but /diagnostics, once


def test_given_an_unknown_node_or_bad_limits_then_value_error():
    with pytest.raises(ValueError, match="unknown node 'camera'"):
        node_topics('camera')
    with pytest.raises(ValueError, match='--timeout'):
        check_health(['tracker'], timeout_s=0.0)
    with pytest.raises(ValueError, match='--min-messages'):
        check_health(['tracker'], min_messages=0)


def test_given_a_tracker_and_a_reference_publishing_then_healthy_and_the_silent_controller_not(
        ros_env, ros_probe):
    domain = int(ros_env['ROS_DOMAIN_ID'])
    probe = ros_probe()
    px = probe.publisher(PointStamped, '/pprobot/end_effector_px', TOPICS['end_effector_px'].qos)
    ref = probe.publisher(PointStamped, '/pprobot/reference_px', TOPICS['reference_px'].qos)
    ref.publish(PointStamped())           # once: the reference is latched (on change)
    stop = threading.Event()

    def tracker():
        while not stop.wait(0.01):
            px.publish(PointStamped())
    thread = threading.Thread(target=tracker, daemon=True)
    thread.start()
    out = io.StringIO()
    try:
        failures = check_health(['tracker', 'reference', 'controller'], timeout_s=4.0, min_messages=3,
                                domain_id=domain, out=out)
    finally:
        stop.set()
        thread.join(5)
    assert failures == ['controller: no /pprobot/motor_torques within 4 s']
    lines = sorted(out.getvalue().splitlines())
    assert len(lines) == 2
    assert lines[0].startswith('healthy: reference: /pprobot/reference_px (after ')
    assert lines[1].startswith('healthy: tracker: /pprobot/end_effector_px (after ')


def test_given_nothing_published_then_every_node_named_fails(ros_env):
    failures = check_health(['plant'], timeout_s=0.5, domain_id=int(ros_env['ROS_DOMAIN_ID']),
                            out=io.StringIO())
    assert failures == ['plant: no /pprobot/joint_states, /pprobot/joint_states_absolute, '
                        '/pprobot/camera/image_raw, /pprobot/ground_truth within 0.5 s']
