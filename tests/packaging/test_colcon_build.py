"""Given the six ament_python packages, when colcon builds src/ as on a ROS 2 Jazzy machine,
then every declared executable lands in install/<pkg>/lib/<pkg>/ (what `ros2 run` executes) and
runs from the install tree."""
import configparser
import os
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ['pprobot_model', 'pprobot_interfaces', 'pprobot_sim', 'pprobot_vision', 'pprobot_control',
            'pprobot_tools']
COLCON = Path(sys.executable).parent / 'colcon'


def declared_executables(pkg: str) -> list[str]:
    text = (ROOT / 'src' / pkg / 'setup.py').read_text()
    return re.findall(r"'([A-Za-z_][\w]*)\s*=\s*[\w.]+:\w+'", text)


@pytest.mark.parametrize('pkg', PACKAGES)
def test_package_is_ament_python_format_3(pkg):
    root = ROOT / 'src' / pkg
    tree = ET.parse(root / 'package.xml').getroot()
    assert tree.get('format') == '3'
    assert tree.findtext('name') == pkg
    assert tree.find('export/build_type').text == 'ament_python'
    assert (root / 'resource' / pkg).is_file()
    cfg = configparser.ConfigParser()
    cfg.read(root / 'setup.cfg')
    assert cfg['install']['install_scripts'] == f'$base/lib/{pkg}'
    assert cfg['develop']['script_dir'] == f'$base/lib/{pkg}'
    deps = [e.text for e in tree.iter('exec_depend')]
    assert deps, f'{pkg} declares no exec_depend'


def test_expected_executables_are_declared():
    found = {pkg: declared_executables(pkg) for pkg in PACKAGES}
    assert found['pprobot_sim'] == ['plant_node']
    assert found['pprobot_vision'] == ['tracker_node']
    assert sorted(found['pprobot_control']) == ['controller_node', 'reference_node']
    assert sorted(found['pprobot_tools']) == ['pprobot', 'robot_markers_node']


@pytest.fixture(scope='module')
def colcon_install(tmp_path_factory):
    if not COLCON.exists():
        pytest.fail(f'colcon not found at {COLCON}: scripts/setup.sh installs colcon-core and colcon-ros')
    work = tmp_path_factory.mktemp('colcon')
    env = dict(os.environ)
    proc = subprocess.run([str(COLCON), '--log-base', str(work / 'log'), 'build', '--base-paths', str(ROOT / 'src'),
                           '--build-base', str(work / 'build'), '--install-base', str(work / 'install')],
                          cwd=work, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return work / 'install'


@pytest.mark.timeout(400)       # the build itself may take up to its 300 s (first test that uses it)
def test_colcon_builds_every_package(colcon_install):
    for pkg in PACKAGES:
        assert (colcon_install / pkg / 'share' / pkg / 'package.xml').is_file()
        assert (colcon_install / pkg / 'share' / 'ament_index' / 'resource_index' / 'packages' / pkg).is_file()


@pytest.mark.timeout(400)
@pytest.mark.parametrize('pkg', PACKAGES)
def test_every_executable_lands_in_lib_pkg(colcon_install, pkg):
    for exe in declared_executables(pkg):
        path = colcon_install / pkg / 'lib' / pkg / exe
        assert path.is_file(), f'{path} missing'
        assert os.access(path, os.X_OK)


@pytest.mark.timeout(400)
def test_installed_tree_runs_without_the_sources(colcon_install, tmp_path):
    site = sorted(str(p) for p in colcon_install.glob('*/lib/python3*/site-packages'))
    rig = colcon_install / 'pprobot_model' / 'lib' / f'python{sys.version_info.major}.{sys.version_info.minor}' \
        / 'site-packages' / 'pprobot_model' / 'rig.yaml'
    assert rig.is_file() and not rig.is_symlink(), 'rig.yaml must be installed as a real file'
    assert rig.read_text() == (ROOT / 'config' / 'rig.yaml').read_text()
    env = {k: v for k, v in os.environ.items() if k != 'PYTHONPATH'}
    env['PYTHONPATH'] = os.pathsep.join(site)
    # run from an empty folder with the editable installs hidden: the install tree must be enough
    code = ('import sys; sys.path[:] = [p for p in sys.path if "/src/pprobot_" not in p and "__editable__" not in p];'
            'import pprobot_model, pprobot_tools.cli as c; assert "/src/" not in pprobot_model.__file__, pprobot_model.__file__;'
            'r = pprobot_model.Rig.default(); print(r.L)')
    proc = subprocess.run([sys.executable, '-S', '-c', 'import site; site.main();' + code], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == '0.15'
