"""NODE:NAME[i]=VALUE overrides of parameter-file names (pprobot sweep / experiment --set)."""
import subprocess
import sys
from pathlib import Path

import pytest

from pprobot_model.experiment import load_experiment
from pprobot_model.params import ParameterError
from pprobot_tools.overrides import apply_overrides, overrides_from_text, parse_name

PAPER = Path(__file__).resolve().parents[2] / 'config/experiments/paper.yaml'


def run(*args):
    """The ``pprobot`` command of this environment, as CI runs it."""
    return subprocess.run([str(Path(sys.executable).parent / 'pprobot'), *args], capture_output=True,
                          text=True, timeout=300, env={'PATH': '/usr/bin:/bin', 'CI': 'true'})


@pytest.fixture(scope='module')
def base():
    return load_experiment(PAPER).replace(warmup_s=0.5)


def test_an_element_a_whole_array_and_the_rig_section(base):
    s = apply_overrides(base, overrides_from_text(['controller:gains.kp[1]=0.3']))
    assert s.controller.kp == (0.22, 0.3) and s.controller.ki == base.controller.ki
    s = apply_overrides(base, overrides_from_text(['controller:gains.ki=0', 'experiment:seed=4',
                                                   'reference:amplitude_px=[10, 12]']))
    assert s.controller.ki == (0.0, 0.0) and s.seed == 4 and s.reference.amplitude_px == (10.0, 12.0)
    # rig: is the /** section: the controller's copy of camera.rotation_rad follows it
    s = apply_overrides(base, overrides_from_text(['rig:camera.rotation_rad=0.1']))
    assert s.rig['camera.rotation_rad'] == 0.1 and s.controller.rotation_rad == 0.1
    assert base.rig['camera.rotation_rad'] == 0.0          # the original is untouched


def test_controller_sets_the_belief_only_and_rig_sets_the_truth(base):
    """controller:NAME is the controller's own section: a calibration error, the truth unchanged.
    rig:NAME is a /** overlay: the truth, and the belief too unless the controller's own
    section names it (in either order: rcl ranks the own section above /**)."""
    s = apply_overrides(base, overrides_from_text(['controller:camera.rotation_rad=0.05',
                                                   'controller:belief.base_offset_m[2]=0.002']))
    assert s.controller.rotation_rad == 0.05 and s.rig['camera.rotation_rad'] == 0.0
    assert s.controller.belief.base_m[1][0] == pytest.approx(base.rig.base_xy[1][0] + 0.002, abs=1e-15)
    assert s.rig.base_xy == base.rig.base_xy
    for order in (['controller:camera.rotation_rad=0.05', 'rig:camera.rotation_rad=0.2'],
                  ['rig:camera.rotation_rad=0.2', 'controller:camera.rotation_rad=0.05']):
        s = apply_overrides(base, overrides_from_text(order))
        assert (s.rig['camera.rotation_rad'], s.controller.rotation_rad) == (0.2, 0.05), order
    s = apply_overrides(base, overrides_from_text(['rig:camera.scale_px_per_m=650']))
    assert s.rig['camera.scale_px_per_m'] == 650.0 == s.controller.belief.scale_px_per_m
    s = apply_overrides(base, overrides_from_text(['controller:law=joint_pid', 'controller:joint_gains.kp[2]=4']))
    assert s.controller.law == 'joint_pid' and s.controller.joint_kp == (3.0, 3.0, 4.0)
    with pytest.raises(ParameterError, match='law'):
        apply_overrides(base, overrides_from_text(['controller:law=pid']))


def test_unknown_or_bad_names_are_refused_with_the_nearest_valid_ones(base):
    with pytest.raises(ParameterError, match='controller:gains.kp'):
        parse_name('controller:gains.kpp')
    with pytest.raises(ParameterError, match='rig:camera.rotation_rad'):
        parse_name('rig:camera.rotaton_rad')
    with pytest.raises(ParameterError, match='out of range'):
        parse_name('controller:gains.kp[2]')
    with pytest.raises(ParameterError, match='not an array'):
        parse_name('experiment:seed[0]')
    with pytest.raises(ParameterError, match='gains.kd'):
        apply_overrides(base, overrides_from_text(['controller:gains.kd=-1']))
    proc = run('sweep', '--config', str(PAPER), '--grid', 'controler:gains.kp=0.1:0.3:2', '--out', '/nonexistent/x')
    assert proc.returncode == 2 and 'controller:gains.kp' in proc.stderr, proc.stderr
    proc = run('experiment', '--config', str(PAPER), '--set', 'rig:frction.active_viscous_nms=0', '--out', '/nonexistent/x')
    assert proc.returncode == 2 and 'rig:friction.active_viscous_nms' in proc.stderr, proc.stderr
