"""The layering of the packages (docs/ARCHITECTURE.md), read from the source's import statements:

- pprobot_model is robot math, the timing model and the experiment: no ROS, no OS real-time call
  (ctypes, os.sched_*, prctl) and no other pprobot package but the ROS-free tracker;
- a node module never imports another node module;
- tests and benches take the codecs from the wire layer (pprobot_interfaces), never from a node;
- no node module handles bytes itself (no ``struct``): the raw CDR is pprobot_interfaces.cdr's.
"""
import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / 'src'
ROS = ('rclpy', 'rcl_interfaces', 'rosidl_runtime_py', 'sensor_msgs', 'geometry_msgs', 'std_msgs',
       'diagnostic_msgs', 'builtin_interfaces', 'rosgraph_msgs', 'visualization_msgs')
NODE_MODULES = sorted(p for p in SRC.glob('pprobot_*/pprobot_*/*_node.py'))


def imports(path: Path) -> list[str]:
    """Every module name ``path`` imports (``from x import y`` gives ``x`` and ``x.y``)."""
    names = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.append(node.module)
            names += [f'{node.module}.{a.name}' for a in node.names]
    return names


def attribute_calls(path: Path) -> set[str]:
    """``a.b`` for every attribute ``b`` read on a name ``a`` (``os.sched_setscheduler``)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name):
            out.add(f'{node.value.id}.{node.attr}')
    return out


def model_modules():
    return sorted((SRC / 'pprobot_model' / 'pprobot_model').rglob('*.py'))


def test_the_model_imports_no_ros_and_no_real_time_os_call():
    bad = []
    for path in model_modules():
        for name in imports(path):
            top = name.split('.')[0]
            if top in ROS or top in ('ctypes', 'pprobot_interfaces', 'pprobot_sim', 'pprobot_control',
                                     'pprobot_tools'):
                bad.append(f'{path.name}: import {name}')
        bad += [f'{path.name}: {call}' for call in attribute_calls(path)
                if call.startswith('os.sched_') or call.endswith('.prctl')]
    assert len(model_modules()) > 15 and bad == []


def test_no_node_module_imports_another_node_module():
    node_names = {f'{p.parent.name}.{p.stem}' for p in NODE_MODULES}
    assert len(node_names) >= 5
    bad = [f'{p.parent.name}/{p.name}: {name}' for p in NODE_MODULES for name in imports(p)
           if name in node_names and name != f'{p.parent.name}.{p.stem}']
    assert bad == []


def test_tests_and_benches_import_no_node_module_for_codecs():
    node_names = {f'{p.parent.name}.{p.stem}' for p in NODE_MODULES}
    bad = []
    for path in sorted((ROOT / 'tests').rglob('*.py')) + sorted((ROOT / 'bench').glob('*.py')):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom) and node.module in node_names:
                # a node's own test may import the node (its class, main, parameters): not a codec
                codecs = [a.name for a in node.names if a.name.startswith(('Raw', 'parse', 'read_'))
                          or 'cdr' in a.name]
                bad += [f'{path.relative_to(ROOT)}: {node.module}.{c}' for c in codecs]
    assert bad == []


def test_no_node_module_reads_or_writes_bytes_itself():
    bad = [f'{p.parent.name}/{p.name}' for p in NODE_MODULES
           if any(name.split('.')[0] == 'struct' for name in imports(p))]
    assert bad == []
