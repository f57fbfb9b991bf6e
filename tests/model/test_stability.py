"""Proposition 2 (eq. 47-48) over the workspace, for the paper's gains and for gains that change the verdict."""

import math
from pathlib import Path

import numpy as np
import pytest

from pprobot_model import (check_gains, coriolis_matrix, ik, in_workspace, load_experiment, mass_matrix,
                           passive_angles, unproject, workspace_bounds)

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope='module')
def paper():
    return load_experiment(ROOT / 'config' / 'experiments' / 'paper.yaml')


@pytest.fixture(scope='module')
def bounds(paper):
    return workspace_bounds(paper.rig)


def test_given_the_field_of_view_then_the_bounds_are_physical(paper, bounds):
    rig = paper.rig
    assert bounds.points > 100
    assert 0.0 < bounds.lambda_min_M <= bounds.lambda_max_M
    assert bounds.k_C1 > 0.0
    assert bounds.min_abs_sin_alpha == rig['limits.min_abs_sin_alpha']
    X = np.array(bounds.X_at_lambda_max)
    assert in_workspace(rig, X)
    assert np.linalg.eigvalsh(mass_matrix(rig, X))[-1] == pytest.approx(bounds.lambda_max_M, rel=1e-12)
    # the mass at the image centre is inside the bounds
    ev = np.linalg.eigvalsh(mass_matrix(rig, unproject(rig, (64.0, 64.0))))
    assert bounds.lambda_min_M <= ev[0] and ev[1] <= bounds.lambda_max_M


def test_given_the_papers_gains_then_eq_47_fails_and_eq_48_holds(paper, bounds):
    check = check_gains(paper.rig, paper.controller, bounds=bounds)
    assert not check.cond47_holds
    assert check.cond48_holds
    assert check.cond47_lhs == 0.004
    # eq. 47-48 with eps = 1 px (controller.yaml) and eta h = 600 px/m (rig.yaml) as literals
    assert check.cond47_rhs == pytest.approx(bounds.lambda_max_M + math.sqrt(2) * 1.0 * bounds.k_C1 / 600.0)
    assert check.cond48_lhs == 0.22
    assert check.cond48_rhs == pytest.approx(0.176 + 2 * bounds.lambda_max_M / 600.0)
    assert check.m == pytest.approx(math.tanh(1.0), abs=1e-6)
    assert any('viscous friction' in note for note in check.notes)
    d = check.as_dict()
    assert d['eq47']['holds'] is False and d['eq48']['holds'] is True


def field_of_view_grid(rig, grid):
    """The camera's field of view (pixel edges -0.5 .. 127.5) mapped to the robot frame by eq. 30
    written out: X = O + R(beta) (Xi - C_i) / (eta h)."""
    b = rig['camera.rotation_rad']
    R = np.array([[math.cos(b), -math.sin(b)], [math.sin(b), math.cos(b)]])
    O, Ci, eta_h = np.array(rig['camera.optical_axis_m']), np.array(rig['camera.image_centre_px']), 600.0
    edges = np.linspace(-0.5, 127.5, grid)
    return [O + R @ (np.array([c, r]) - Ci) / eta_h for r in edges for c in edges]


def test_given_a_grid_then_k_c2_and_lambda_max_are_their_definitions_computed_here(paper):
    """k_C1 = max over the region and unit Xdot of ||C(X, Xdot)||_2 (Property 3), on a 9 x 9 grid of
    the field of view restricted to |sin alpha_i| >= 0.1, 120 directions over the whole circle;
    k_C2 = sqrt(2) eps k_C1 / (eta h) (the step before eq. 54); lambda_max(M) over the same grid."""
    rig = paper.rig
    limit = 0.1
    k_c1, lmax, lmin, n = 0.0, 0.0, math.inf, 0
    dirs = [np.array([math.cos(a), math.sin(a)]) for a in np.linspace(0, 2 * math.pi, 120, endpoint=False)]
    for X in field_of_view_grid(rig, 9):
        try:
            theta = ik(rig, X)
        except ValueError:
            continue
        if np.abs(np.sin(passive_angles(rig, theta, X))).min() < limit:
            continue
        n += 1
        ev = np.linalg.eigvalsh(mass_matrix(rig, X))
        lmax, lmin = max(lmax, ev[-1]), min(lmin, ev[0])
        k_c1 = max(k_c1, max(np.linalg.norm(coriolis_matrix(rig, X, v), 2) for v in dirs))
    k_c2 = math.sqrt(2.0) * 1.0 * k_c1 / 600.0
    b = workspace_bounds(rig, grid=9, directions=64)
    check = check_gains(rig, paper.controller, bounds=b)
    assert b.points == n > 20
    assert b.lambda_max_M == pytest.approx(lmax, rel=1e-12) and b.lambda_min_M == pytest.approx(lmin, rel=1e-12)
    # 64 directions over a half turn against 120 over a whole one: within 0.1 %, never above
    assert k_c2 * (1 - 1e-3) <= check.k_C2 <= k_c2 * (1 + 1e-12)
    assert check.cond47_rhs == pytest.approx(lmax + k_c2, rel=1e-3)
    assert check.cond48_rhs == pytest.approx(0.176 + 2 * lmax / 600.0, rel=1e-12)


def test_given_kd_above_lambda_max_plus_kc2_then_eq_47_holds(paper, bounds):
    k_c2 = math.sqrt(2) * 1.0 * bounds.k_C1 / 600.0          # eps = 1 px, eta h = 600 px/m
    kd = 1.01 * (bounds.lambda_max_M + k_c2)
    check = check_gains(paper.rig, paper.controller.replace(gains__kd=[kd, 2 * kd]), bounds=bounds)
    assert check.cond47_holds and check.cond48_holds
    just_below = 0.99 * (bounds.lambda_max_M + k_c2)
    assert not check_gains(paper.rig, paper.controller.replace(gains__kd=[just_below, 2 * kd]),
                           bounds=bounds).cond47_holds


@pytest.mark.parametrize('ki', [[0.22, 0.1], [0.1, 0.3], [0.22, 0.22]])
def test_given_ki_at_least_kp_then_eq_48_fails(paper, bounds, ki):
    check = check_gains(paper.rig, paper.controller.replace(gains__ki=ki), bounds=bounds)
    assert not check.cond48_holds


def test_given_a_wider_region_then_lambda_max_grows(paper, bounds):
    """Nearer a singularity M grows: a looser |sin alpha| limit cannot give a smaller bound."""
    loose = workspace_bounds(paper.rig, grid=11, directions=4, min_abs_sin_alpha=0.05)
    tight = workspace_bounds(paper.rig, grid=11, directions=4, min_abs_sin_alpha=0.9)
    assert loose.points >= tight.points
    assert loose.lambda_max_M >= tight.lambda_max_M


def test_given_a_region_outside_every_leg_then_workspace_bounds_raises(paper):
    far = paper.rig.replace(camera__optical_axis_m=[1.0, 1.0])
    with pytest.raises(ValueError, match='no point'):
        workspace_bounds(far, grid=5, directions=2)
