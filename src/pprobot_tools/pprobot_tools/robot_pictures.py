"""Pictures of the rig for the reports: ``robot.png`` (one instant, in the style of the paper's
Fig. 1 and Fig. 11) and ``robot.gif`` (the run, animated), from
:func:`pprobot_model.mechanism.mechanism_drawing` (the same geometry as ``robot_markers_node``).

- ``robot.png``: the robot plane seen from the camera side: the base triangle and the active
  joints ``A_i``, the proximal and distal links, the passive joints ``P_i``, the end effector
  ``X`` and the set-point, the robot frame ``(x_0, y_0)`` at the base centroid, the camera's
  field of view with the image axes ``(x_i, y_i)`` at the image's origin pixel, and the camera
  frame ``(x_c, y_c)`` at the optical axis point ``O`` (``z_c`` drawn as a dot, out of the page,
  or a cross, into it: :func:`pprobot_model.mechanism.camera_frame`).
- ``robot.gif``: one frame every ``1 / frames_per_s`` of the run's time (:func:`frame_times`),
  played at that rate (real time): the robot in task space, and beside it the camera image with
  the tracked (measured) and desired pixels and the last second of the tracked path.  The image
  is the recorded ``camera/image_raw`` nearest before the frame when the bag has it, else the
  synthetic camera (:class:`pprobot_model.camera.MarkerRenderer`) at the true position.
  ``robot.mp4`` is written too when ``ffmpeg`` is on PATH.

The mechanism of a frame is drawn at the true end-effector position (``ground_truth`` or the
offline run's ``X``) with the rig's inverse kinematics (eq. 8, its working mode) and passive
angles (eq. 10).  Progress of the animation is shown on a terminal (tqdm; nothing when stderr is
not a TTY).
"""
from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path
from typing import Callable

import numpy as np

from .figures import subplots

__all__ = ['plot_robot', 'animate_run', 'frame_times', 'write_robot_pictures', 'bag_images_at',
           'experiment_pictures', 'report_pictures', 'DEFAULT_FRAMES_PER_S']

DEFAULT_FRAMES_PER_S = 5.0
"""Frames of ``robot.gif`` per second of the run's time (and of playback) [1/s]."""

_C = {'base': '0.45', 'prox': '#1f59cc', 'dist': '#f28c1a', 'ee': '#d91a1a', 'ref': '#1ab333',
      'meas': '#00bfd9', 'fov': '#c9a800'}


def frame_times(t0_s: float, t1_s: float, frames_per_s: float = DEFAULT_FRAMES_PER_S) -> np.ndarray:
    """Times [s] of the animation's frames: ``t0 + k / frames_per_s``, ``k = 0 ..`` up to ``t1``.

    Raises
    ------
    ValueError
        When ``frames_per_s <= 0`` or ``t1 < t0``.
    """
    if not frames_per_s > 0:
        raise ValueError(f'frames_per_s must be > 0, got {frames_per_s}')
    if not t1_s >= t0_s:
        raise ValueError(f'the run ends ({t1_s} s) before it starts ({t0_s} s)')
    n = int(np.floor((t1_s - t0_s) * frames_per_s + 1e-9)) + 1
    return t0_s + np.arange(n) / frames_per_s


def _drawing_at(rig, X, set_point_px=None, tracked_px=None):
    from pprobot_model.kinematics import ik, passive_angles
    from pprobot_model.mechanism import mechanism_drawing

    theta = ik(rig, X)
    return mechanism_drawing(rig, theta, passive_angles(rig, theta, X), set_point_px, tracked_px)


def _draw_mechanism(ax, rig, d, labels: bool = True):
    """Draw a MechanismDrawing on ``ax``; returns the artists that change frame to frame."""
    fov = np.vstack([d.fov, d.fov[:1]])
    ax.fill(fov[:, 0], fov[:, 1], color=_C['fov'], alpha=0.08, lw=0)
    ax.plot(fov[:, 0], fov[:, 1], ls='--', color=_C['fov'], lw=1.0, label='camera field of view')
    tri = np.vstack([d.base, d.base[:1]])
    ax.plot(tri[:, 0], tri[:, 1], color=_C['base'], lw=1.0, ls=':')
    prox = [ax.plot(*np.stack([a, p]).T, color=_C['prox'], lw=3.0, solid_capstyle='round',
                    label='proximal links' if i == 0 else None)[0]
            for i, (a, p) in enumerate(zip(d.base, d.elbows))]
    dist = [ax.plot(*np.stack([p, e]).T, color=_C['dist'], lw=3.0, solid_capstyle='round',
                    label='distal links' if i == 0 else None)[0]
            for i, (p, e) in enumerate(zip(d.elbows, d.distal_ends))]
    ax.plot(d.base[:, 0], d.base[:, 1], 's', ms=9, color='k', label='active joints')
    passive, = ax.plot(d.elbows[:, 0], d.elbows[:, 1], 'o', ms=7, mfc='w', mec='k',
                       label='passive joints')
    ee, = ax.plot(*d.end_effector, 'o', ms=7, color=_C['ee'], label='end effector X')
    sp = d.set_point if d.set_point is not None else np.full(2, np.nan)
    ref, = ax.plot(*sp, '+', ms=12, mew=2, color=_C['ref'], label='set-point (unprojected)')
    if labels:
        centroid = d.base.mean(axis=0)
        for i, a in enumerate(d.base):
            off = 0.025 * (a - centroid) / np.linalg.norm(a - centroid)
            ax.annotate(f'$A_{i + 1}$', a + off, ha='center', va='center', fontsize=10)
        # robot frame at the base centroid
        for vec, name, off in (((0.05, 0), '$x_0$', (0.008, -0.008)), ((0, 0.05), '$y_0$', (-0.01, 0.0))):
            ax.annotate('', xy=np.add(centroid, vec), xytext=centroid,
                        arrowprops=dict(arrowstyle='->', color='k', lw=1.0))
            ax.annotate(name, np.add(np.add(centroid, vec), off), ha='center', va='center', fontsize=9)
        # image axes at the image origin (pixel (0, 0) corner)
        o, ex, ey = d.image_axes
        for end, name in ((ex, '$x_i$'), (ey, '$y_i$')):
            ax.annotate('', xy=end, xytext=o, arrowprops=dict(arrowstyle='->', color='m', lw=1.2))
            ax.annotate(name, o + 1.2 * (end - o), ha='center', va='center', color='m', fontsize=9)
        # camera frame above O: x_c, y_c in the plane's directions; z_c into the plane
        c = d.camera_origin[:2]
        for axis, name, col in ((d.camera_axes[0], '$x_c$', 'r'), (d.camera_axes[1], '$y_c$', 'g')):
            end = c + 0.065 * axis[:2]
            ax.annotate('', xy=end, xytext=c, arrowprops=dict(arrowstyle='->', color=col, lw=1.6))
            ax.annotate(name, end + 0.012 * axis[:2] + 0.008 * axis[1::-1][:2] * (1, -1),
                        ha='center', va='center', color=col, fontsize=9)
        # z_c towards the viewer (out of the page: a dot) or away from it (a cross)
        out_of = d.camera_axes[2][2] > 0
        ax.plot(*c, marker='o', ms=9, mfc='none', mec='b', mew=1.2,
                label='$O$, $z_c$ ' + ('out of the page (camera drawn under the plane)'
                                       if out_of else 'into the page'))
        ax.plot(*c, marker='.' if out_of else 'x', ms=5, color='b')
        ax.annotate('$O$', c + (-0.008, 0.006), fontsize=9, color='b', ha='right')
    ax.set_aspect('equal')
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.grid(alpha=0.25)
    return {'prox': prox, 'dist': dist, 'passive': passive, 'ee': ee, 'ref': ref}


def _update_mechanism(art, d) -> None:
    for line, a, p in zip(art['prox'], d.base, d.elbows):
        line.set_data(*np.stack([a, p]).T)
    for line, p, e in zip(art['dist'], d.elbows, d.distal_ends):
        line.set_data(*np.stack([p, e]).T)
    art['passive'].set_data(d.elbows[:, 0], d.elbows[:, 1])
    art['ee'].set_data([d.end_effector[0]], [d.end_effector[1]])
    sp = d.set_point if d.set_point is not None else np.full(2, np.nan)
    art['ref'].set_data([sp[0]], [sp[1]])


def plot_robot(path: Path, rig, X, set_point_px=None, title: str = '') -> Path:
    """``robot.png``: the rig with the end effector at ``X`` (2,) [m] (see the module docstring)."""
    d = _drawing_at(rig, np.asarray(X, dtype=float), set_point_px)
    fig, ax = subplots(figsize=(7.2, 7.6))
    _draw_mechanism(ax, rig, d)
    pad = 0.04
    pts = np.vstack([d.base, d.fov, d.elbows])
    ax.set_xlim(pts[:, 0].min() - pad, pts[:, 0].max() + pad)
    ax.set_ylim(pts[:, 1].min() - pad, pts[:, 1].max() + pad)
    ax.legend(loc='upper center', bbox_to_anchor=(0.5, -0.09), fontsize=7, ncol=3, framealpha=0.9)
    if title:
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def _hold(t_src, v_src, t):
    """Value of the series (t_src, v_src) held from each sample to the next, at times ``t``
    (NaN before the first)."""
    t_src = np.asarray(t_src, dtype=float)
    v_src = np.asarray(v_src, dtype=float).reshape(len(t_src), -1)
    i = np.searchsorted(t_src, t, side='right') - 1
    out = np.full((len(t), v_src.shape[1]), np.nan)
    ok = i >= 0
    out[ok] = v_src[i[ok]]
    return out


def animate_run(path: Path, rig, t_s, X_m, t_meas_s, meas_px, t_ref_s, ref_px,
                image_at: Callable[[float, np.ndarray], np.ndarray] | None = None,
                frames_per_s: float = DEFAULT_FRAMES_PER_S, title: str = '',
                mp4: bool | None = None) -> dict:
    """``robot.gif`` (and ``robot.mp4`` when ffmpeg exists): the run animated.

    Parameters
    ----------
    path : Path
        The GIF to write.
    rig : Rig
    t_s, X_m : (n,), (n, 2)
        Times [s] and true end-effector positions [m].
    t_meas_s, meas_px : (m,), (m, 2)
        Exposure times [s] and tracked image positions [px].
    t_ref_s, ref_px : (k,), (k, 2)
        Times [s] from which each set-point [px] holds.
    image_at : callable, optional
        ``image_at(t_s, true_px) -> (h, w) uint8``: the camera image to show at ``t_s``
        (default: the synthetic camera at ``true_px``).
    frames_per_s : float
        Frames per second of the run's time (and of playback).
    mp4 : bool, optional
        Also write ``path.with_suffix('.mp4')``; default: when ``ffmpeg`` is on PATH.

    Returns
    -------
    dict
        ``frames``, ``frames_per_s``, ``gif`` (path), ``gif_bytes``, ``mp4`` (path or None).
    """
    from PIL import Image
    from tqdm import tqdm

    from pprobot_model.camera import MarkerRenderer, project

    t_s = np.asarray(t_s, dtype=float)
    X_m = np.asarray(X_m, dtype=float)
    if len(t_s) == 0:
        raise ValueError('no end-effector positions to animate')
    times = frame_times(float(t_s[0]), float(t_s[-1]), frames_per_s)
    X_f = _hold(t_s, X_m, times)
    ref_f = _hold(t_ref_s, ref_px, times) if len(t_ref_s) else np.full((len(times), 2), np.nan)
    meas_f = _hold(t_meas_s, meas_px, times) if len(t_meas_s) else np.full((len(times), 2), np.nan)
    t_meas_s = np.asarray(t_meas_s, dtype=float)
    meas_px = np.asarray(meas_px, dtype=float).reshape(-1, 2)
    renderer = MarkerRenderer(rig) if image_at is None else None

    def image(t, true_px):
        return renderer.render(true_px) if image_at is None else image_at(t, true_px)

    fig, (ax_r, ax_i) = subplots(1, 2, figsize=(9.0, 4.2), dpi=80,
                                     gridspec_kw={'width_ratios': [1.1, 1]})
    d0 = _drawing_at(rig, X_f[0], ref_f[0])
    art = _draw_mechanism(ax_r, rig, d0, labels=False)
    # the whole mechanism over the run: the base, the field of view and every elbow
    elbows = np.vstack([_drawing_at(rig, x).elbows for x in X_f[::max(1, len(X_f) // 20)]])
    pts = np.vstack([d0.base, d0.fov, elbows])
    ax_r.set_xlim(pts[:, 0].min() - 0.02, pts[:, 0].max() + 0.02)
    ax_r.set_ylim(pts[:, 1].min() - 0.02, pts[:, 1].max() + 0.02)
    ax_r.set_title('robot (task space)', fontsize=9)
    w, h = rig['camera.width_px'], rig['camera.height_px']
    im = ax_i.imshow(np.zeros((h, w), dtype=np.uint8), cmap='gray', vmin=0, vmax=255,
                     extent=(-0.5, w - 0.5, h - 0.5, -0.5), interpolation='nearest')
    trail, = ax_i.plot([], [], '-', color=_C['meas'], lw=0.8, alpha=0.8)
    meas_dot, = ax_i.plot([], [], 'o', ms=11, mfc='none', mew=1.2, color=_C['meas'],
                          label='tracked $X_i$ (last second: line)')
    ref_dot, = ax_i.plot([], [], '+', ms=16, mew=1.2, color=_C['ref'], label='desired $X_i^*$')
    ax_i.set_xlabel('$x_i$ (column) [px]')
    ax_i.set_ylabel('$y_i$ (row) [px]')
    ax_i.legend(loc='lower right', fontsize=7, framealpha=0.8)
    ax_i.set_title('camera image', fontsize=9)
    heading = fig.suptitle('', fontsize=10)
    mp4 = shutil.which('ffmpeg') is not None if mp4 is None else mp4
    frames = []
    ffmpeg = None
    try:
        for k in tqdm(range(len(times)), desc='robot.gif', unit='frame',
                      disable=not sys.stderr.isatty(), leave=False):
            t = times[k]
            d = _drawing_at(rig, X_f[k], ref_f[k])
            _update_mechanism(art, d)
            im.set_data(image(t, project(rig, X_f[k])))
            recent = (t_meas_s > t - 1.0) & (t_meas_s <= t)
            trail.set_data(meas_px[recent, 0], meas_px[recent, 1])
            meas_dot.set_data([meas_f[k, 0]], [meas_f[k, 1]])
            ref_dot.set_data([ref_f[k, 0]], [ref_f[k, 1]])
            err = np.hypot(*(ref_f[k] - meas_f[k]))
            heading.set_text(f'{title}  t = {t:5.2f} s   |X_i* - X_i| = {err:5.2f} px'.strip())
            fig.canvas.draw()
            rgb = np.asarray(fig.canvas.buffer_rgba())[:, :, :3]
            if mp4:
                if ffmpeg is None:
                    ffmpeg = _start_ffmpeg(path.with_suffix('.mp4'), rgb.shape, frames_per_s)
                ffmpeg.stdin.write(np.ascontiguousarray(rgb).tobytes())
            frames.append(Image.fromarray(rgb).quantize(colors=64, method=Image.Quantize.FASTOCTREE))
    finally:
        if ffmpeg is not None:
            ffmpeg.stdin.close()
            if ffmpeg.wait() != 0:
                print(f'robot.mp4: ffmpeg failed: {ffmpeg.stderr.read().decode()[-300:]}',
                      file=sys.stderr)
                mp4 = False
    duration_ms = int(round(1000.0 / frames_per_s))
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=duration_ms, loop=0,
                   optimize=False, disposal=1)
    return {'frames': len(frames), 'frames_per_s': frames_per_s, 'gif': path,
            'gif_bytes': path.stat().st_size,
            'mp4': path.with_suffix('.mp4') if mp4 and ffmpeg is not None else None}


def _start_ffmpeg(path: Path, shape, fps: float):
    h, w = shape[0] - shape[0] % 2, shape[1] - shape[1] % 2
    return subprocess.Popen(
        ['ffmpeg', '-loglevel', 'error', '-y', '-f', 'rawvideo', '-pix_fmt', 'rgb24',
         '-s', f'{shape[1]}x{shape[0]}', '-r', f'{fps:g}', '-i', '-', '-vf', f'crop={w}:{h}:0:0',
         '-pix_fmt', 'yuv420p', str(path)],
        stdin=subprocess.PIPE, stderr=subprocess.PIPE)


def write_robot_pictures(out_dir, rig, t_s, X_m, t_meas_s, meas_px, t_ref_s, ref_px, name: str,
                         image_at=None, frames_per_s: float = DEFAULT_FRAMES_PER_S
                         ) -> tuple[list[Path], dict]:
    """``robot.png`` (the last instant of the run) and ``robot.gif`` in ``out_dir``.

    Returns the files written and :func:`animate_run`'s summary.
    """
    out = Path(out_dir)
    t_s = np.asarray(t_s, dtype=float)
    if len(t_s) == 0:
        raise ValueError('no end-effector positions: cannot draw the robot')
    ref_end = _hold(t_ref_s, ref_px, t_s[-1:])[0] if len(t_ref_s) else None
    png = plot_robot(out / 'robot.png', rig, np.asarray(X_m)[-1], ref_end,
                     f'{name}: the rig at t = {t_s[-1]:.2f} s (Fig. 1 / Fig. 11 style)')
    anim = animate_run(out / 'robot.gif', rig, t_s, X_m, t_meas_s, meas_px, t_ref_s, ref_px,
                       image_at, frames_per_s, name)
    files = [png, anim['gif']] + ([anim['mp4']] if anim['mp4'] else [])
    return files, anim


def bag_images_at(bag, stamps_ns) -> list:
    """For each of ``stamps_ns`` (sorted, ns), the recorded ``camera/image_raw`` (h, w) uint8
    with the latest exposure stamp at or before it, or None (no image yet / none recorded)."""
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import Image

    from pprobot_interfaces import CAMERA_IMAGE, MessageRejected, image_to_array, resolve_topic

    from .bagfile import open_reader

    stamps_ns = np.asarray(stamps_ns, dtype=np.int64)
    found: list = [None] * len(stamps_ns)
    best = np.full(len(stamps_ns), -1, dtype=np.int64)
    reader = open_reader(bag)
    try:
        conns = [c for c in reader.connections if c.topic == resolve_topic(CAMERA_IMAGE)]
        if not conns:
            return found
        for _, _, data in reader.messages(conns):
            msg = deserialize_message(data, Image)
            t = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            # the frames this image may stand for: stamp <= frame, later than their best so far
            k = int(np.searchsorted(stamps_ns, t, side='left'))
            if k >= len(stamps_ns) or best[k] >= t:
                continue
            try:
                arr = image_to_array(msg, msg.width, msg.height)
            except MessageRejected:
                continue
            j = k
            while j < len(stamps_ns) and best[j] < t:
                best[j] = t
                found[j] = arr
                j += 1
    finally:
        reader.close()
    return found


def experiment_pictures(out_dir, setup, result, name: str,
                        frames_per_s: float = DEFAULT_FRAMES_PER_S) -> tuple[list[Path], dict]:
    """``robot.png`` / ``robot.gif`` of an offline run (``pprobot experiment``): the true
    positions every 5 ms, the measured pixels, the reference, the synthetic camera image."""
    step = max(1, int(round(0.005 / setup.rig['timing.control_period_s'])))
    return write_robot_pictures(out_dir, setup.rig, result.t_s[::step], result.X_m[::step],
                                result.t_exposure_s, result.Xi_meas_px, result.t_s,
                                result.Xi_ref_px, name, None, frames_per_s)


def report_pictures(bag, out_dir, rig, t_true_s, true_m, t_meas_s, meas_px, t_ref_s, ref_px,
                    t0_ns: int, t_end_s: float | None = None,
                    frames_per_s: float = DEFAULT_FRAMES_PER_S) -> tuple[list[Path], dict]:
    """``robot.png`` / ``robot.gif`` of a recorded run (``pprobot report``): ground truth,
    tracked pixels, reference (times [s] from ``t0_ns``) and the recorded camera images, from
    the bag's first ground truth to ``t_end_s`` (the end of the closed loop: after it the
    controller has stopped and the plant drifts; default: the last ground truth)."""
    t_true_s = np.asarray(t_true_s, dtype=float)
    true_m = np.asarray(true_m, dtype=float)
    if t_end_s is not None:
        keep = t_true_s <= t_end_s
        t_true_s, true_m = t_true_s[keep], true_m[keep]
    if len(t_true_s) == 0:
        raise ValueError(f'{bag}: no ground_truth: cannot draw the robot')
    times = frame_times(float(t_true_s[0]), float(t_true_s[-1]), frames_per_s)
    images = bag_images_at(bag, t0_ns + np.round(times * 1e9).astype(np.int64))
    renderer = None

    def image_at(t, true_px):
        nonlocal renderer
        k = min(int(np.searchsorted(times, t - 1e-9)), len(times) - 1)
        if images[k] is not None:
            return images[k]
        if renderer is None:
            from pprobot_model.camera import MarkerRenderer
            renderer = MarkerRenderer(rig)
        return renderer.render(true_px)

    return write_robot_pictures(out_dir, rig, t_true_s, true_m, t_meas_s, meas_px, t_ref_s,
                                ref_px, Path(bag).name, image_at, frames_per_s)
