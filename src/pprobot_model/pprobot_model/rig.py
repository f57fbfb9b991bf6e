"""The rig's physical parameters: geometry, links, drives, friction, load, camera, encoders, timing.

Every value lives in ``config/rig.yaml`` (section ``/**``, read by every node) with its unit and provenance;
this module only describes and validates them (:data:`RIG_PARAMS`) and holds them in the frozen
:class:`Rig`.  Conventions (shared/docs/ARCHITECTURE.md §5): base joints on an equilateral triangle of side
``d`` centred at the origin, ``A_1`` at 90°, ``A_2`` at 210°, ``A_3`` at 330°.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from .params import ParameterError, ParamSpec, merge_params_files, validate_params

__all__ = ['Rig', 'RIG_PARAMS', 'RIG_NODE', 'default_rig_file']

RIG_NODE = 'plant'
"""Node whose section of the parameter files holds the rig (the plant simulates the rig)."""

_P = ParamSpec
RIG_PARAMS: tuple[ParamSpec, ...] = (
    _P('geometry.base_side_m', 'float', 'side d of the base triangle of active joints [m]', 0.0, None, True),
    _P('geometry.link_length_m', 'float', 'length L of every link, a_i = b_i = L [m]', 0.0, None, True),
    _P('geometry.working_mode', 'int[]', 'branch sign of eq. 8 per leg, +1 or -1 [-]', length=3, choices=(-1, 1)),
    _P('links.proximal_mass_kg', 'float', 'mass m_i1 of link a_i [kg]', 0.0, None, True),
    _P('links.proximal_com_m', 'float', 'centre of mass r_i1 of link a_i from A_i [m]', 0.0),
    _P('links.proximal_inertia_kgm2', 'float', 'inertia I_i1 of link a_i about its centre of mass [kg m^2]', 0.0),
    _P('links.distal_mass_kg', 'float', 'mass m_i2 of link b_i [kg]', 0.0, None, True),
    _P('links.distal_com_m', 'float', 'centre of mass r_i2 of link b_i from P_i [m]', 0.0),
    _P('links.distal_inertia_kgm2', 'float', 'inertia I_i2 of link b_i about its centre of mass [kg m^2]', 0.0),
    _P('links.end_effector_mass_kg', 'float', 'point mass of the end-effector pin [kg]', 0.0),
    _P('drive.rotor_inertia_kgm2', 'float', 'motor rotor inertia, motor side [kg m^2]', 0.0),
    _P('drive.gear_ratio', 'float', 'belt reduction motor:joint [-]', 0.0, None, True),
    _P('drive.torque_limit_nm', 'float', 'actuator torque limit, joint side [N m]', 0.0, None, True),
    _P('friction.active_viscous_nms', 'float', 'viscous friction at each active joint [N m s/rad]', 0.0),
    _P('friction.passive_viscous_nms', 'float', 'viscous friction at each passive joint [N m s/rad]', 0.0),
    _P('friction.active_coulomb_nm', 'float', 'Coulomb friction at each active joint [N m]', 0.0),
    _P('friction.coulomb_smoothing_rad_s', 'float', 'velocity scale of the tanh-smoothed Coulomb friction [rad/s]', 0.0, None, True),
    _P('load.active_torque_nm', 'float[]', 'constant load torque N_bar at the active joints [N m]', length=3),
    _P('camera.scale_px_per_m', 'float', 'product eta*h of eq. 30 (both negative in the paper) [px/m]', 0.0, None, True),
    _P('camera.optical_axis_m', 'float[]', 'intersection O of the optical axis with the robot plane [m]', length=2),
    _P('camera.image_centre_px', 'float[]', 'image centre C_i (column, row) [px]', length=2),
    _P('camera.rotation_rad', 'float', 'camera rotation beta about its optical axis [rad]', -math.pi, math.pi),
    _P('camera.width_px', 'int', 'image width [px]', 1, 4096),
    _P('camera.height_px', 'int', 'image height [px]', 1, 4096),
    _P('camera.marker_radius_px', 'float', 'radius of the bright marker disc in the image [px]', 0.5, 20.0),
    _P('camera.marker_level', 'float', 'grey level of the marker [0-255]', 0.0, 255.0),
    _P('camera.background_level', 'float', 'grey level of the background [0-255]', 0.0, 255.0),
    _P('camera.noise_std', 'float', 'standard deviation of the additive Gaussian pixel noise [grey levels]', 0.0, 100.0),
    _P('camera.blur_sigma_px', 'float', 'standard deviation of the Gaussian optical blur, 0 = none [px]', 0.0, 10.0),
    _P('camera.seed', 'int', 'seed of the pixel-noise generator [-]', 0),
    _P('encoders.incremental_counts_per_rev', 'int', 'incremental encoder counts per joint revolution [-]', 1),
    _P('encoders.absolute_counts_per_rev', 'int', 'absolute encoder counts per revolution [-]', 1),
    _P('timing.control_period_s', 'float', 'master clock: encoder sampling and torque update period [s]', 1e-5, 0.1),
    _P('timing.vision_period_s', 'float', 'camera exposure period [s]', 1e-4, 1.0),
    _P('timing.vision_delay_s', 'float', 'delay from exposure to the measurement reaching the controller [s]', 0.0, 1.0),
    _P('timing.absolute_period_s', 'float', 'absolute-encoder sampling period [s]', 1e-4, 1.0),
    _P('timing.substeps_per_tick', 'int', 'RK4 integration substeps per control period [-]', 1, 100),
    _P('limits.min_abs_sin_alpha', 'float', 'mechanical stop: smallest |sin alpha_i| the legs can reach [-]', 0.0, 1.0, True, False, ),
    _P('initial.end_effector_m', 'float[]', 'end-effector position X at start [m]', length=2),
)


def default_rig_file() -> Path:
    """Path of the packaged ``rig.yaml`` (a link to the repository's ``config/rig.yaml``)."""
    return Path(str(resources.files('pprobot_model').joinpath('rig.yaml')))


@dataclass(frozen=True)
class Rig:
    """Validated, immutable rig parameters (SI units, radians; image quantities in pixels).

    Build it with :meth:`default`, :meth:`from_file` or :meth:`from_params`; derived
    quantities (base positions, per-leg inertia constants) are computed once here.
    """

    params: Mapping[str, Any] = field(repr=False)
    L: float = field(init=False)
    d: float = field(init=False)
    base: np.ndarray = field(init=False, repr=False)
    base_xy: tuple = field(init=False, repr=False)
    mode: tuple[int, int, int] = field(init=False)

    def __post_init__(self):
        p = validate_params(RIG_PARAMS, self.params)
        object.__setattr__(self, 'params', p)
        L, d = p['geometry.link_length_m'], p['geometry.base_side_m']
        circumradius = d / math.sqrt(3.0)
        if 2.0 * L <= circumradius:
            raise ParameterError('geometry.link_length_m',
                                 f'2L = {2 * L:g} m must exceed the base circumradius {circumradius:g} m '
                                 'or no point reaches all three legs')
        if 2.0 * L >= d:
            raise ParameterError('geometry.link_length_m',
                                 f'the paper requires a_i + b_i = 2L < d; got 2L = {2 * L:g} m, d = {d:g} m')
        if p['camera.marker_level'] <= p['camera.background_level']:
            raise ParameterError('camera.marker_level', 'the marker must be brighter than the background')
        angles = np.radians([90.0, 210.0, 330.0])
        base = np.stack([circumradius * np.cos(angles), circumradius * np.sin(angles)], axis=1)
        base.setflags(write=False)
        base_xy = tuple((float(bx), float(by)) for bx, by in base)
        for name, value in (('L', L), ('d', d), ('base', base), ('base_xy', base_xy),
                            ('mode', p['geometry.working_mode'])):
            object.__setattr__(self, name, value)

    # --- construction -------------------------------------------------------------------------
    @classmethod
    def from_params(cls, params: Mapping[str, Any], **overrides) -> 'Rig':
        """From a flat ``{dotted name: value}`` mapping; ``overrides`` use ``__`` for dots."""
        merged = dict(params)
        merged.update({k.replace('__', '.'): v for k, v in overrides.items()})
        return cls(merged)

    @classmethod
    def from_file(cls, *paths: str | Path, **overrides) -> 'Rig':
        """From one or more ROS parameter files (section ``/**/plant`` or ``/**``).

        A name no node of the graph would read (:func:`pprobot_model.registry.refuse_unknown`)
        is refused, as the nodes refuse it.
        """
        from .registry import refuse_unknown
        refuse_unknown(paths)
        params = merge_params_files(paths, RIG_NODE)
        return cls.from_params({k: v for k, v in params.items() if k in _RIG_NAMES}, **overrides)

    @classmethod
    def default(cls, **overrides) -> 'Rig':
        """The documented rig of ``config/rig.yaml``."""
        return cls.from_file(default_rig_file(), **overrides)

    def replace(self, **overrides) -> 'Rig':
        """A copy with some parameters changed (``camera__rotation_rad=0.1``)."""
        return Rig.from_params(self.params, **overrides)

    def __getitem__(self, name: str) -> Any:
        return self.params[name]

    # --- derived constants ----------------------------------------------------------------------
    @property
    def leg_inertia(self) -> tuple[float, float, float]:
        """(lambda, beta, gamma) of eq. 24 for every leg, rotor inertia reflected into lambda [kg m^2]."""
        p = self.params
        m1, r1, I1 = p['links.proximal_mass_kg'], p['links.proximal_com_m'], p['links.proximal_inertia_kgm2']
        m2, r2, I2 = p['links.distal_mass_kg'], p['links.distal_com_m'], p['links.distal_inertia_kgm2']
        a = self.L
        rotor = p['drive.rotor_inertia_kgm2'] * p['drive.gear_ratio'] ** 2
        lam = m1 * r1 ** 2 + I1 + m2 * (a ** 2 + r2 ** 2) + I2 + rotor
        return lam, m2 * a * r2, m2 * r2 ** 2 + I2


_RIG_NAMES = {s.name for s in RIG_PARAMS}
