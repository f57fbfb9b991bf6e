"""``pprobot health``: are the graph's nodes up and publishing?

For each node named (default: all four), every topic of the contract that the node publishes
(except ``/diagnostics``, shared by all) is subscribed with the contract's QoS; the node is
healthy once each of its topics has delivered ``--min-messages`` messages (one for the
on-change ``reference_px``).  Exit 0 when every node is healthy within ``--timeout`` seconds,
else 1 with one line ``unhealthy: <node>: no <topic> within <T> s`` per failure (the
orchestration script prints them and stops the graph).  Each healthy node is printed as
``healthy: <node>: <topic> <topic> ... (after <T> s)`` (fully qualified topic names).
"""
from __future__ import annotations

import sys
import time

__all__ = ['node_topics', 'check_health', 'add_arguments', 'cmd_health']


def node_topics(node: str) -> list:
    """The contract's topics published by ``node`` (``TopicSpec``), ``/diagnostics`` excluded."""
    from pprobot_interfaces.contract import DIAGNOSTICS, NODE_NAMES, TOPICS

    if node not in NODE_NAMES:
        raise ValueError(f'unknown node {node!r}; the graph has {", ".join(NODE_NAMES)}')
    return [spec for spec in TOPICS.values() if spec.publisher == node and spec.name != DIAGNOSTICS]


def check_health(nodes, timeout_s: float = 5.0, min_messages: int = 3,
                 domain_id: int | None = None, out=sys.stdout) -> list[str]:
    """Wait until every topic of every node in ``nodes`` has published; return the failures.

    Parameters
    ----------
    nodes : sequence of str
        Node names (``plant``, ``tracker``, ``controller``, ``reference``).
    timeout_s : float
        Give up after this long, s.
    min_messages : int
        Messages needed per periodic topic (one for on-change topics).
    domain_id : int, optional
        ROS domain (default ``ROS_DOMAIN_ID``).
    out : file
        Where the ``healthy:`` lines go.

    Returns
    -------
    list of str
        ``'<node>: no <topic> within <T> s'`` per failing node (empty: all healthy).
    """
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    if not timeout_s > 0:
        raise ValueError(f'--timeout must be > 0 s, got {timeout_s}')
    if min_messages < 1:
        raise ValueError(f'--min-messages must be >= 1, got {min_messages}')
    wanted = {node: node_topics(node) for node in nodes}
    context = rclpy.Context()
    kwargs = {} if domain_id is None else {'domain_id': int(domain_id)}
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO, **kwargs)
    try:
        ros_node = rclpy.create_node('health', namespace='/pprobot', context=context,
                                     start_parameter_services=False)
        subs = {}
        for specs in wanted.values():
            for spec in specs:
                subs[spec.full_name] = (spec, ros_node.create_subscription(
                    spec.msg_type, spec.full_name, lambda _: None, spec.qos, raw=True))
        counts = {name: 0 for name in subs}
        need = {name: (min_messages if spec.rate_hz else 1) for name, (spec, _) in subs.items()}
        healthy: set = set()
        t_start = time.monotonic()
        deadline = t_start + timeout_s
        while time.monotonic() < deadline and len(healthy) < len(wanted):
            for name, (spec, sub) in subs.items():
                while sub.handle.take_message(spec.msg_type, True) is not None:
                    counts[name] += 1
            for node, specs in wanted.items():
                if node not in healthy and all(counts[s.full_name] >= need[s.full_name]
                                               for s in specs):
                    healthy.add(node)
                    names = ' '.join(spec.full_name for spec in specs)
                    print(f'healthy: {node}: {names} (after {time.monotonic() - t_start:.1f} s)',
                          file=out, flush=True)
            time.sleep(0.005)
        failures = []
        for node, specs in wanted.items():
            if node in healthy:
                continue
            missing = [s.full_name for s in specs if counts[s.full_name] < need[s.full_name]]
            failures.append(f'{node}: no {", ".join(missing)} within {timeout_s:g} s')
        ros_node.destroy_node()
        return failures
    finally:
        context.try_shutdown()


def add_arguments(p) -> None:
    """The ``pprobot health`` options."""
    p.add_argument('--nodes', nargs='+', default=None, metavar='NODE',
                   help='nodes to check: plant, tracker, controller, reference (default: all)')
    p.add_argument('--timeout', type=float, default=5.0, help='seconds to wait (default 5)')
    p.add_argument('--min-messages', type=int, default=3,
                   help='messages needed on each periodic topic (default 3)')


def cmd_health(a) -> int:
    """Run ``pprobot health``: 0 if every node is healthy, 1 otherwise."""
    from pprobot_interfaces.contract import NODE_NAMES

    failures = check_health(a.nodes or NODE_NAMES, a.timeout, a.min_messages)
    for f in failures:
        print(f'unhealthy: {f}', flush=True)
    return 1 if failures else 0
