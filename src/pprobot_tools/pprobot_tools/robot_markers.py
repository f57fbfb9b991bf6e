"""``visualization_msgs/MarkerArray`` of the mechanism: :class:`pprobot_model.mechanism.MechanismDrawing`
as markers in the frame ``pprobot_base`` (the robot plane at z = 0, metres).

One marker per part, each with a namespace and a fixed id so a viewer replaces it every frame:

| ns | type | what |
|---|---|---|
| ``base`` | LINE_STRIP | the base triangle A_1 A_2 A_3 A_1 |
| ``proximal_links`` | LINE_LIST | A_i P_i |
| ``distal_links`` | LINE_LIST | P_i E_i (E_i from the measured passive angles) |
| ``active_joints`` | SPHERE_LIST | A_i |
| ``passive_joints`` | SPHERE_LIST | P_i |
| ``end_effector`` | SPHERE | X = fk(theta) |
| ``set_point`` | SPHERE | the unprojected reference_px (absent until one arrives) |
| ``tracked`` | SPHERE | the unprojected end_effector_px (absent until one arrives) |
| ``camera_fov`` | LINE_STRIP | the image rectangle on the plane |
| ``camera_frustum`` | LINE_LIST | camera origin to the four corners |
| ``camera_frame`` | LINE_LIST | x_c (red), y_c (green), z_c (blue) of the camera frame |
| ``image_axes`` | LINE_LIST | the image's column (x_i, red) and row (y_i, green) axes |
| ``labels`` | TEXT_VIEW_FACING | A_i, camera |
"""
from __future__ import annotations

import struct

import numpy as np
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from pprobot_interfaces.contract import ROBOT_FRAME
from pprobot_interfaces import ns_to_stamp

__all__ = ['COLOURS', 'LINK_WIDTH_M', 'JOINT_DIAMETER_M', 'make_marker_array', 'marker_geometry',
           'MarkerArrayWriter', 'marker_points', 'plot_marker_array']

LINK_WIDTH_M = 0.008
"""Line width of the links [m]."""
JOINT_DIAMETER_M = 0.016
"""Diameter of the joint spheres [m]."""

COLOURS = {
    'base': (0.45, 0.45, 0.45, 1.0), 'proximal_links': (0.12, 0.35, 0.80, 1.0),
    'distal_links': (0.95, 0.55, 0.10, 1.0), 'active_joints': (0.1, 0.1, 0.1, 1.0),
    'passive_joints': (0.85, 0.85, 0.85, 1.0), 'end_effector': (0.85, 0.10, 0.10, 1.0),
    'set_point': (0.10, 0.70, 0.20, 0.9), 'tracked': (0.0, 0.75, 0.85, 0.9),
    'camera_fov': (0.95, 0.85, 0.10, 1.0), 'camera_frustum': (0.95, 0.85, 0.10, 0.35),
    'labels': (1.0, 1.0, 1.0, 1.0),
}
"""RGBA of each marker namespace (the axes use red / green / blue per axis)."""

_RED, _GREEN, _BLUE = (0.9, 0.1, 0.1, 1.0), (0.1, 0.8, 0.1, 1.0), (0.15, 0.3, 1.0, 1.0)
_AXIS_M = 0.05


def _p(xy, z: float = 0.0) -> Point:
    return Point(x=float(xy[0]), y=float(xy[1]), z=float(xy[2]) if len(xy) > 2 else z)


def _c(rgba) -> ColorRGBA:
    return ColorRGBA(r=float(rgba[0]), g=float(rgba[1]), b=float(rgba[2]), a=float(rgba[3]))


def _marker(ns: str, mid: int, mtype: int, stamp, scale, colour=None) -> Marker:
    m = Marker()
    m.header.frame_id = ROBOT_FRAME
    m.header.stamp = stamp
    m.ns, m.id, m.type, m.action = ns, mid, mtype, Marker.ADD
    m.pose.orientation.w = 1.0
    m.scale.x, m.scale.y, m.scale.z = (float(s) for s in scale)
    m.color = _c(colour or COLOURS.get(ns, (1.0, 1.0, 1.0, 1.0)))
    return m


def _sphere(ns: str, mid: int, stamp, xy, diameter: float) -> Marker:
    m = _marker(ns, mid, Marker.SPHERE, stamp, (diameter,) * 3)
    m.pose.position = _p(xy)
    return m


def marker_geometry(drawing) -> dict:
    """Every coordinate of the markers of ``drawing``, by namespace: (k, 3) arrays [m] in the
    order the markers list them (a sphere is one point; ``labels`` one point per label), None
    for an absent part (no set-point, no tracked pixel yet)."""
    d = drawing

    def xyz(points, z=0.0):
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        return np.column_stack([p, np.full(len(p), z)])

    o, ex, ey = d.image_axes
    tips = d.camera_origin + _AXIS_M * d.camera_axes
    return {
        'base': xyz([*d.base, d.base[0]]),
        'proximal_links': xyz([q for a, e in zip(d.base, d.elbows) for q in (a, e)]),
        'distal_links': xyz([q for e, t in zip(d.elbows, d.distal_ends) for q in (e, t)]),
        'active_joints': xyz(d.base),
        'passive_joints': xyz(d.elbows),
        'end_effector': xyz(d.end_effector),
        'set_point': None if d.set_point is None else xyz(d.set_point),
        'tracked': None if d.tracked is None else xyz(d.tracked),
        'camera_fov': xyz([*d.fov, d.fov[0]]),
        'camera_frustum': np.array([q for c in xyz(d.fov) for q in (d.camera_origin, c)]),
        'camera_frame': np.array([q for tip in tips for q in (d.camera_origin, tip)]),
        'image_axes': xyz([o, ex, o, ey]),
        'labels': np.vstack([xyz(d.base, 0.02), d.camera_origin + [0.0, 0.0, 0.02],
                             xyz([ex, ey], 0.01)]),
    }


_LABELS = ('A1', 'A2', 'A3', 'camera', 'x_i', 'y_i')
_LINES = {'base': (Marker.LINE_STRIP, 0.6 * LINK_WIDTH_M), 'proximal_links': (Marker.LINE_LIST, LINK_WIDTH_M),
          'distal_links': (Marker.LINE_LIST, LINK_WIDTH_M), 'camera_fov': (Marker.LINE_STRIP, 0.003),
          'camera_frustum': (Marker.LINE_LIST, 0.0015), 'camera_frame': (Marker.LINE_LIST, 0.004),
          'image_axes': (Marker.LINE_LIST, 0.003)}
_SPHERES = {'end_effector': 1.4 * JOINT_DIAMETER_M, 'set_point': 1.1 * JOINT_DIAMETER_M,
            'tracked': 1.1 * JOINT_DIAMETER_M}
_AXIS_COLOURS = {'camera_frame': (_RED, _RED, _GREEN, _GREEN, _BLUE, _BLUE),
                 'image_axes': (_RED, _RED, _GREEN, _GREEN)}


def _array_of(geometry: dict, stamp) -> MarkerArray:
    out = MarkerArray()
    ms = out.markers
    for ns, pts in geometry.items():
        if ns in _LINES:
            mtype, width = _LINES[ns]
            m = _marker(ns, 0, mtype, stamp, (width, 0, 0), (1, 1, 1, 1) if ns in _AXIS_COLOURS else None)
            m.points = [_p(q) for q in pts]
            if ns in _AXIS_COLOURS:
                m.colors = [_c(c) for c in _AXIS_COLOURS[ns]]
            ms.append(m)
        elif ns in ('active_joints', 'passive_joints'):
            m = _marker(ns, 0, Marker.SPHERE_LIST, stamp, (JOINT_DIAMETER_M,) * 3)
            m.points = [_p(q) for q in pts]
            ms.append(m)
        elif ns in _SPHERES:
            if pts is None:
                gone = _marker(ns, 0, Marker.SPHERE, stamp, (0.01,) * 3)
                gone.action = Marker.DELETE
                ms.append(gone)
            else:
                ms.append(_sphere(ns, 0, stamp, pts[0], _SPHERES[ns]))
        else:                                           # labels
            for k, (name, xyz) in enumerate(zip(_LABELS, pts)):
                t = _marker('labels', k, Marker.TEXT_VIEW_FACING, stamp, (0, 0, 0.02))
                t.pose.position = _p(xyz)
                t.text = name
                ms.append(t)
    return out


def make_marker_array(drawing, stamp_ns: int) -> MarkerArray:
    """The markers of ``drawing`` (a :class:`~pprobot_model.mechanism.MechanismDrawing`),
    stamped ``stamp_ns`` [ns], frame ``pprobot_base``.  A part that is absent (no set-point
    yet) is sent with action DELETE so a viewer drops a stale one."""
    return _array_of(marker_geometry(drawing), ns_to_stamp(int(stamp_ns)))


class MarkerArrayWriter:
    """Serialized MarkerArrays of drawings, byte for byte ``serialize_message(make_marker_array(
    drawing, stamp_ns))``, without building and converting ~20 messages per frame.

    The first drawing of each shape (set-point and tracked pixel present or not) is serialized
    once with a unique sentinel in every coordinate and stamp; each later one only writes its
    coordinates and stamp at the located offsets (the CDR layout of a message depends on its
    sequence lengths and strings, which a shape fixes).
    """

    def __init__(self):
        self._templates: dict = {}

    def _template(self, geometry: dict):
        from rclpy.serialization import serialize_message

        n = sum(p.size for p in geometry.values() if p is not None)
        sentinels = -1.2345678901234567e-300 * (1.0 + np.arange(n))
        fake, k = {}, 0
        for ns, pts in geometry.items():
            if pts is not None:
                fake[ns] = sentinels[k:k + pts.size].reshape(pts.shape)
                k += pts.size
            else:
                fake[ns] = None
        raw = serialize_message(_array_of(fake, ns_to_stamp(0x5A5A1234 * 1_000_000_000 + 0x2C3C5678)))
        order = '<' if raw[1] == 1 else '>'
        offsets = []
        for value in sentinels:
            packed = struct.pack(order + 'd', value)
            if raw.count(packed) != 1:
                raise ValueError('cannot locate a marker coordinate in the serialized MarkerArray')
            offsets.append(raw.index(packed))
        stamp = struct.pack(order + 'iI', 0x5A5A1234, 0x2C3C5678)
        stamps = [i for i in range(len(raw) - 7) if raw[i:i + 8] == stamp]
        return bytearray(raw), offsets, stamps, struct.Struct(order + 'd'), struct.Struct(order + 'iI')

    def serialize(self, drawing, stamp_ns: int) -> bytes:
        """CDR bytes of the MarkerArray of ``drawing`` stamped ``stamp_ns`` [ns]."""
        geometry = marker_geometry(drawing)
        key = tuple(p is None for p in geometry.values())
        if key not in self._templates:
            self._templates[key] = self._template(geometry)
        buf, offsets, stamps, double, time_ = self._templates[key]
        values = np.concatenate([p.ravel() for p in geometry.values() if p is not None])
        for at, v in zip(offsets, values.tolist()):
            double.pack_into(buf, at, v)
        sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
        for at in stamps:
            time_.pack_into(buf, at, sec, nanosec)
        return bytes(buf)


def marker_points(array: MarkerArray, ns: str) -> np.ndarray:
    """Points (n, 3) [m] of the marker of namespace ``ns`` (its pose position for a sphere)."""
    for m in array.markers:
        if m.ns == ns and m.action == Marker.ADD:
            if m.points:
                return np.array([[p.x, p.y, p.z] for p in m.points])
            return np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z]])
    raise KeyError(f'no marker {ns!r} in the array')


def plot_marker_array(array: MarkerArray, path, title: str = '', elev: float = 35.0,
                      azim: float = -60.0):
    """Render the LINE_STRIP / LINE_LIST / SPHERE / SPHERE_LIST markers of ``array`` in 3D with
    matplotlib (a picture of what a MarkerArray viewer shows; not Foxglove's renderer).

    Returns the path written.
    """
    from .figures import figure

    fig = figure(figsize=(7.0, 6.0))
    ax = fig.add_subplot(projection='3d')
    pts_all = []
    for m in array.markers:
        if m.action != Marker.ADD:
            continue
        colour = (m.color.r, m.color.g, m.color.b, max(m.color.a, 0.25))
        if m.type in (Marker.LINE_STRIP, Marker.LINE_LIST):
            p = np.array([[q.x, q.y, q.z] for q in m.points])
            cols = [(c.r, c.g, c.b, c.a) for c in m.colors] or [colour] * len(p)
            segments = [(p[i], p[i + 1], cols[i]) for i in range(len(p) - 1)] \
                if m.type == Marker.LINE_STRIP else \
                [(p[i], p[i + 1], cols[i]) for i in range(0, len(p) - 1, 2)]
            for a, b, c in segments:
                ax.plot(*np.stack([a, b]).T, color=c, lw=max(0.6, 300 * m.scale.x))
            pts_all.append(p)
        elif m.type in (Marker.SPHERE, Marker.SPHERE_LIST):
            p = np.array([[q.x, q.y, q.z] for q in m.points]) if m.type == Marker.SPHERE_LIST \
                else np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z]])
            ax.scatter(p[:, 0], p[:, 1], p[:, 2], color=colour, s=2500 * m.scale.x,
                       edgecolors='k', linewidths=0.5, depthshade=False)
            pts_all.append(p)
        elif m.type == Marker.TEXT_VIEW_FACING:
            ax.text(m.pose.position.x, m.pose.position.y, m.pose.position.z, m.text, fontsize=8)
    pts = np.vstack(pts_all)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre, half = (lo + hi) / 2, (hi - lo).max() / 2
    for setter, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre):
        setter(c - half, c + half)
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=elev, azim=azim)
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.set_zlabel('z [m]')
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    return path
