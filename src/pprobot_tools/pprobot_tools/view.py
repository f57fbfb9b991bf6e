"""``pprobot view``: a read-only Foxglove WebSocket server relaying the graph's topics live, or a bag.

``pprobot view [--port 8765] [--host 127.0.0.1] [--bag BAG] [--image-rate-hz 30]
[--stream-rate-hz 100]``, then in Foxglove: *Open connection* -> *Foxglove WebSocket* ->
``ws://127.0.0.1:8765`` (and *Import layout* ``config/foxglove_layout.json``).

Channels (the server is foxglove-sdk's, protocol ``foxglove.sdk.v1``): one per relayed topic
(:func:`relayed_topics`: the camera image, ``end_effector_px``, ``reference_px``, ``motor_torques``,
``robot_markers``, ``joint_states_absolute`` and ``/diagnostics``), message encoding ``cdr``,
schema encoding ``ros2msg`` with the full message definition (the type's own fields, then every
type it uses, each after a ``MSG: pkg/Name`` separator, as rosbag2 writes it in mcap), so
Foxglove decodes the messages itself.  The bytes are rclpy's serialized messages, forwarded as
received (``raw`` subscriptions, nothing decoded).

Rate bounds: the subscriptions are polled (``take_message``), not run by an executor: a topic
faster than its bound (images: ``--image-rate-hz``; every other topic: ``--stream-rate-hz``) is
polled at the bound and only its newest sample is forwarded, so the 2 kHz ``motor_torques``
cost the viewer one message per 10 ms, never a callback per sample; slower topics (diagnostics
of every node, the set-point) are forwarded whole.  The viewer never publishes on the graph.

``--bag BAG`` serves a recorded bag instead, with its recorded timing (deadlines
``start + (t - t_first) / rate`` as ``pprobot play``), the same topics and bounds; when the bag
has no ``robot_markers`` they are drawn from its ``joint_states_absolute`` (and set-point,
tracked pixel) with the rig of ``--rig``, at 30 Hz.

Safe by default: it binds 127.0.0.1 unless ``--host`` says otherwise, and prints a warning for
any host that is not a loopback address.  Read-only: it advertises no capability (no
``clientPublish``, ``services``, ``parameters``); foxglove-sdk answers a client's ``advertise``,
data message, ``getParameters`` or ``setParameters`` with an error status and drops it, and the
listener counts anything that reaches it (:class:`ReadOnlyListener`).  Its ROS node offers no
service (no parameter services, no type-description service) and publishes nothing but rclpy's
own ``/rosout`` and ``/parameter_events``.  Exit: 0 on SIGINT / SIGTERM (or the bag's end), 2 on a bad argument.
"""
from __future__ import annotations

import ipaddress
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

__all__ = ['RelayedTopic', 'relayed_topics', 'RateGate', 'ros2msg_schema',
           'ReadOnlyListener', 'LiveRelay', 'BagRelay', 'is_loopback', 'add_arguments',
           'cmd_view', 'DEFAULT_PORT', 'MARKERS_RATE_HZ']

DEFAULT_PORT = 8765
MARKERS_RATE_HZ = 30.0
"""Rate of the markers drawn from a bag's joint states [Hz] (the node's default)."""


@dataclass(frozen=True)
class RelayedTopic:
    """One relayed topic: fully qualified name, message class, ROS type name, whether its rate
    bound is the image one, its nominal rate [Hz] (None: on change) and the QoS to subscribe."""

    topic: str
    msg_class: type
    msgtype: str
    image: bool
    nominal_hz: float | None
    qos: object


def relayed_topics() -> list[RelayedTopic]:
    """The topics ``pprobot view`` relays, in the contract's order, then ``robot_markers``."""
    from visualization_msgs.msg import MarkerArray

    from pprobot_interfaces.contract import CAMERA_IMAGE, DIAGNOSTICS, END_EFFECTOR_PX, \
        JOINT_STATES_ABSOLUTE, MOTOR_TORQUES, REFERENCE_PX, TOPICS, resolve_topic

    from .bagfile import msgtype_of
    from .robot_markers_node import ROBOT_MARKERS, markers_qos

    out = []
    for name in (CAMERA_IMAGE, END_EFFECTOR_PX, REFERENCE_PX, MOTOR_TORQUES,
                 JOINT_STATES_ABSOLUTE, DIAGNOSTICS):
        spec = TOPICS[name]
        out.append(RelayedTopic(spec.full_name, spec.msg_type, msgtype_of(spec.msg_type),
                                name == CAMERA_IMAGE, spec.rate_hz, spec.qos))
    out.append(RelayedTopic(resolve_topic(ROBOT_MARKERS), MarkerArray, msgtype_of(MarkerArray),
                            False, MARKERS_RATE_HZ, markers_qos()))
    return out


class RateGate:
    """At most one forwarded sample per ``1 / rate_hz`` (ROS-free decimation).

    Parameters
    ----------
    rate_hz : float
        Bound [Hz], > 0.
    """

    def __init__(self, rate_hz: float):
        if not rate_hz > 0:
            raise ValueError(f'rate must be > 0 Hz, got {rate_hz}')
        self.period_ns = int(round(1e9 / rate_hz))
        self._next_ns: int | None = None

    def due(self, t_ns: int) -> bool:
        """True (and the gate closes for one period) when a sample at ``t_ns`` may pass."""
        if self._next_ns is not None and t_ns < self._next_ns:
            return False
        # a late poll does not earn a burst: the next slot counts from now
        self._next_ns = t_ns + self.period_ns if self._next_ns is None or \
            t_ns - self._next_ns >= self.period_ns else self._next_ns + self.period_ns
        return True


def ros2msg_schema(msgtype: str):
    """``foxglove.Schema`` of ``msgtype`` (``pkg/msg/Name``): name ``pkg/msg/Name``, encoding
    ``ros2msg``, data = the dependency-complete definition (:func:`bagfile.msgdef_of`)."""
    import foxglove

    from .bagfile import msgdef_of

    text, _ = msgdef_of(msgtype)
    return foxglove.Schema(name=msgtype, encoding='ros2msg', data=text.encode())


def is_loopback(host: str) -> bool:
    """True for ``localhost`` and loopback addresses (127.0.0.0/8, ::1)."""
    if host == 'localhost':
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class ReadOnlyListener:
    """foxglove ServerListener that refuses every write: client channels, client messages,
    parameter reads and writes are counted (:attr:`refused`) and dropped.

    With no capability advertised, foxglove-sdk refuses those requests itself before calling
    a listener; this one is the second lock, and the count says whether the first held.
    """

    def __init__(self):
        self.refused = {'advertise': 0, 'message_data': 0, 'get_parameters': 0,
                        'set_parameters': 0}
        self.subscribed: set[str] = set()
        self._lock = threading.Lock()

    def _count(self, what: str) -> None:
        with self._lock:
            self.refused[what] += 1
        print(f'view: refused a client {what.replace("_", " ")}', file=sys.stderr)

    def on_subscribe(self, client, channel) -> None:
        with self._lock:
            self.subscribed.add(channel.topic)

    def on_unsubscribe(self, client, channel) -> None:
        with self._lock:
            self.subscribed.discard(channel.topic)

    def on_client_advertise(self, client, channel) -> None:
        self._count('advertise')

    def on_message_data(self, client, client_channel_id, data) -> None:
        self._count('message_data')

    def on_get_parameters(self, client, param_names, request_id=None):
        self._count('get_parameters')
        return []

    def on_set_parameters(self, client, parameters, request_id=None):
        self._count('set_parameters')
        return []


def _channels(topics: list[RelayedTopic], context=None) -> dict:
    import foxglove

    return {t.topic: foxglove.Channel(t.topic, message_encoding='cdr',
                                      schema=ros2msg_schema(t.msgtype), context=context)
            for t in topics}


def _gate_for(t: RelayedTopic, image_rate_hz: float, stream_rate_hz: float) -> RateGate | None:
    """The gate of a topic faster than its bound, None for a topic forwarded whole."""
    bound = image_rate_hz if t.image else stream_rate_hz
    if t.nominal_hz is None or t.nominal_hz <= bound:
        return None
    return RateGate(bound)


class LiveRelay:
    """Relays the graph's topics to foxglove channels (see the module docstring).

    Parameters
    ----------
    image_rate_hz, stream_rate_hz : float
        Rate bounds [Hz].
    context : foxglove.Context, optional
        Channels' context (default: the global one, which ``start_server`` serves).
    domain_id : int, optional
        ROS domain (default ``ROS_DOMAIN_ID``).
    """

    MAX_POLL_S = 0.005
    """Longest wait between two polls [s]; shorter for bounds above 100 Hz (half a period)."""

    def __init__(self, image_rate_hz: float = 30.0, stream_rate_hz: float = 100.0, context=None,
                 domain_id: int | None = None):
        import rclpy
        from rclpy.parameter import Parameter
        from rclpy.signals import SignalHandlerOptions

        from pprobot_interfaces.realtime import PolledCallbackGroup

        for name, v in (('--image-rate-hz', image_rate_hz), ('--stream-rate-hz', stream_rate_hz)):
            if not v > 0:
                raise ValueError(f'{name} must be > 0 Hz, got {v}')
        self.topics = relayed_topics()
        self.channels = _channels(self.topics, context)
        self.forwarded = {t.topic: 0 for t in self.topics}
        self.taken = {t.topic: 0 for t in self.topics}
        self.poll_s = min(self.MAX_POLL_S, 0.5 / max(image_rate_hz, stream_rate_hz))
        self._stop = threading.Event()
        self.context = rclpy.Context()
        kwargs = {} if domain_id is None else {'domain_id': int(domain_id)}
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO, **kwargs)
        # no services at all: neither parameters nor the type-description service
        self.node = rclpy.create_node(
            'viewer', namespace='/pprobot', context=self.context, start_parameter_services=False,
            parameter_overrides=[Parameter('start_type_description_service', value=False)])
        group = PolledCallbackGroup()
        self._polled = []
        for t in self.topics:
            sub = self.node.create_subscription(t.msg_class, t.topic, lambda _: None, t.qos,
                                                callback_group=group, raw=True)
            gate = _gate_for(t, image_rate_hz, stream_rate_hz)
            self._polled.append((t, sub, gate))

    def stop(self) -> None:
        """Ask :meth:`run` to return (safe in a signal handler)."""
        self._stop.set()

    def poll_once(self, now_ns: int) -> None:
        """Take what is due and forward it: the newest sample of a gated topic whose gate is
        open, every queued sample of the others."""
        for t, sub, gate in self._polled:
            if gate is not None and not gate.due(now_ns):
                continue
            newest = None
            while True:
                got = sub.handle.take_message(t.msg_class, True)
                if got is None:
                    break
                self.taken[t.topic] += 1
                if gate is None:
                    self.channels[t.topic].log(got[0], log_time=time.time_ns())
                    self.forwarded[t.topic] += 1
                else:
                    newest = got[0]
            if newest is not None:
                self.channels[t.topic].log(newest, log_time=time.time_ns())
                self.forwarded[t.topic] += 1

    def run(self) -> None:
        """Poll until :meth:`stop`; then destroy the node."""
        try:
            while not self._stop.is_set():
                self.poll_once(time.monotonic_ns())
                self._stop.wait(self.poll_s)
        finally:
            self.close()

    def close(self) -> None:
        """Destroy the node and shut its context down (idempotent)."""
        if self.context is None:
            return
        self.node.destroy_node()
        self.context.try_shutdown()
        self.context = None


class BagRelay:
    """Serves a bag's relayed topics with the recorded timing (see the module docstring).

    Parameters
    ----------
    bag : str or Path
        Bag directory.
    rig_files : list of str or Path
        Rig parameter files (camera model and geometry of the markers drawn from joint states).
    image_rate_hz, stream_rate_hz : float
        Rate bounds [Hz].
    rate : float
        Speed factor.
    loop : bool
        Start over at the end, until stopped.
    context : foxglove.Context, optional
    """

    def __init__(self, bag, rig_files, image_rate_hz: float = 30.0, stream_rate_hz: float = 100.0,
                 rate: float = 1.0, loop: bool = False, context=None):
        from pprobot_interfaces.contract import JOINT_STATES_ABSOLUTE, resolve_topic
        from pprobot_model.rig import Rig

        from .bagfile import open_reader

        for name, v in (('--image-rate-hz', image_rate_hz), ('--stream-rate-hz', stream_rate_hz),
                        ('--rate', rate)):
            if not v > 0:
                raise ValueError(f'{name} must be > 0, got {v}')
        self.rig = Rig.from_file(*rig_files)
        self.rate, self.loop = float(rate), loop
        self.reader = open_reader(bag)
        present = {c.topic for c in self.reader.connections}
        wanted = relayed_topics()
        self.markers_topic = wanted[-1].topic
        self.draw_markers = self.markers_topic not in present and \
            resolve_topic(JOINT_STATES_ABSOLUTE) in present
        topics = [t for t in wanted if t.topic in present or
                  (t.topic == self.markers_topic and self.draw_markers)]
        if not topics:
            self.reader.close()
            raise ValueError(f'{bag}: none of the relayed topics is in the bag '
                             f'(it has {", ".join(sorted(present))})')
        self.topics = topics
        self.channels = _channels(topics, context)
        self.gates = {t.topic: _gate_for(t, image_rate_hz, stream_rate_hz) for t in topics}
        self.marker_gate = RateGate(min(MARKERS_RATE_HZ, stream_rate_hz))
        self.connections = [c for c in self.reader.connections if c.topic in self.channels]
        self.forwarded = {t.topic: 0 for t in topics}
        self.passes = 0
        self._stop = threading.Event()
        self._pixels: dict[str, object] = {}
        from .robot_markers import MarkerArrayWriter
        self._writer = MarkerArrayWriter()

    def stop(self) -> None:
        self._stop.set()

    def _draw(self, data: bytes, t_ns: int) -> bytes | None:
        """Serialized MarkerArray of a recorded joint_states_absolute, or None if rejected."""
        from rclpy.serialization import deserialize_message
        from sensor_msgs.msg import JointState

        from pprobot_interfaces import ACTIVE_JOINTS, PASSIVE_JOINTS, MessageRejected, \
            joint_state_to_array
        from pprobot_model.mechanism import mechanism_drawing

        msg = deserialize_message(data, JointState)
        try:
            d = mechanism_drawing(self.rig, joint_state_to_array(msg, ACTIVE_JOINTS),
                                  joint_state_to_array(msg, PASSIVE_JOINTS),
                                  self._pixels.get('reference'), self._pixels.get('tracked'))
        except (MessageRejected, ValueError):
            return None
        return self._writer.serialize(d, t_ns)

    def _note_pixel(self, topic: str, data: bytes) -> None:
        from geometry_msgs.msg import PointStamped
        from rclpy.serialization import deserialize_message

        from pprobot_interfaces.contract import END_EFFECTOR_PX, REFERENCE_PX, resolve_topic

        key = {resolve_topic(REFERENCE_PX): 'reference', resolve_topic(END_EFFECTOR_PX): 'tracked'}
        if topic in key:
            p = deserialize_message(data, PointStamped).point
            self._pixels[key[topic]] = (p.x, p.y)

    def run(self) -> None:
        """Serve the bag (all passes) until its end or :meth:`stop`; closes the bag."""
        from pprobot_interfaces.contract import JOINT_STATES_ABSOLUTE, resolve_topic

        absolute = resolve_topic(JOINT_STATES_ABSOLUTE)
        start = self.reader.start_time
        try:
            while not self._stop.is_set():
                self.passes += 1
                wall0 = time.monotonic_ns()
                for conn, t_ns, data in self.reader.messages(self.connections):
                    deadline = wall0 + int((t_ns - start) / self.rate)
                    while not self._stop.is_set():
                        remaining = (deadline - time.monotonic_ns()) / 1e9
                        if remaining <= 0:
                            break
                        self._stop.wait(min(remaining, 0.1))
                    if self._stop.is_set():
                        break
                    self._note_pixel(conn.topic, data)
                    gate = self.gates[conn.topic]
                    if gate is None or gate.due(t_ns):
                        self.channels[conn.topic].log(data, log_time=t_ns)
                        self.forwarded[conn.topic] += 1
                    if self.draw_markers and conn.topic == absolute and self.marker_gate.due(t_ns):
                        markers = self._draw(data, t_ns)
                        if markers is not None:
                            self.channels[self.markers_topic].log(markers, log_time=t_ns)
                            self.forwarded[self.markers_topic] += 1
                if not self.loop:
                    break
        finally:
            self.reader.close()


def add_arguments(p, default_rig: Path) -> None:
    """The ``pprobot view`` options."""
    p.add_argument('--port', type=int, default=DEFAULT_PORT,
                   help=f'TCP port (default {DEFAULT_PORT}; 0: any free port)')
    p.add_argument('--host', default='127.0.0.1',
                   help='address to bind (default 127.0.0.1; any other prints a warning)')
    p.add_argument('--bag', default=None, help='serve this recorded bag instead of the live graph')
    p.add_argument('--loop', action='store_true', help='with --bag: start over at the end')
    p.add_argument('--rate', type=float, default=1.0, help='with --bag: speed factor (default 1)')
    p.add_argument('--rig', nargs='+', default=[str(default_rig)], metavar='FILE',
                   help='with --bag: rig parameter file(s) for the markers drawn from joint states')
    p.add_argument('--image-rate-hz', type=float, default=30.0,
                   help='bound of the camera image rate [Hz] (default 30)')
    p.add_argument('--stream-rate-hz', type=float, default=100.0,
                   help='bound of every other topic\'s rate [Hz] (default 100)')


def cmd_view(a) -> int:
    """Run ``pprobot view``; 0 on SIGINT / SIGTERM or at the bag's end, 2 on bad arguments."""
    import foxglove

    if not 0 <= a.port <= 65535:
        raise ValueError(f'--port must be 0..65535, got {a.port}')
    for name, v in (('--image-rate-hz', a.image_rate_hz), ('--stream-rate-hz', a.stream_rate_hz)):
        if not v > 0:
            raise ValueError(f'{name} must be > 0 Hz, got {v}')
    if a.bag is not None and not Path(a.bag).is_dir():
        raise FileNotFoundError(f'--bag: no bag directory {a.bag}')
    if not is_loopback(a.host):
        print(f'view: WARNING: listening on {a.host}, not the loopback address: anyone who can '
              f'reach it sees the rig (read-only). Use --host 127.0.0.1 on a shared network.',
              file=sys.stderr)
    relay = BagRelay(a.bag, a.rig, a.image_rate_hz, a.stream_rate_hz, a.rate, a.loop) \
        if a.bag is not None else LiveRelay(a.image_rate_hz, a.stream_rate_hz)
    listener = ReadOnlyListener()
    try:
        server = foxglove.start_server(name='pprobot', host=a.host, port=a.port, capabilities=[],
                                       server_listener=listener, services=None)
    except Exception as exc:  # foxglove raises RuntimeError for an address in use
        if isinstance(relay, LiveRelay):
            relay.close()
        print(f'pprobot view: --port {a.port}: cannot listen on {a.host}: {exc}', file=sys.stderr)
        return 2
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: relay.stop())
    source = f'bag {a.bag}' if a.bag is not None else 'the live graph'
    print(f'view: serving {source} on ws://{a.host}:{server.port} (read-only, '
          f'{len(relay.channels)} channels, images <= {a.image_rate_hz:g} Hz, '
          f'other streams <= {a.stream_rate_hz:g} Hz)', flush=True)
    try:
        relay.run()
    finally:
        server.stop()
    print('view: forwarded ' + ', '.join(f'{t} {n}' for t, n in relay.forwarded.items()))
    refused = sum(listener.refused.values())
    if refused:
        print(f'view: refused client requests: {listener.refused}')
    return 0
