"""The ROS-free core imports and runs with rclpy (and every ROS message package) unavailable."""
import subprocess
import sys

BLOCKER = '''
import sys, importlib.abc
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in ('rclpy', 'rcl_interfaces', 'sensor_msgs', 'geometry_msgs', 'std_msgs',
                                  'diagnostic_msgs', 'builtin_interfaces', 'rosidl_runtime_py', 'cv2'):
            raise ImportError('blocked: ' + name)
sys.meta_path.insert(0, Block())
'''


def run(code):
    return subprocess.run([sys.executable, '-c', BLOCKER + code], capture_output=True, text=True, timeout=120)


def test_model_imports_and_runs_without_ros():
    proc = run('''
import pprobot_model as m
rig = m.Rig.default()
theta = m.ik(rig, (0.0, 0.02))
assert abs(m.fk(rig, theta)[1] - 0.02) < 1e-12
from pprobot_model.experiment import load_experiment, run_experiment
import pathlib
assert 'rclpy' not in sys.modules
print('ok')
''')
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == 'ok'


def test_blocker_really_blocks_rclpy():
    proc = run('import rclpy')
    assert proc.returncode != 0 and 'blocked: rclpy' in proc.stderr


def test_tracker_runs_without_opencv():
    proc = run('''
import numpy as np
from pprobot_vision.tracker import MarkerTracker
image = np.full((32, 32), 20, np.uint8)
image[10:14, 20:24] = 220
result = MarkerTracker().update(image)
assert result.found and (result.x_px, result.y_px) == (21.5, 11.5), result
assert 'cv2' not in sys.modules
print('ok')
''')
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == 'ok'
