"""``pprobot record OUT``: record the graph's topics, as received, into a rosbag2 bag.

Every ``/pprobot`` topic of the contract and ``/diagnostics`` (or the topics given) are subscribed
raw (``raw=True``: the CDR bytes as they came off the wire, never deserialised), cut to their
canonical CDR length (:mod:`pprobot_tools.canonical`: rclpy's JointState carries 8 bytes after
its last field that rosbags' strict reader refuses) and written through
:class:`~pprobot_tools.bagfile.CheckpointWriter` (rosbags' rosbag2 writer, mcap by default,
sqlite3 on request).  Without ``--topics``, other topics that appear under ``/pprobot``
are recorded too when the rosbags type store knows their type.

How it keeps up (docs/ARCHITECTURE.md §7: an executor costs far more than the work): no executor.  The loop
sleeps to absolute 50 ms deadlines and drains every subscription with ``take_message``, sorts the
batch by the DDS receive time (the bag's timestamps; the newest :data:`HOLD_BACK_S` wait for the
next batch, so the bag is in that order throughout) and writes it in one call
(:meth:`~pprobot_tools.bagfile.CheckpointWriter.write_many`).  Each subscription keeps
``0.5 s`` of messages in its history, so a stall of the loop (disk, CPU contention) loses nothing.
Drops are counted from gaps in the publisher's sequence numbers (topics with one publisher).

QoS: a contract topic is subscribed with the contract's reliability and durability (compatible
with its publishers by construction; transient-local ``reference_px`` gets the latched value); a
topic outside the contract with what its publishers offer (reliable / transient-local only when
every publisher is).  The bag's ``offered_qos_profiles`` are the discovered publishers' profiles.

Durability: a checkpoint every ``--checkpoint`` s (0.5 s) makes the bag readable as it stands (see
:mod:`pprobot_tools.bagfile`), so a SIGKILL loses at most that much and the messages held back
for order (:data:`HOLD_BACK_S`); SIGINT or SIGTERM close a complete bag.  ``OUT`` must not
exist.  Progress (messages and rates per topic, drops) every ``--progress`` s on stdout, and
``record: first message on <topic>`` when a topic starts.
"""
from __future__ import annotations

import bisect
import math
import operator
import signal
import sys
import time
from dataclasses import dataclass
from itertools import repeat
from pathlib import Path

from .bagfile import CheckpointWriter, msg_class_of, msgdef_of, msgtype_of, qos_to_bag
from .canonical import Canonicalizer

__all__ = ['TopicRecord', 'Recorder', 'resolve_topics', 'add_arguments', 'cmd_record']

POLL_PERIOD_S = 0.05
"""Period of the take loop, s: 50 ms, ~330 messages a batch at the graph's rates (each wake-up
starts with cold caches; bench/recorder.py, alternating runs, 2026-12-21: 2 ms took 27.5 % of a
core against 24.4 % at 10 ms, 4 runs each; 10 ms 26.3 % against 22.1 % at 50 ms, 5 runs each).
Well inside the subscriptions' :data:`BUFFER_S`."""
BUFFER_S = 0.5
"""Each subscription's history holds this long of messages at the topic's nominal rate, s."""
GRAPH_POLL_S = 1.0
"""Period of the graph look-up (new publishers and topics), s."""
HOLD_BACK_S = 0.1
"""A drain writes the messages received more than this long before it began and keeps the
newer ones for the next, s (:meth:`Recorder._drain`): far longer than the middleware takes from
stamping a message at its arrival to queueing it, even on a loaded host."""
HOLD_BACK_NS = int(HOLD_BACK_S * 1e9)

_first = operator.itemgetter(0)
_receive_time = operator.itemgetter(1)
"""The receive time of a ``(connection, time, data)`` item."""


@dataclass
class TopicRecord:
    """Recording state of one topic.

    Attributes
    ----------
    name : str
        Fully qualified topic name.
    msgtype : str
        ROS type name, ``pkg/msg/Name``.
    count : int
        Messages written.
    drops : int
        Messages the publisher sent after the first one received that never arrived
        (sequence-number gaps; counted only while the topic has a single publisher).
    canonical : Canonicalizer
        Cuts each message to its canonical CDR length before it is written, and counts.
    """

    name: str
    msgtype: str
    msg_class: type
    subscription: object = None
    connection: object = None
    count: int = 0
    drops: int = 0
    last_seq: int | None = None
    single_publisher: bool = True
    count_at_progress: int = 0
    bytes: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    canonical: Canonicalizer | None = None

    def __post_init__(self):
        if self.canonical is None:
            self.canonical = Canonicalizer(self.msgtype)

    def account(self, stamps: list, seqs: list, datas: list) -> None:
        """Count one drain's messages of the topic: their receive times [ns] and publication
        sequence numbers (None where the middleware gives none) in the order taken, and the
        bytes written.  The drops are counted in the order the messages are written (by receive
        time)."""
        self.count += len(stamps)
        self.bytes += sum(map(len, datas))
        if self.first_ns is None:
            self.first_ns = min(stamps)
        self.last_ns = max(stamps)
        if any(map(operator.gt, stamps, stamps[1:])):
            seqs = [seq for _, seq in sorted(zip(stamps, seqs), key=_first)]
        last, drops, single = self.last_seq, 0, self.single_publisher
        for seq in seqs:
            if seq is None:
                continue
            if last is not None and single and seq > last + 1:
                drops += seq - last - 1
            last = seq
        self.last_seq = last
        self.drops += drops


def _qos(spec, lockstep: bool):
    """The QoS to record ``spec``'s topic with: the contract's, or the lockstep graph's."""
    from pprobot_interfaces.contract import (DIAGNOSTICS, REFERENCE_PX, lockstep_latched_qos,
                                             lockstep_qos)
    if not lockstep or spec.name == DIAGNOSTICS:
        return spec.qos
    return lockstep_latched_qos() if spec.name == REFERENCE_PX else lockstep_qos()


def resolve_topics(names) -> list[str]:
    """Fully qualified names of ``names`` (relative ones are under ``/pprobot``), deduplicated."""
    from pprobot_interfaces.contract import resolve_topic

    out = []
    for n in names:
        full = resolve_topic(n.strip())
        if full not in out:
            out.append(full)
    return out


def _contract_by_full_name() -> dict:
    from pprobot_interfaces.contract import TOPICS

    return {spec.full_name: spec for spec in TOPICS.values()}


class Recorder:
    """Records topics raw into a new bag; :meth:`run` until stopped or a duration elapsed.

    Parameters
    ----------
    out : str or Path
        Bag directory to create (must not exist).
    storage : {'mcap', 'sqlite3'}
        Storage plugin.
    topics : list of str, optional
        Topics to record (default: every contract topic, plus others under ``/pprobot``).
    checkpoint_s : float
        Period of the checkpoints (bounds what a SIGKILL loses), s.
    progress_s : float
        Period of the progress lines (0: none), s.
    out_stream : file
        Where progress goes.
    domain_id : int, optional
        ROS domain (default: ``ROS_DOMAIN_ID``).
    lockstep : bool
        Subscribe to the graph's streams reliably, as a lockstep graph publishes them
        (:func:`~pprobot_interfaces.contract.lockstep_qos`), so the bag holds every tick.
    """

    def __init__(self, out, storage: str = 'mcap', topics=None, checkpoint_s: float = 0.5,
                 progress_s: float = 5.0, out_stream=sys.stdout, domain_id: int | None = None,
                 lockstep: bool = False):
        import rclpy
        from rclpy.signals import SignalHandlerOptions

        if not checkpoint_s > 0:
            raise ValueError(f'--checkpoint must be > 0 s, got {checkpoint_s}')
        if not progress_s >= 0:
            raise ValueError(f'--progress must be >= 0 s, got {progress_s}')
        self.out = Path(out)
        if self.out.exists():
            raise FileExistsError(f'{self.out} exists: not overwriting it')
        self.checkpoint_s = float(checkpoint_s)
        self.progress_s = float(progress_s)
        self.stream = out_stream
        self._held: list = []                   # taken, newer than the last drain's cut
        self.explicit = topics is not None
        self.wanted = resolve_topics(topics) if topics is not None else \
            [spec.full_name for spec in _contract_by_full_name().values()]
        self.records: dict[str, TopicRecord] = {}
        self._stop = False
        self.context = rclpy.Context()
        kwargs = {} if domain_id is None else {'domain_id': int(domain_id)}
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO, **kwargs)
        self.node = rclpy.create_node('recorder', namespace='/pprobot', context=self.context,
                                      start_parameter_services=False)
        self.writer = CheckpointWriter(self.out, storage)
        self.writer.open()
        for name in self.wanted:
            spec = _contract_by_full_name().get(name)
            if spec is not None:
                self._subscribe(name, spec.msg_type, _qos(spec, lockstep), spec.rate_hz)
        self._poll_graph()

    # --- subscriptions and connections ------------------------------------------------------------
    def _subscribe(self, name: str, msg_class, qos, rate_hz) -> None:
        from rclpy.qos import HistoryPolicy

        rate = rate_hz if rate_hz else 10.0
        qos.history = HistoryPolicy.KEEP_LAST
        qos.depth = max(int(qos.depth), int(math.ceil(rate * BUFFER_S)), 10)
        rec = TopicRecord(name, msgtype_of(msg_class), msg_class)
        rec.subscription = self.node.create_subscription(msg_class, name, lambda _: None, qos,
                                                         raw=True)
        self.records[name] = rec

    def _offered(self, name: str) -> list:
        return [qos_to_bag(info.qos_profile)
                for info in self.node.get_publishers_info_by_topic(name)]

    def _connect(self, rec: TopicRecord, offered: list) -> None:
        if not offered:
            spec = _contract_by_full_name().get(rec.name)
            offered = [qos_to_bag(spec.qos)] if spec is not None else []
        msgdef, rihs01 = msgdef_of(rec.msgtype)
        rec.connection = self.writer.add_connection(
            rec.name, rec.msgtype, msgdef=msgdef, rihs01=rihs01, offered_qos_profiles=offered)

    def _adapted_qos(self, name: str):
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

        infos = self.node.get_publishers_info_by_topic(name)
        reliable = bool(infos) and all(
            i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
        latched = bool(infos) and all(
            i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
        return QoSProfile(
            depth=10,
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)

    def _poll_graph(self) -> None:
        """Subscribe newly appeared topics; give topics whose publishers appeared a connection."""
        for rec in self.records.values():
            n = self.node.count_publishers(rec.name)
            rec.single_publisher = n <= 1
            if rec.connection is None and n > 0:
                self._connect(rec, self._offered(rec.name))
        names_types = dict(self.node.get_topic_names_and_types())
        candidates = self.wanted if self.explicit else [
            n for n in names_types if n.startswith('/pprobot/')]
        for name in candidates:
            if name in self.records or name not in names_types:
                continue
            types = names_types[name]
            try:
                if len(types) != 1:
                    raise ValueError(f'{len(types)} types on the topic: {types}')
                msg_class = msg_class_of(types[0])
                msgdef_of(types[0])
            except ValueError as exc:
                if name not in getattr(self, '_warned', set()):
                    self._warned = getattr(self, '_warned', set()) | {name}
                    print(f'record: not recording {name}: {exc}', file=sys.stderr)
                continue
            self._subscribe(name, msg_class, self._adapted_qos(name), None)

    # --- the loop ---------------------------------------------------------------------------------
    def stop(self) -> None:
        """Ask :meth:`run` to close the bag and return (safe in a signal handler)."""
        self._stop = True

    def _drain(self, final: bool = False) -> int:
        """Take every queued message of every topic; write, in one batch in the order of their
        receive times, those received more than :data:`HOLD_BACK_S` before the drain began (all
        of them when ``final``) and keep the others for the next drain; returns how many were
        written.

        The topics are taken one after the other, so a message of a topic already taken can
        arrive, stamped earlier than one taken later, before the drain ends: written at once it
        would follow that one in the bag.  Held back, every message written is older than the
        cut and every message of the next batch newer (anything older was queued when the
        drain began), so the bag is in receive-time order across batches too: a bag cut after
        its last intact chunk (:func:`~pprobot_tools.bagfile.repair`) has no index, and
        rosbags reads an unindexed MCAP file only in timestamp order.
        """
        time_ns = time.time_ns
        cut_ns = time_ns() - HOLD_BACK_NS
        items, self._held = self._held, []
        for rec in self.records.values():
            take, msg_type = rec.subscription.handle.take_message, rec.msg_class
            taken = []
            while (message := take(msg_type, True)) is not None:
                taken.append(message)
            if not taken:
                continue
            if rec.connection is None:
                self._connect(rec, self._offered(rec.name))
            infos = [info for _, info in taken]
            stamps = [info.get('received_timestamp') or time_ns() for info in infos]
            datas = list(map(rec.canonical, [data for data, _ in taken]))
            if rec.first_ns is None:
                print(f'record: first message on {rec.name}', file=self.stream, flush=True)
            rec.account(stamps, [info.get('publication_sequence_number') for info in infos], datas)
            items.extend(zip(repeat(rec.connection), stamps, datas))
        if not items:
            return 0
        items.sort(key=_receive_time)          # stable: a topic's messages keep their order
        if not final:
            n = bisect.bisect_left(items, cut_ns, key=_receive_time)
            items, self._held = items[:n], items[n:]
            if not items:
                return 0
        self.writer.write_many(items)
        return len(items)

    def run(self, duration_s: float | None = None) -> dict:
        """Record until :meth:`stop` (SIGINT/SIGTERM) or ``duration_s``; close the bag.

        Returns
        -------
        dict
            :meth:`summary` of the closed bag.
        """
        import gc

        from pprobot_interfaces.realtime.scheduling import sleep_until

        gc.collect()
        gc.freeze()                            # start-up objects never scanned again
        t_start = time.monotonic()
        t_end = math.inf if duration_s is None else t_start + duration_s
        next_tick = t_start
        next_checkpoint = t_start + self.checkpoint_s
        next_graph = t_start + min(0.25, GRAPH_POLL_S)
        next_progress = t_start + self.progress_s if self.progress_s else math.inf
        self._progress_t = t_start
        print(f'record: {self.out} ({self.writer.storage_plugin.name.lower()}), '
              f'{len(self.records)} topics subscribed', file=self.stream, flush=True)
        try:
            while not self._stop:
                self._drain()
                now = time.monotonic()
                if now >= t_end:
                    break
                if now >= next_checkpoint:
                    self.writer.checkpoint()
                    next_checkpoint += self.checkpoint_s * max(
                        1, math.ceil((now - next_checkpoint) / self.checkpoint_s))
                if now >= next_graph:
                    self._poll_graph()
                    next_graph = now + GRAPH_POLL_S
                if now >= next_progress:
                    self._print_progress(now - t_start)
                    next_progress += self.progress_s
                next_tick += POLL_PERIOD_S
                if next_tick > time.monotonic():
                    sleep_until(int(next_tick * 1e9))
                else:
                    next_tick = time.monotonic()   # behind: drain again at once, no catch-up burst
            self._drain(final=True)
        finally:
            self.writer.close()
            self.close_ros()
        self.elapsed_s = time.monotonic() - t_start
        summary = self.summary()
        self._print_summary(summary)
        return summary

    def close_ros(self) -> None:
        """Destroy the node and shut the context down (idempotent)."""
        if self.context is None:
            return
        self.node.destroy_node()
        self.context.try_shutdown()
        self.context = None

    # --- reporting --------------------------------------------------------------------------------
    def summary(self) -> dict:
        """Per topic: ``count``, ``drops``, ``rate_hz`` (first to last message), ``msgtype``,
        ``bytes`` (as written) and ``canonical``: messages ``cut`` to their canonical CDR length,
        ``bytes_dropped``, ``nonzero_surplus``, ``kept`` (see :mod:`pprobot_tools.canonical`)."""
        topics = {}
        for rec in self.records.values():
            span = (rec.last_ns - rec.first_ns) / 1e9 if rec.count > 1 else 0.0
            topics[rec.name] = {
                'msgtype': rec.msgtype, 'count': rec.count, 'drops': rec.drops,
                'rate_hz': (rec.count - 1) / span if span > 0 else None, 'bytes': rec.bytes,
                'canonical': {'cut': rec.canonical.cut, 'bytes_dropped': rec.canonical.bytes_dropped,
                              'nonzero_surplus': rec.canonical.nonzero_surplus,
                              'kept': rec.canonical.kept}}
        return {'bag': str(self.out), 'topics': topics,
                'messages': sum(r.count for r in self.records.values()),
                'drops': sum(r.drops for r in self.records.values())}

    def _print_progress(self, elapsed_s: float) -> None:
        now = time.monotonic()
        dt = max(now - self._progress_t, 1e-9)
        self._progress_t = now
        total = sum(r.count for r in self.records.values())
        mb = sum(r.bytes for r in self.records.values()) / 1e6
        lines = [f'record: {elapsed_s:7.1f} s  {total} messages  {mb:.1f} MB']
        for rec in self.records.values():
            rate = (rec.count - rec.count_at_progress) / dt
            rec.count_at_progress = rec.count
            lines.append(f'  {rec.name:40s} {rec.count:9d}  {rate:8.1f} Hz  drops {rec.drops}')
        print('\n'.join(lines), file=self.stream, flush=True)

    def _print_summary(self, summary: dict) -> None:
        lines = [f'record: closed {summary["bag"]} after {self.elapsed_s:.1f} s: '
                 f'{summary["messages"]} messages, {summary["drops"]} dropped']
        for name, t in summary['topics'].items():
            rate = f'{t["rate_hz"]:.1f} Hz' if t['rate_hz'] else '-'
            lines.append(f'  {name:40s} {t["count"]:9d}  {rate:>10s}  drops {t["drops"]}')
        cut = [t['canonical'] for t in summary['topics'].values()]
        lines.append(f'  cut to the canonical CDR length: {sum(c["cut"] for c in cut)} messages, '
                     f'{sum(c["bytes_dropped"] for c in cut)} bytes; left as they were: '
                     f'{sum(c["kept"] for c in cut)}; non-zero bytes cut from '
                     f'{sum(c["nonzero_surplus"] for c in cut)}')
        print('\n'.join(lines), file=self.stream, flush=True)


def add_arguments(p) -> None:
    """The ``pprobot record`` options."""
    p.add_argument('out', help='bag directory to create (must not exist)')
    p.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap',
                   help='storage plugin (default mcap)')
    p.add_argument('--topics', nargs='+', default=None, metavar='TOPIC',
                   help='topics to record; relative names are under /pprobot '
                        '(default: every /pprobot topic and /diagnostics)')
    p.add_argument('--duration', type=float, default=None,
                   help='stop after this many seconds (default: until SIGINT/SIGTERM)')
    p.add_argument('--checkpoint', type=float, default=0.5,
                   help='seconds between checkpoints: a SIGKILL loses at most this (default 0.5)')
    p.add_argument('--progress', type=float, default=5.0,
                   help='seconds between progress lines, 0 for none (default 5)')
    p.add_argument('--lockstep', action='store_true',
                   help='subscribe reliably, as a lockstep graph publishes (every tick in the bag)')


def cmd_record(a) -> int:
    """Run ``pprobot record``; 0 once the bag is closed, 2 if ``OUT`` exists or on bad options."""
    if a.duration is not None and not a.duration > 0:
        raise ValueError('--duration must be > 0 s')
    if Path(a.out).exists():
        raise FileExistsError(f'{a.out} exists: not overwriting it')
    recorder = Recorder(a.out, a.storage, a.topics, a.checkpoint, a.progress,
                        lockstep=a.lockstep)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: recorder.stop())
    recorder.run(a.duration)
    return 0
