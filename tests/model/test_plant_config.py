"""The plant node's own parameters (pprobot_model.plant_config): defaults with units, refusals
naming the parameter, config/plant.yaml."""
from pathlib import Path

import pytest

from pprobot_model import ParameterError
from pprobot_model.plant_config import PLANT_DEFAULTS, PLANT_PARAMS, PlantConfig

ROOT = Path(__file__).resolve().parents[2]

# --- configuration -------------------------------------------------------------------------------

def test_given_the_defaults_then_every_node_parameter_has_one_and_a_unit():
    assert set(PLANT_DEFAULTS) == {s.name for s in PLANT_PARAMS}
    assert all(s.description.endswith(']') for s in PLANT_PARAMS)
    assert PlantConfig.from_params({}).to_params() == PLANT_DEFAULTS


@pytest.mark.parametrize('name, value', [('watchdog_timeout_s', 0.0), ('camera_latency_s', -0.001),
                                         ('diagnostics_period_s', 0.0), ('busy_wait_s', 0.01),
                                         ('max_catchup_s', 'soon'), ('ground_truth_period_s', -0.005),
                                         ('ground_truth_period_s', 2.0)])
def test_given_a_bad_node_parameter_then_the_error_names_it(name, value):
    with pytest.raises(ParameterError) as info:
        PlantConfig.from_params({name: value})
    assert str(info.value).startswith(name)


@pytest.mark.parametrize('realtime, middleware, ok', [(50, 45, True), (50, 50, True), (0, 45, True),
                                                     (40, 45, False), (1, 99, False)])
def test_middleware_threads_above_their_loop_are_refused_naming_middleware_priority(
        realtime, middleware, ok):
    # the default 45 under a loop lowered to 40 would preempt the loop at every sample
    params = {'realtime_priority': realtime, 'middleware_priority': middleware}
    if ok:
        assert PlantConfig.from_params(params).middleware_priority == middleware
        return
    with pytest.raises(ParameterError) as info:
        PlantConfig.from_params(params)
    assert str(info.value).startswith('middleware_priority')
    assert f'above realtime_priority {realtime}' in str(info.value)


def test_given_config_plant_yaml_then_it_holds_exactly_the_node_defaults_and_no_rig_value():
    from pprobot_model.params import load_params_file
    from pprobot_model.rig import RIG_PARAMS

    values = load_params_file(ROOT / 'config' / 'plant.yaml', 'plant')
    assert values == PLANT_DEFAULTS
    assert not {s.name for s in RIG_PARAMS} & set(values)
