"""config/foxglove_layout.json: a Foxglove layout whose panels show what pprobot view serves."""
import json
import re
from pathlib import Path

from pprobot_tools.view import relayed_topics

LAYOUT = Path(__file__).resolve().parents[2] / 'config' / 'foxglove_layout.json'


def _panels(node):
    if isinstance(node, str):
        return [node]
    return _panels(node['first']) + _panels(node['second'])


def test_the_layout_has_the_robot_image_plots_and_diagnostics_on_served_topics():
    layout = json.loads(LAYOUT.read_text())
    panels = _panels(layout['layout'])
    assert sorted(panels) == sorted(layout['configById'])
    kinds = sorted(p.split('!')[0] for p in panels)
    assert kinds == ['3D', 'DiagnosticSummary', 'Image', 'Plot', 'Plot']
    config = layout['configById']
    served = {t.topic for t in relayed_topics()}
    assert set(config['3D!pprobot']['topics']) == {'/pprobot/robot_markers'}
    assert config['3D!pprobot']['followTf'] == 'pprobot_base'
    assert config['Image!pprobot']['imageMode']['imageTopic'] in served
    assert config['DiagnosticSummary!pprobot']['topicToRender'] in served
    paths = [p['value'] for key in ('Plot!pixels', 'Plot!torques') for p in config[key]['paths']]
    topics = {re.match(r'(/[\w/]+)\.', v).group(1) for v in paths}
    assert topics == {'/pprobot/end_effector_px', '/pprobot/reference_px', '/pprobot/motor_torques'}
    assert topics <= served
