"""Every module of src/pprobot_*/pprobot_*/ has a test module named after it in its package's
test directory (pprobot_model -> tests/model/test_<module>.py, ...; a module of a subpackage,
pprobot_interfaces/realtime/pacers.py, -> tests/interfaces/test_realtime_pacers.py). The
allow-list names the modules that have none, each with the reason; it is empty."""
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TEST_DIRS = {'pprobot_model': 'model', 'pprobot_control': 'control', 'pprobot_interfaces': 'interfaces',
             'pprobot_sim': 'sim', 'pprobot_tools': 'tools', 'pprobot_vision': 'vision'}
WITHOUT_TEST_MODULE: dict[str, str] = {}
"""'package/module.py' -> why it has no test module of its own."""


def src_modules():
    """(package, test name stem) of every module: 'pacers' of realtime/ is 'realtime_pacers'."""
    for pkg_dir in sorted((ROOT / 'src').glob('pprobot_*/pprobot_*')):
        for module in sorted(pkg_dir.rglob('*.py')):
            if module.name != '__init__.py' and '__pycache__' not in module.parts:
                yield pkg_dir.name, '_'.join(module.relative_to(pkg_dir).with_suffix('').parts)


def test_every_src_module_has_a_test_module():
    modules = list(src_modules())
    assert len(modules) > 25 and {pkg for pkg, _ in modules} == set(TEST_DIRS)
    missing = [f'{pkg}/{mod}.py -> tests/{TEST_DIRS[pkg]}/test_{mod}.py' for pkg, mod in modules
               if not (ROOT / 'tests' / TEST_DIRS[pkg] / f'test_{mod}.py').is_file()
               and f'{pkg}/{mod}.py' not in WITHOUT_TEST_MODULE]
    assert any(mod.startswith('realtime_') for _, mod in modules)     # subpackages are walked
    assert missing == []


def test_the_allow_list_names_only_modules_that_exist_and_lack_a_test_module():
    for key in WITHOUT_TEST_MODULE:
        pkg, mod = key.split('/')
        assert (ROOT / 'src' / pkg / pkg / mod).is_file(), key
        assert not (ROOT / 'tests' / TEST_DIRS[pkg] / f'test_{mod[:-3]}.py').is_file(), key
