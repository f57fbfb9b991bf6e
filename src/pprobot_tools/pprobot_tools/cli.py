"""The ``pprobot`` command.

Sub-commands, offline (no ROS needed):

- ``pprobot experiment --config config/experiments/paper.yaml --duration 20 --out DIR``: the
  offline closed loop; writes ``DIR/metrics.json``, Fig. 12/13-style PNG plots and the rig's
  pictures (``robot.png``, ``robot.gif``: :mod:`pprobot_tools.robot_pictures`), prints the
  metrics.
- ``pprobot check-gains [--config FILE]``: Proposition 2 (eq. 47-48) for the configured gains.
- ``pprobot sweep --config FILE [--set|--grid|--random NODE:NAME=...] --out DIR``: many runs as
  ensembles, locally or on Dask (:mod:`pprobot_tools.sweep`); ``--set NODE:NAME=VALUE`` also
  applies to ``pprobot experiment`` (:mod:`pprobot_tools.overrides`).
- ``pprobot study gains --out DIR [--quick]``: the simulated stable region over (K_P, K_D) and
  K_I, with and without the joint viscous friction, against Proposition 2
  (:mod:`pprobot_tools.study_gains`).
- ``pprobot study calibration --out DIR [--quick]``: the image error of visual_pid and
  joint_pid against the calibration error of the controller's belief (one link, one base
  joint, the camera's scale, offset and rotation) (:mod:`pprobot_tools.study_calibration`).
- ``pprobot report BAG --out DIR``: metrics.json, Fig. 12/13-style plots, torques and loop
  statistics of a recorded bag (:mod:`pprobot_tools.report`).
- ``pprobot export BAG --out FILE.parquet|.csv``: one table per topic (stamps, fields by name,
  the tracker's measurement of the images) for pandas, or one wide table resampled at a rate
  (:mod:`pprobot_tools.export`, :mod:`pprobot_tools.resample`).

On the graph (ROS 2):

- ``pprobot record OUT``: record every /pprobot topic and /diagnostics raw into a rosbag2 bag
  (:mod:`pprobot_tools.recorder`).
- ``pprobot play BAG``: republish a bag with its recorded timing (:mod:`pprobot_tools.player`).
- ``pprobot health``: wait until the nodes publish their streams (:mod:`pprobot_tools.health`).
- ``pprobot view``: a read-only Foxglove WebSocket server relaying the graph (or a bag) live
  (:mod:`pprobot_tools.view`).

Exit status: 0 on success, 2 on bad arguments or configuration (the message names the
parameter), 1 on other failures.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

__all__ = ['main']


def _default_config_dir() -> Path:
    """``config/`` of the source tree this package was installed (editable) from, else cwd."""
    here = Path(__file__).resolve()
    for parent in here.parents:
        if (parent / 'config' / 'rig.yaml').is_file():
            return parent / 'config'
    return Path.cwd() / 'config'


def _clean(d):
    """Replace non-finite floats by None so metrics.json is strict JSON."""
    if isinstance(d, dict):
        return {k: _clean(v) for k, v in d.items()}
    if isinstance(d, (list, tuple)):
        return [_clean(v) for v in d]
    if isinstance(d, float) and not math.isfinite(d):
        return None
    return d


def _summary_lines(metrics: dict) -> list[str]:
    keys = ('steady_state_error_px', 'steady_state_error_measured_px', 'settling_time_s', 'overshoot_px',
            'peak_torque_nm', 'rms_error_px', 'duration_s', 'segments', 'min_abs_sin_alpha', 'stops', 'faults')
    out = []
    for k in keys:
        if k in metrics:
            v = metrics[k]
            out.append(f'  {k:34s} {v:.4g}' if isinstance(v, float) else f'  {k:34s} {v}')
    return out


def cmd_experiment(a) -> int:
    import numpy as np

    from pprobot_model.experiment import load_experiment, run_experiment
    from pprobot_model.metrics import hold_at

    from .plots import plot_errors, plot_positions, plot_torques

    from .overrides import apply_overrides, overrides_from_text

    setup = apply_overrides(load_experiment(a.config, a.config_dir), overrides_from_text(a.set))
    if a.duration is not None:
        if not a.duration > 0:
            raise ValueError('--duration must be > 0 s')
        setup = setup.replace(duration_s=a.duration)
    if a.vision is not None:
        setup = setup.replace(vision=a.vision)
    result = run_experiment(setup)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    metrics = _clean(dict(result.as_dict(), config=str(a.config), files=list(setup.files), set=list(a.set)))
    (out / 'metrics.json').write_text(json.dumps(metrics, indent=2) + '\n')
    name = Path(a.config).stem
    # as in the paper: the measured (vision) positions, one per exposure, and the errors from them
    t_m, xi_m = result.t_exposure_s, result.Xi_meas_px
    ref_m = hold_at(result.t_s - setup.rig['timing.control_period_s'], result.Xi_ref_px, t_m)
    plots = [
        plot_positions(out / 'positions.png', result.t_s, result.Xi_ref_px, t_m, xi_m,
                       f'{name}: desired and measured image position (Fig. 12)'),
        plot_errors(out / 'errors.png', t_m, ref_m - xi_m, f'{name}: image position errors (Fig. 13)'),
        plot_torques(out / 'torques.png', result.t_s[::10], result.tau_nm[::10], f'{name}: active joint torques'),
    ]
    np.savez_compressed(out / 'trajectory.npz', t_s=result.t_s, X_m=result.X_m, Xi_true_px=result.Xi_true_px,
                        Xi_ref_px=result.Xi_ref_px, tau_nm=result.tau_nm, integral_px_s=result.integral_px_s,
                        t_exposure_s=result.t_exposure_s, Xi_meas_px=result.Xi_meas_px)
    plots += _robot_pictures(out, setup, result, name)
    print(f'experiment {name}: {setup.duration_s:g} s simulated')
    print('\n'.join(_summary_lines(metrics)))
    print(f'  metrics: {out / "metrics.json"}')
    for p in plots:
        print(f'  plot:    {p}')
    return 0


def _robot_pictures(out: Path, setup, result, name: str) -> list[Path]:
    """robot.png and robot.gif of an offline run (:mod:`pprobot_tools.robot_pictures`)."""
    from .robot_pictures import experiment_pictures

    files, _ = experiment_pictures(out, setup, result, name)
    return files


def cmd_check_gains(a) -> int:
    from pprobot_model.experiment import load_experiment
    from pprobot_model.stability import check_gains

    setup = load_experiment(a.config, a.config_dir)
    g = check_gains(setup.rig, setup.controller)
    d = g.as_dict()
    if a.json:
        print(json.dumps(_clean(d), indent=2))
        return 0
    c = setup.controller
    print(f'Proposition 2 for K_P = {list(c.kp)}, K_I = {list(c.ki)}, K_D = {list(c.kd)}, '
          f'f = {c.saturation} (eps = {c.epsilon_px:g} px, class F margin m = {g.m:.3f})')
    print(f'  region: camera field of view with |sin alpha_i| >= {g.bounds.min_abs_sin_alpha:g} '
          f'({g.bounds.points} grid points)')
    print(f'  lambda_max(M) = {g.bounds.lambda_max_M:.4g} kg at X = '
          f'({g.bounds.X_at_lambda_max[0]:.4f}, {g.bounds.X_at_lambda_max[1]:.4f}) m; '
          f'lambda_min(M) = {g.bounds.lambda_min_M:.4g} kg')
    print(f'  Coriolis bound k_C1 = {g.bounds.k_C1:.4g} kg/m, k_C2 = sqrt(2) eps k_C1 / (eta h) = {g.k_C2:.4g}'
          f' (eta h = {g.eta_h_px_per_m:g} px/m)')
    print(f'  eq. 47: lambda_min(K_D) = {g.cond47_lhs:.4g}  >  lambda_max(M) + k_C2 = {g.cond47_rhs:.4g} : '
          f'{"holds" if g.cond47_holds else "FAILS"}')
    print(f'  eq. 48: lambda_min(K_P) = {g.cond48_lhs:.4g}  >  lambda_max(K_I) + 2 lambda_max(M)/(eta h) = '
          f'{g.cond48_rhs:.4g} : {"holds" if g.cond48_holds else "FAILS"}')
    for note in g.notes:
        print(f'  note: {note}')
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog='pprobot', description='pprobot rig tools')
    sub = ap.add_subparsers(dest='command', required=True)
    cfg_dir = _default_config_dir()
    e = sub.add_parser('experiment', help='offline closed-loop experiment with metrics and plots')
    e.add_argument('--config', default=str(cfg_dir / 'experiments' / 'paper.yaml'),
                   help='experiment parameter file (applied over rig.yaml, controller.yaml, reference.yaml)')
    e.add_argument('--config-dir', default=None, help='folder of the base parameter files '
                   '(default: the parent of the experiment file\'s folder)')
    e.add_argument('--duration', type=float, default=None, help='simulated time [s] (default: the file\'s)')
    e.add_argument('--vision', choices=('projected', 'rendered'), default=None,
                   help='how exposures are measured: projected (true projection + noise) or '
                        'rendered (the image through the graph\'s tracker, as a lockstep graph '
                        'computes); default: the file\'s experiment section, else projected')
    e.add_argument('--out', required=True, help='output folder for metrics.json and plots')
    e.add_argument('--set', action='append', default=[], metavar='NODE:NAME=VALUE',
                   help='override a parameter-file value, e.g. controller:gains.kp[1]=0.3 '
                   '(NODE: rig, controller, reference, experiment)')
    e.set_defaults(func=cmd_experiment)
    from . import sweep
    sw = sub.add_parser('sweep', help='many offline runs over parameter-file names, as ensembles (local or Dask)')
    sweep.add_arguments(sw, str(cfg_dir / 'experiments' / 'paper.yaml'))
    sw.set_defaults(func=sweep.cmd_sweep)
    from . import study_gains
    st = sub.add_parser('study', help='research studies built on sweeps')
    st_sub = st.add_subparsers(dest='study', required=True)
    sg = st_sub.add_parser('gains', help='simulated stable region over (K_P, K_D) and K_I against Proposition 2')
    study_gains.add_arguments(sg, str(cfg_dir / 'experiments' / 'paper.yaml'))
    sg.set_defaults(func=study_gains.cmd_study_gains)
    from . import study_calibration
    sc = st_sub.add_parser('calibration', help='what a wrong belief of the rig (link, base joint, camera) costs '
                           'visual_pid and joint_pid')
    study_calibration.add_arguments(sc, cfg_dir)
    sc.set_defaults(func=study_calibration.cmd_study_calibration)
    g = sub.add_parser('check-gains', help='Proposition 2 (eq. 47-48) for the configured gains')
    g.add_argument('--config', default=str(cfg_dir / 'experiments' / 'paper.yaml'))
    g.add_argument('--config-dir', default=None)
    g.add_argument('--json', action='store_true', help='print the figures as JSON')
    g.set_defaults(func=cmd_check_gains)

    from . import export, health, player, recorder, report
    r = sub.add_parser('record', help='record the graph\'s topics into a rosbag2 bag')
    recorder.add_arguments(r)
    r.set_defaults(func=recorder.cmd_record)
    p = sub.add_parser('play', help='republish a bag with its recorded timing')
    player.add_arguments(p)
    p.set_defaults(func=player.cmd_play)
    rp = sub.add_parser('report', help='metrics, plots and loop statistics of a recorded bag')
    report.add_arguments(rp, cfg_dir / 'rig.yaml')
    rp.set_defaults(func=lambda a: report.cmd_report(a, _summary_lines))
    x = sub.add_parser('export', help='tables (parquet or csv) of a recorded bag for analysis')
    export.add_arguments(x, cfg_dir / 'vision.yaml')
    x.set_defaults(func=export.cmd_export)
    h = sub.add_parser('health', help='wait until the graph\'s nodes publish their streams')
    health.add_arguments(h)
    h.set_defaults(func=health.cmd_health)
    _add_view(sub, cfg_dir)
    return ap


def _add_view(sub, cfg_dir: Path) -> None:
    """``pprobot view``: the Foxglove WebSocket server (:mod:`pprobot_tools.view`)."""
    from . import view
    v = sub.add_parser('view', help='read-only Foxglove WebSocket server of the live graph or a bag')
    view.add_arguments(v, cfg_dir / 'rig.yaml')
    v.set_defaults(func=view.cmd_view)


def main(argv=None) -> int:
    from pprobot_model.params import ParameterError

    ap = build_parser()
    a = ap.parse_args(argv)
    try:
        return a.func(a)
    except (ParameterError, FileNotFoundError, FileExistsError, ValueError) as exc:
        for line in str(exc).splitlines() or ['']:   # one line per problem (unknown names)
            print(f'pprobot {a.command}: {line}', file=sys.stderr)
        return 2


_OFFLINE = ('experiment', 'sweep', 'study', 'check-gains')
"""Commands that have written and closed everything they make when :func:`main` returns."""


def console() -> None:
    """The ``pprobot`` console script: :func:`main`, then the process ends.

    After an offline command (:data:`_OFFLINE`) stdout and stderr are flushed and the process
    leaves with ``os._exit``: the interpreter's teardown of numba's compiled code, matplotlib
    and the module graph does nothing such a command needs and costs 0.2-0.35 s (measured
    2026-12-20), more than the runs of a short sweep.  Every other command (the graph's
    record, play, view, health; report and export) exits normally.
    """
    argv = sys.argv[1:]
    rc = main(argv)
    if argv and argv[0] in _OFFLINE:
        import os
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(rc)
    sys.exit(rc)


if __name__ == '__main__':
    console()
