"""``pprobot play BAG``: republish a bag's messages, raw, with their recorded timing.

Messages are read with rosbags (the CDR bytes as recorded, never deserialised) in timestamp
order and published with ``publish(bytes)`` when ``wall start + (t - t_first) / rate`` comes; the
loop sleeps to those absolute deadlines (no executor).  Publishers use the first recorded offered
QoS profile of each topic (transient-local ``reference_px`` stays latched for late joiners).
``--topics`` / ``--exclude`` select topics (relative names are under ``/pprobot``), e.g.
``--topics camera/image_raw`` feeds recorded images to a live tracker.  ``--delay`` leaves time
before the first message, then the player waits (up to ``--wait``) until some subscriber has
matched (DDS discovery between two fresh processes can take a second or two on a loaded
machine), up to :data:`MATCH_SETTLE_S` more for the other topics' subscribers, and
:data:`READER_SETTLE_S` for the matches to complete on the subscribers' side (a reader that learns
of the writer after its first samples misses them); ``--loop`` starts over at the end.
SIGINT stops.
"""
from __future__ import annotations

import signal
import sys
import time
from dataclasses import dataclass

from .bagfile import msg_class_of, open_reader, qos_from_bag
from .recorder import resolve_topics

__all__ = ['PlayStats', 'Player', 'add_arguments', 'cmd_play']

MATCH_SETTLE_S = 1.0
"""After the first topic's subscriber matched: the longest wait for the other topics' [s]."""
READER_SETTLE_S = 0.5
"""Then: time for the matches to complete on the subscribers' side too [s] (a reader that learns
of the writer after its first samples misses them, best-effort or volatile)."""
FLUSH_TIMEOUT_S = 5.0
"""At the end of a play: the longest wait for the subscribers' acknowledgements, all publishers [s]."""


@dataclass
class PlayStats:
    """What one :meth:`Player.run` published.

    Attributes
    ----------
    published : dict of str to int
        Messages per topic.
    late_p50_us, late_p99_us : float
        Lateness of the publications behind their deadlines (median, 99th percentile), µs.
    passes : int
        Passes over the bag (more than one with ``loop``).
    """

    published: dict
    late_p50_us: float
    late_p99_us: float
    passes: int


class Player:
    """Republishes a bag; :meth:`run` until its end (or :meth:`stop`).

    Parameters
    ----------
    bag : str or Path
        Bag directory.
    rate : float
        Playback speed factor (2.0: twice as fast).
    start_offset_s : float
        Skip this much of the bag's beginning, s.
    loop : bool
        Start over at the end, until stopped.
    topics, exclude : list of str, optional
        Topics to play / not to play (default: all).
    delay_s : float
        Wait this long after creating the publishers before the first message, s.
    wait_s : float
        Then wait up to this long until a publisher has a matched subscriber, s.
    domain_id : int, optional
        ROS domain (default: ``ROS_DOMAIN_ID``).
    """

    def __init__(self, bag, rate: float = 1.0, start_offset_s: float = 0.0, loop: bool = False,
                 topics=None, exclude=None, delay_s: float = 0.5, wait_s: float = 5.0,
                 domain_id: int | None = None):
        import rclpy
        from rclpy.signals import SignalHandlerOptions

        if not rate > 0:
            raise ValueError(f'--rate must be > 0, got {rate}')
        if not start_offset_s >= 0:
            raise ValueError(f'--start-offset must be >= 0 s, got {start_offset_s}')
        if not delay_s >= 0:
            raise ValueError(f'--delay must be >= 0 s, got {delay_s}')
        self.rate = float(rate)
        self.loop = loop
        self.delay_s = float(delay_s)
        self.wait_s = float(wait_s)
        self._stop = False
        self.reader = open_reader(bag)
        available = {c.topic for c in self.reader.connections}
        selected = resolve_topics(topics) if topics else sorted(available)
        missing = [t for t in selected if t not in available]
        if missing:
            self.reader.close()
            raise ValueError(f'not in the bag: {", ".join(missing)} '
                             f'(it has {", ".join(sorted(available))})')
        dropped = set(resolve_topics(exclude or []))
        self.connections = [c for c in self.reader.connections
                            if c.topic in selected and c.topic not in dropped]
        if not self.connections:
            self.reader.close()
            raise ValueError('no topic left to play')
        self.start_ns = self.reader.start_time + int(start_offset_s * 1e9)
        self.context = rclpy.Context()
        kwargs = {} if domain_id is None else {'domain_id': int(domain_id)}
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO, **kwargs)
        self.node = rclpy.create_node('player', namespace='/pprobot', context=self.context,
                                      start_parameter_services=False)
        self.publishers = {}
        for c in self.connections:
            if c.topic in self.publishers:
                continue
            offered = c.ext.offered_qos_profiles
            if offered:
                qos = qos_from_bag(offered[0], min_depth=10)
            else:
                from rclpy.qos import QoSProfile
                qos = QoSProfile(depth=10)
            self.publishers[c.topic] = self.node.create_publisher(msg_class_of(c.msgtype),
                                                                  c.topic, qos)

    def stop(self) -> None:
        """Ask :meth:`run` to return after the current message (safe in a signal handler)."""
        self._stop = True

    def run(self) -> PlayStats:
        """Play (all passes); returns what was published.  Closes the bag and the node."""
        import numpy as np

        from pprobot_interfaces.realtime.scheduling import set_timer_slack_ns

        published = {t: 0 for t in self.publishers}
        late_ns = []
        passes = 0
        set_timer_slack_ns(1000)       # sleeps end closer to the deadlines (Linux default 50 µs)
        try:
            self._sleep_until(time.monotonic_ns() + int(self.delay_s * 1e9))
            deadline = time.monotonic() + self.wait_s
            while not self._stop and time.monotonic() < deadline and not any(
                    p.get_subscription_count() for p in self.publishers.values()):
                time.sleep(0.01)
            if any(p.get_subscription_count() for p in self.publishers.values()):
                # the other topics' subscribers (if any) match within MATCH_SETTLE_S of the first
                others = time.monotonic() + MATCH_SETTLE_S
                while not self._stop and time.monotonic() < others and not all(
                        p.get_subscription_count() for p in self.publishers.values()):
                    time.sleep(0.01)
                self._sleep_until(time.monotonic_ns() + int(READER_SETTLE_S * 1e9))
            while not self._stop:
                passes += 1
                wall0 = time.monotonic_ns()
                for conn, t_ns, data in self.reader.messages(self.connections, start=self.start_ns):
                    deadline = wall0 + int((t_ns - self.start_ns) / self.rate)
                    self._sleep_until(deadline)
                    if self._stop:
                        break
                    late_ns.append(time.monotonic_ns() - deadline)
                    self.publishers[conn.topic].publish(data)
                    published[conn.topic] += 1
                if not self.loop:
                    break
            if not self._stop:
                self._flush()
        finally:
            self.close()
        late = np.asarray(late_ns, dtype=float) / 1e3
        return PlayStats(published,
                         float(np.percentile(late, 50)) if late.size else float('nan'),
                         float(np.percentile(late, 99)) if late.size else float('nan'), passes)

    def _flush(self) -> None:
        """Before the node goes: let every reliable subscriber acknowledge the last messages
        (the middleware sends asynchronously; a writer destroyed at once can lose them), at most
        ``FLUSH_TIMEOUT_S`` in all, with a warning when that runs out."""
        from pprobot_interfaces.node_main import flush_publishers
        if not flush_publishers(self.node, FLUSH_TIMEOUT_S):
            print(f'play: a subscriber did not acknowledge every message within '
                  f'{FLUSH_TIMEOUT_S:g} s (it may miss the end of the bag)', file=sys.stderr)

    def _sleep_until(self, deadline_ns: int) -> None:
        """Wait for monotonic ``deadline_ns`` [ns], or until :meth:`stop`."""
        from pprobot_interfaces.realtime.scheduling import sleep_until
        sleep_until(deadline_ns, stopped=lambda: self._stop, max_sleep_s=0.1)

    def close(self) -> None:
        """Close the bag, destroy the node, shut the context down (idempotent)."""
        if self.context is None:
            return
        self.reader.close()
        self.node.destroy_node()
        self.context.try_shutdown()
        self.context = None


def add_arguments(p) -> None:
    """The ``pprobot play`` options."""
    p.add_argument('bag', help='bag directory')
    p.add_argument('--rate', type=float, default=1.0, help='speed factor (default 1.0)')
    p.add_argument('--start-offset', type=float, default=0.0,
                   help='skip this many seconds of the bag (default 0)')
    p.add_argument('--loop', action='store_true', help='start over at the end, until Ctrl-C')
    p.add_argument('--topics', nargs='+', default=None, metavar='TOPIC',
                   help='topics to play (relative names are under /pprobot; default: all)')
    p.add_argument('--exclude', nargs='+', default=None, metavar='TOPIC',
                   help='topics not to play')
    p.add_argument('--delay', type=float, default=0.5,
                   help='seconds between creating the publishers and the first message '
                        '(default 0.5)')
    p.add_argument('--wait', type=float, default=5.0,
                   help='then wait up to this many seconds for a subscriber to match '
                        '(default 5)')


def cmd_play(a) -> int:
    """Run ``pprobot play``; 0 at the end of the bag or on SIGINT, 2 on bad options."""
    player = Player(a.bag, a.rate, a.start_offset, a.loop, a.topics, a.exclude, a.delay, a.wait)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: player.stop())
    stats = player.run()
    total = sum(stats.published.values())
    print(f'play: {total} messages in {stats.passes} pass(es), lateness p50 '
          f'{stats.late_p50_us:.0f} us, p99 {stats.late_p99_us:.0f} us', file=sys.stdout)
    for topic, n in stats.published.items():
        print(f'  {topic:40s} {n:9d}')
    return 0
