"""ROS-free core of pprobot: the redundant planar 3-RRR parallel robot, its camera, the visual
PID law of the paper (eq. 44), the stability conditions (eq. 47-48), the rig's plant, the one
closed-loop core every driver runs (:class:`RigClock` for the plant side, :class:`ControllerCore`
for the controller side, :class:`LockstepInputs` between them in lockstep) and the offline
closed-loop experiment with its response metrics.  numpy, and numba for the plant's compiled
kernel (:mod:`pprobot_model.kernel`, imported only by what simulates the plant); it never imports ROS.

Public API (stable, see shared/docs/ARCHITECTURE.md §5)::

    rig = Rig.default()
    X = fk(rig, theta); theta = ik(rig, X, mode=(1, 1, 1)); alpha = passive_angles(rig, theta, X)
    S, H = jacobians(rig, theta, alpha)
    M = mass_matrix(rig, X); C = coriolis_matrix(rig, X, Xdot)
"""
from .camera import MarkerRenderer, project, rotation, unproject
from .control_law import (CONTROLLER_PARAMS, SATURATIONS, ControllerConfig, VelocityEstimator,
                          VisualPID, class_f_margin, jacobian_from_angles, rotated_error, saturation)
from .dynamics import Dynamics, coriolis_matrix, gravity_load, kinetic_energy, mass_matrix
from .controller_core import ControllerCore, CoreConfig
from .experiment import ExperimentResult, ExperimentSetup, load_experiment, run_experiment
from .kinematics import (SingularityError, WorkspaceError, fk, ik, in_workspace, jacobian_rates,
                         jacobians, passive_angles, singularity_measure)
from .metrics import compute_metrics
from .params import ParameterError, ParamSpec
from .plant import Plant, StepInfo
from .reference import REFERENCE_PARAMS, Reference, ReferenceConfig
from .lockstep import SIM_EPOCH_NS, LockstepInputs
from .rig import RIG_PARAMS, Rig
from .plant_config import PlantConfig
from .rig_clock import RigClock
from .schedule import Schedule
from .stability import GainCheck, check_gains, workspace_bounds

__all__ = [
    'Rig', 'RIG_PARAMS', 'ParamSpec', 'ParameterError',
    'fk', 'ik', 'passive_angles', 'jacobians', 'jacobian_rates', 'singularity_measure', 'in_workspace',
    'WorkspaceError', 'SingularityError',
    'Dynamics', 'mass_matrix', 'coriolis_matrix', 'gravity_load', 'kinetic_energy',
    'project', 'unproject', 'rotation', 'MarkerRenderer',
    'ControllerConfig', 'CONTROLLER_PARAMS', 'VisualPID', 'VelocityEstimator', 'SATURATIONS',
    'saturation', 'class_f_margin', 'jacobian_from_angles', 'rotated_error',
    'check_gains', 'workspace_bounds', 'GainCheck',
    'Plant', 'StepInfo', 'Reference', 'ReferenceConfig', 'REFERENCE_PARAMS',
    'ExperimentSetup', 'ExperimentResult', 'load_experiment', 'run_experiment', 'compute_metrics',
    # the one closed-loop core: plant side, controller side, the lockstep tick gate
    'RigClock', 'Schedule', 'PlantConfig', 'ControllerCore', 'CoreConfig', 'LockstepInputs',
    'SIM_EPOCH_NS',
]
