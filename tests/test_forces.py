"""Forces from the equilibrium (drake_cath.statics.forces) against energy differences: the
wall multipliers give the minimised energy's derivative (envelope theorem), the torque is
∂E*/∂θ, the push is ∂E*/∂L; bad friction coefficients are refused."""

import dataclasses
import math

import numpy as np
import pytest

from drake_cath.core.errors import ConfigError
from drake_cath.core.tools import check_friction_coefficient
from drake_cath.planning.plan_forces import move_mean_push
from drake_cath.statics import forces
from drake_cath.statics.telescoping import TelescopingStatics
from drake_cath.statics.validation import torus_tube_case

M = 48  # 60 mm into the torus: the wire presses on its outer wall


@pytest.fixture(scope="module", params=["fast", "snopt"])
def torus(request):
    statics, theta = torus_tube_case(request.param)
    result = None
    for m in range(8, M + 1, 4):
        result = statics.move(result, [m], [theta])
    assert result.success and len(result.contact_nodes) > 0
    return statics, theta, result


def minimised_energy(statics, segment_length, segments, rotations, warm):
    other = TelescopingStatics(statics.tools, segment_length, statics.p_WB, statics.R_WB,
                               statics.lumen, statics.gravity_W, solver=statics.backend)
    result = other.solve(segments, rotations, warm_start=warm)
    assert result.success
    return result.energy_J


def test_multiplier_force_is_the_energy_difference_in_the_torus(torus):
    statics, theta, result = torus
    from_multipliers = forces.scaling_derivative(statics, result)
    h = 1e-4 * statics.l  # smaller steps reach E*'s rounding (1e-13 relative)
    plus, minus = (minimised_energy(statics, statics.l + s * h, [M], [theta], result)
                   for s in (+1, -1))
    central = (plus - minus) / (2 * h)
    assert abs(from_multipliers - central) < 1e-6 * abs(central)
    # Without the wall's term the identity fails by far more: the contact carries it.
    lam = forces.wall_normal_forces(statics, result)
    frictionless_free = forces.scaling_derivative(statics, result, np.zeros_like(lam))
    assert abs(frictionless_free - central) > 1e-3 * abs(central)
    # For one tool dE*/dl = M dE*/dL: the one-segment central difference agrees to O(l).
    push, method = forces.insertion_push(statics, result, 0)
    assert method == "central"
    assert push == pytest.approx(from_multipliers / M, rel=5e-3)


def test_push_probes_get_no_snopt_fallback_and_are_computed_once(torus):
    statics, theta, result = torus
    if statics.solver_name != "fast":
        pytest.skip("the fallback is the fast backend's")
    hobbled = dataclasses.replace(statics.backend, max_iterations=1)  # one SQP step: fails
    probe = dataclasses.replace(hobbled, snopt_fallback=False)
    failed = statics.move(result, [M + 1], [theta], backend=probe)
    assert not failed.success and failed.solver == "fast"
    rescued = statics.move(result, [M + 1], [theta], backend=hobbled)
    assert rescued.success and rescued.solver == "fast->snopt"
    assert forces.insertion_push(statics, result, 0) is forces.insertion_push(statics, result, 0)


def test_kkt_multipliers_are_the_solver_multipliers(torus):
    statics, _, result = torus
    lam = forces.wall_normal_forces(statics, result)
    assert np.sum(lam) > 0.1  # N: a real contact
    assert np.allclose(forces.kkt_multipliers(statics, result), lam[1:], rtol=1e-6,
                       atol=1e-9)


def test_torque_is_the_energy_derivative_in_rotation(torus):
    statics, theta, result = torus
    # Turned 40° off the torus plane the pre-bent tip presses sideways: a real torque.
    theta = theta - math.radians(40)
    result = statics.move(result, [M], [theta])
    assert result.success
    torque = forces.base_torques(statics, result)[0]
    h = 1e-4
    plus, minus = (minimised_energy(statics, statics.l, [M], [theta + s * h], result)
                   for s in (+1, -1))
    central = (plus - minus) / (2 * h)
    assert abs(torque) > 1e-5
    assert torque == pytest.approx(central, rel=1e-5, abs=1e-12)


@pytest.mark.parametrize("mu", [-0.1, 1.5, math.nan])
def test_a_friction_coefficient_outside_0_1_is_refused(mu):
    with pytest.raises(ConfigError, match=r"outside \[0, 1\]"):
        check_friction_coefficient(mu, "--mu")


def test_friction_only_adds_to_the_push(torus):
    statics, _, result = torus
    pushes = [forces.insertion_push(statics, result, 0)]
    free = forces.equilibrium_forces(statics, result, [0.0], pushes=pushes).tools[0]
    rough = forces.equilibrium_forces(statics, result, [0.1], pushes=pushes).tools[0]
    assert free.push_friction_N == free.push_N
    wall = rough.wall_normal_N
    # At least μ Σ N, and the capstan-type increments stay a small multiple of it here.
    assert 0.1 * wall <= rough.push_friction_N - rough.push_N <= 0.1 * wall * math.e


def test_move_mean_push_is_the_work_over_the_insertion(torus):
    statics, theta, result = torus
    further = statics.move(result, [M + 4], [theta])
    (mean,) = move_mean_push(statics, result, further)
    assert mean == pytest.approx((further.energy_J - result.energy_J) / (4 * statics.l),
                                 rel=1e-5)
    # The work over 5 mm lies between the pushes at its ends' equilibria (trapezoid rule).
    ends = [forces.insertion_push(statics, r, 0)[0] for r in (result, further)]
    assert min(ends) * 0.9 <= mean <= max(ends) * 1.1, (ends, mean)
    assert move_mean_push(statics, result, statics.move(result, [M], [theta + 0.1])) == [None]
