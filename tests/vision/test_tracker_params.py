"""The tracker's parameter specs: importable without OpenCV, the same objects the tracker uses."""
import subprocess
import sys

from pprobot_vision import tracker, tracker_params


def test_given_the_tracker_then_its_specs_are_those_of_tracker_params_one_per_config_field():
    import dataclasses
    assert tracker.TRACKER_PARAMS is tracker_params.TRACKER_PARAMS
    fields = {f.name for f in dataclasses.fields(tracker.TrackerConfig)}
    assert {s.name for s in tracker_params.TRACKER_PARAMS} == fields
    assert set(tracker.TrackerConfig().as_params()) == fields


def test_given_no_opencv_and_no_numba_then_the_specs_and_the_registry_still_import():
    code = '''
import sys, importlib.abc
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in ('cv2', 'rclpy', 'numba'):
            raise ImportError('blocked: ' + name)
sys.meta_path.insert(0, Block())
from pprobot_vision.tracker_params import TRACKER_PARAMS
from pprobot_model.registry import declared_names
assert 'min_area_px' in declared_names('tracker')
print('ok')
'''
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and proc.stdout.strip() == 'ok', proc.stderr
