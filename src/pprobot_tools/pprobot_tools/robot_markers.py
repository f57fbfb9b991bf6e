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

import numpy as np
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from pprobot_interfaces.contract import ROBOT_FRAME
from pprobot_interfaces.conversions import ns_to_stamp

__all__ = ['COLOURS', 'LINK_WIDTH_M', 'JOINT_DIAMETER_M', 'make_marker_array', 'marker_points',
           'plot_marker_array']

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


def make_marker_array(drawing, stamp_ns: int) -> MarkerArray:
    """The markers of ``drawing`` (a :class:`~pprobot_model.mechanism.MechanismDrawing`),
    stamped ``stamp_ns`` [ns], frame ``pprobot_base``.  A part that is absent (no set-point
    yet) is sent with action DELETE so a viewer drops a stale one."""
    stamp = ns_to_stamp(int(stamp_ns))
    d = drawing
    out = MarkerArray()
    ms = out.markers
    w = LINK_WIDTH_M
    base = _marker('base', 0, Marker.LINE_STRIP, stamp, (w * 0.6, 0, 0))
    base.points = [_p(a) for a in (*d.base, d.base[0])]
    ms.append(base)
    prox = _marker('proximal_links', 0, Marker.LINE_LIST, stamp, (w, 0, 0))
    prox.points = [_p(q) for a, e in zip(d.base, d.elbows) for q in (a, e)]
    ms.append(prox)
    dist = _marker('distal_links', 0, Marker.LINE_LIST, stamp, (w, 0, 0))
    dist.points = [_p(q) for e, t in zip(d.elbows, d.distal_ends) for q in (e, t)]
    ms.append(dist)
    for ns, pts in (('active_joints', d.base), ('passive_joints', d.elbows)):
        m = _marker(ns, 0, Marker.SPHERE_LIST, stamp, (JOINT_DIAMETER_M,) * 3)
        m.points = [_p(q) for q in pts]
        ms.append(m)
    ms.append(_sphere('end_effector', 0, stamp, d.end_effector, 1.4 * JOINT_DIAMETER_M))
    for ns, xy in (('set_point', d.set_point), ('tracked', d.tracked)):
        if xy is None:
            gone = _marker(ns, 0, Marker.SPHERE, stamp, (0.01,) * 3)
            gone.action = Marker.DELETE
            ms.append(gone)
        else:
            ms.append(_sphere(ns, 0, stamp, xy, 1.1 * JOINT_DIAMETER_M))
    fov = _marker('camera_fov', 0, Marker.LINE_STRIP, stamp, (0.003, 0, 0))
    fov.points = [_p(q) for q in (*d.fov, d.fov[0])]
    ms.append(fov)
    frustum = _marker('camera_frustum', 0, Marker.LINE_LIST, stamp, (0.0015, 0, 0))
    frustum.points = [_p(q) for c in d.fov for q in (d.camera_origin, c)]
    ms.append(frustum)
    axes = _marker('camera_frame', 0, Marker.LINE_LIST, stamp, (0.004, 0, 0), (1, 1, 1, 1))
    for axis, colour in zip(d.camera_axes, (_RED, _GREEN, _BLUE)):
        axes.points += [_p(d.camera_origin), _p(d.camera_origin + _AXIS_M * axis)]
        axes.colors += [_c(colour), _c(colour)]
    ms.append(axes)
    img = _marker('image_axes', 0, Marker.LINE_LIST, stamp, (0.003, 0, 0), (1, 1, 1, 1))
    o, ex, ey = d.image_axes
    for end, colour in ((ex, _RED), (ey, _GREEN)):
        img.points += [_p(o), _p(end)]
        img.colors += [_c(colour), _c(colour)]
    ms.append(img)
    names = [f'A{i + 1}' for i in range(3)] + ['camera', 'x_i', 'y_i']
    spots = [np.append(a, 0.02) for a in d.base] + [d.camera_origin + [0, 0, 0.02],
                                                    np.append(ex, 0.01), np.append(ey, 0.01)]
    for k, (name, xyz) in enumerate(zip(names, spots)):
        t = _marker('labels', k, Marker.TEXT_VIEW_FACING, stamp, (0, 0, 0.02))
        t.pose.position = _p(xyz)
        t.text = name
        ms.append(t)
    return out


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
    from .plots import _pyplot

    plt = _pyplot()
    fig = plt.figure(figsize=(7.0, 6.0))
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
    plt.close(fig)
    return path
