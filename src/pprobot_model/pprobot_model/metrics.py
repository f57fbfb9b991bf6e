"""Response metrics of a run (shared/docs/ARCHITECTURE.md §6), from time series in pixels.

Segments are the intervals between consecutive changes of the reference ``Xi*``; the end of the
data closes the last segment, which is scored only if it is at least as long as the shortest
scored complete segment (a run cut in the middle of a step does not score that step as settled),
or when it is the only one.  With ``e(t) = ||Xi*(t) - Xi(t)||`` [px]:

- ``steady_state_error_px``: over the segments that begin at or after ``warmup_s``, the largest
  mean of ``e`` over the last ``window_s`` (0.5 s) of the segment, from the true image position
  (ground truth projected by the camera); ``steady_state_error_measured_px`` the same from the
  tracker's measurements;
- ``settling_time_s``: over the same segments, the largest time after the change until ``e``
  stays below ``settle_band_px`` (2 px) to the end of the segment (``null`` if some segment
  never settles);
- ``overshoot_px``: the largest excursion past the new reference along each axis that stepped;
- ``peak_torque_nm``: largest ``|tau_i|`` over the run;
- ``rms_error_px``: RMS of ``e`` over the samples at or after ``warmup_s``;
- ``duration_s``, ``segments`` (how many were scored) and ``per_segment`` details.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

__all__ = ['compute_metrics', 'metrics_from_stamps', 'reference_changes', 'hold_at']


def hold_at(t_src: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Zero-order hold of samples ``values`` at times ``t_src`` evaluated at ``t`` (NaN before the first).

    Where ``t`` and ``t_src`` ascend (every series of a run), each held value is repeated over the stretch of
    ``t`` it holds for, instead of looking every ``t`` up among ``t_src``: the same values.
    """
    values = np.asarray(values, dtype=float)
    t = np.asarray(t)
    t_src = np.asarray(t_src)
    if len(t) > 1 and len(t_src) and bool(np.all(t[1:] >= t[:-1])) and bool(np.all(t_src[1:] >= t_src[:-1])):
        # the first index of t at or after each t_src (side='right' for the source: a t equal
        # to a source time takes that sample)
        starts = np.searchsorted(t, t_src, side='left')
        counts = np.diff(np.append(starts, len(t)))
        out = np.empty((len(t),) + values.shape[1:])
        out[:starts[0]] = np.nan
        out[starts[0]:] = np.repeat(values, counts, axis=0)
        return out
    idx = np.searchsorted(t_src, t, side='right') - 1
    out = values[np.clip(idx, 0, None)]
    out[idx < 0] = np.nan
    return out


def _norm2(v: np.ndarray) -> np.ndarray:
    """Row norms of an (n, 2) array: ``sqrt(a a + b b)``, the operations of
    ``np.linalg.norm(v, axis=1)`` (so the same floats) without its generic reduction."""
    a, b = v[:, 0], v[:, 1]
    return np.sqrt(a * a + b * b)


def reference_changes(t_ref: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Indices of the reference samples where ``Xi*`` differs from the previous sample (and 0)."""
    if len(t_ref) == 0:
        return np.zeros(0, dtype=int)
    diff = np.any(np.abs(np.diff(ref, axis=0)) > 1e-9, axis=1)
    return np.concatenate([[0], np.nonzero(diff)[0] + 1])


def _window(t, t0, t1, ascending: bool):
    """The samples with ``t0 <= t < t1``: a slice where ``t`` is ascending (the same samples, in
    the same order, without a mask over the whole series), else a mask."""
    if ascending:
        return slice(int(np.searchsorted(t, t0, side='left')), int(np.searchsorted(t, t1, side='left')))
    return (t >= t0) & (t < t1)


def _segment_stats(t, e, err_vec, step_dir, t0, t1, window_s, band, ascending=False):
    m = _window(t, t0, t1, ascending)
    ts, es = t[m], e[m]
    if len(ts) == 0:
        return None
    last = ts >= (t1 - window_s)
    sse = float(np.mean(es[last])) if np.any(last) else math.nan
    outside = np.nonzero(es >= band)[0]
    if len(outside) == 0:
        settle = 0.0
    elif outside[-1] == len(es) - 1:
        settle = None
    else:
        settle = float(ts[outside[-1] + 1] - t0)
    # overshoot: measured minus reference along the step direction, past zero
    past = -(err_vec[m] * step_dir[None, :])     # err = ref - meas, so -(err) * dir = (meas - ref) * dir
    stepped = step_dir != 0
    over = float(np.max(past[:, stepped])) if np.any(stepped) else 0.0
    return {'start_s': float(t0), 'end_s': float(t1), 'steady_state_error_px': sse,
            'settling_time_s': settle, 'overshoot_px': max(over, 0.0)}


def compute_metrics(t_ref: Sequence[float], ref_px, t_true: Sequence[float], true_px,
                    t_meas: Sequence[float] | None = None, meas_px=None,
                    t_tau: Sequence[float] | None = None, tau=None, warmup_s: float = 5.0,
                    window_s: float = 0.5, settle_band_px: float = 2.0) -> dict:
    """Metrics of docs/ARCHITECTURE.md §6 from reference, true and (optionally) measured image positions.

    Parameters
    ----------
    t_ref, ref_px : (k,), (k, 2)
        Reference samples (held until the next one) [s], [px].
    t_true, true_px : (n,), (n, 2)
        True image positions [s], [px].
    t_meas, meas_px : (m,), (m, 2), optional
        Tracker measurements, stamped with their exposure time [s], [px].
    t_tau, tau : (p,), (p, 3), optional
        Commanded or applied torques [s], [N m].
    """
    t_ref = np.asarray(t_ref, dtype=float)
    ref_px = np.asarray(ref_px, dtype=float).reshape(-1, 2)
    t_true = np.asarray(t_true, dtype=float)
    true_px = np.asarray(true_px, dtype=float).reshape(-1, 2)
    if len(t_true) == 0 or len(t_ref) == 0:
        raise ValueError('metrics need at least one reference and one position sample')
    t_end = float(t_true[-1])
    changes = reference_changes(t_ref, ref_px)
    starts = t_ref[changes]
    ends = np.append(starts[1:], np.nextafter(t_end, math.inf))
    ref_at_true = hold_at(t_ref, ref_px, t_true)
    err = ref_at_true - true_px
    e = _norm2(err)
    meas = None
    if t_meas is not None and meas_px is not None and len(t_meas):
        t_meas = np.asarray(t_meas, dtype=float)
        meas_px = np.asarray(meas_px, dtype=float).reshape(-1, 2)
        err_m = hold_at(t_ref, ref_px, t_meas) - meas_px
        meas = (t_meas, _norm2(err_m), err_m)
    segs = []
    true_ascending = bool(np.all(t_true[1:] >= t_true[:-1]))
    meas_ascending = meas is not None and bool(np.all(meas[0][1:] >= meas[0][:-1]))
    complete = [t1 - t0 for t0, t1 in zip(starts[:-1], ends[:-1]) if t0 >= warmup_s]

    def spacing():
        """Two sample spacings: the data end one sample before the next change would have come."""
        return 2.0 * float(np.median(np.diff(t_true))) if len(t_true) > 1 else 0.0

    for j, (t0, t1) in enumerate(zip(starts, ends)):
        if t0 < warmup_s:
            continue
        if j == len(starts) - 1 and complete and (t1 - t0) < min(complete) - spacing() - 1e-9:
            continue                     # open final segment shorter than any complete one
        prev = ref_px[changes[j - 1]] if j > 0 else ref_px[changes[j]]
        step_dir = np.sign(ref_px[changes[j]] - prev)
        st = _segment_stats(t_true, e, err, step_dir, t0, t1, window_s, settle_band_px, true_ascending)
        if st is None:
            continue
        if meas is not None:
            sm = _segment_stats(meas[0], meas[1], meas[2], step_dir, t0, t1, window_s, settle_band_px,
                                meas_ascending)
            st['steady_state_error_measured_px'] = sm['steady_state_error_px'] if sm else math.nan
        segs.append(st)

    def _max(key):
        vals = [s[key] for s in segs if s.get(key) is not None and not math.isnan(s[key])]
        return max(vals) if vals else None

    settle_vals = [s['settling_time_s'] for s in segs]
    after = t_true >= warmup_s
    out = {
        'steady_state_error_px': _max('steady_state_error_px'),
        'steady_state_error_measured_px': _max('steady_state_error_measured_px') if meas is not None else None,
        'settling_time_s': None if (not segs or any(v is None for v in settle_vals)) else max(settle_vals),
        'overshoot_px': _max('overshoot_px'),
        'peak_torque_nm': float(np.max(np.abs(np.asarray(tau)))) if tau is not None and len(tau) else None,
        'rms_error_px': float(np.sqrt(np.nanmean(e[after] ** 2))) if np.any(after) else None,
        'duration_s': t_end - float(t_true[0]),
        'segments': len(segs),
        'warmup_s': warmup_s,
        'per_segment': segs,
    }
    return out


def metrics_from_stamps(origin_ns: int, end_ns: int, ref_ns, ref_px, true_ns, true_px,
                        meas_ns=None, meas_px=None, tau_ns=None, tau=None,
                        warmup_s: float = 5.0) -> dict:
    """:func:`compute_metrics` of series stamped in integer nanoseconds, as a bag holds them.

    One function for a recorded run (``pprobot report``) and an offline one
    (:func:`pprobot_model.experiment.run_experiment`): times are ``(stamp - origin_ns) / 1e9``
    from the integers, so two runs with the same stamps get bit-identical times and the same
    segment windows.  Positions after ``end_ns`` (the loop was no longer closed) and
    measurements that are not finite (a tracker's "lost" answer) are left out, a stamp that
    repeats counts once (a lockstep plant that sent a tick again got its answers twice), and so are
    set-points taking effect at or after ``end_ns`` (a lockstep reference publishes each one
    ahead of its time).

    Parameters
    ----------
    origin_ns, end_ns : int
        Start of the closed loop (time 0 of the metrics) and end of the analysis [ns].
    ref_ns, ref_px : (k,), (k, 2)
        Set-points with the stamps at which they take effect [ns], [px].
    true_ns, true_px : (n,), (n, 2)
        True image positions [ns], [px].
    meas_ns, meas_px : (m,), (m, 2), optional
        Tracker measurements stamped with their exposure [ns], [px].
    tau_ns, tau : (p,), (p, 3), optional
        Torques [ns], [N m].

    Returns
    -------
    dict
        :func:`compute_metrics`'s dict plus ``analysis_end_s``.
    """
    def rel(t_ns):
        return (np.asarray(t_ns, dtype=np.int64).reshape(-1) - int(origin_ns)) / 1e9

    def once(t_ns, values, width):
        """Samples in stamp order, each stamp once (a lockstep resend repeats one); stamps already
        strictly increasing (an offline run, most bags) are taken as they are."""
        t_ns = np.asarray(t_ns, dtype=np.int64).reshape(-1)
        values = np.asarray(values, dtype=float).reshape(-1, width)
        if np.all(t_ns[1:] > t_ns[:-1]):
            return t_ns, values
        _, first = np.unique(t_ns, return_index=True)
        return t_ns[first], values[first]

    t_end = (int(end_ns) - int(origin_ns)) / 1e9
    true_ns, true_px = once(true_ns, true_px, 2)
    t_true = rel(true_ns)
    keep = t_true <= t_end
    if not np.any(keep):
        raise ValueError('no position sample while the loop was closed')
    if keep.all():
        keep = slice(None)               # every sample (an offline run): no copy
    t_meas = m_px = None
    if meas_ns is not None and len(meas_ns):
        meas_ns, m_px = once(meas_ns, meas_px, 2)
        t_meas = rel(meas_ns)
        ok = (t_meas <= t_end) & np.isfinite(m_px).all(axis=1)
        if not ok.all():
            t_meas, m_px = t_meas[ok], m_px[ok]
    t_tau = tau_arr = None
    if tau_ns is not None and len(tau_ns):
        tau_ns, tau_arr = once(tau_ns, tau, 3)
        t_tau = rel(tau_ns)
    t_ref = rel(ref_ns)
    ref_px = np.asarray(ref_px, dtype=float).reshape(-1, 2)
    in_run = t_ref < t_end
    in_run[0] = True                 # the first set-point holds from before the loop started
    out = compute_metrics(t_ref[in_run], ref_px[in_run], t_true[keep], true_px[keep], t_meas, m_px,
                          t_tau, tau_arr, warmup_s)
    out['analysis_end_s'] = t_end
    return out
