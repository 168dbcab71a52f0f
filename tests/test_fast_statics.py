"""The fast statics path: its derivatives against finite differences, its functions against
the MathematicalProgram's own evaluators, its equilibria against SNOPT's along short
insertion and rotation sequences (torus and default arch), and its failure modes."""

import math
import time
from pathlib import Path

import numpy as np
import pytest
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff

from drake_cath.statics import kernels as fk
from drake_cath.core.kinematics import ChainState, base_rotation
from drake_cath.core.lumen import FreeSpace, TorusLumen, TubeLumen
from drake_cath.statics.program import build_program
from drake_cath.statics.sqp import FastSqp, SqpSolver, _Point
from drake_cath.statics.telescoping import TelescopingStatics
from drake_cath.core.tools import load_tool
from drake_cath.statics.validation import torus_tube_case

L_SEG = 1.25e-3
R0 = base_rotation([0.3, -0.5, 0.8], [1.0, 0.0, 0.0])
P0 = np.array([0.01, -0.02, 0.03])
ARCH = Path(__file__).resolve().parents[1] / "models" / "anatomy" / "arch_type1.yaml"
rng = np.random.default_rng(11)
GAMMAS = {
    "random": rng.normal(size=(8, 3)) * 0.3,
    "zero": np.zeros((8, 3)),
    "pure_torsion": np.column_stack([np.zeros((8, 2)), rng.normal(size=8) * 0.5]),
    "large_angles": rng.normal(size=(8, 3)) * 1.5,  # beyond the series switch at θ = 2
}


def test_coefficients_match_closed_forms_and_their_derivatives():
    fact = fk._factorials()
    for t in (1e-2, 0.3, 1.0, 3.99, 4.01, 9.0, 30.0):
        th = math.sqrt(t)
        k = fk.coefficients(t, fact)
        exact = [math.sin(th) / th, (1 - math.cos(th)) / t, (th - math.sin(th)) / th**3]
        assert np.allclose(k[:3], exact, rtol=1e-11, atol=0)
        h = 1e-5 * max(t, 1e-3)
        kp, km = fk.coefficients(t + h, fact), fk.coefficients(t - h, fact)
        # a' = d a/dt, a'' = d a'/dt (indices 1->3->4), and the same for b (2->5->6).
        for value, derivative in ((1, 3), (3, 4), (2, 5), (5, 6)):
            numeric = (kp[value] - km[value]) / (2 * h)
            assert numeric == pytest.approx(k[derivative], rel=1e-6, abs=1e-12)
    assert np.allclose(fk.coefficients(0.0, fact)[:3], [1.0, 0.5, 1 / 6])


@pytest.mark.parametrize("name", GAMMAS)
def test_chain_and_jacobians_match_the_kinematics(name):
    gamma = GAMMAS[name]
    p, R, D, Jl, B, G, coef = fk.chain(gamma, L_SEG, R0)
    reference = ChainState(gamma, L_SEG, P0, R0)
    assert np.allclose(p + P0, reference.p_W, atol=1e-15)
    assert np.allclose(R, reference.R_W, atol=1e-14)
    J = reference.flat_jacobian()
    nodes = np.arange(1, len(gamma) + 1)
    assert np.allclose(fk.node_jacobians(p, B, G, nodes), J[1:].reshape(-1, J.shape[-1]),
                       atol=1e-15)
    w = rng.normal(size=(len(gamma) + 1, 3))
    assert np.allclose(fk.force_gradient(p, B, G, w).ravel(), np.einsum("ki,kij->j", w, J),
                       atol=1e-14)
    normals = rng.normal(size=(len(gamma), 3))
    assert np.allclose(fk.constraint_jacobian(p, B, G, nodes, normals, 2.0),
                       2.0 * np.einsum("ki,kij->kj", normals, J[1:]), atol=1e-14)


@pytest.mark.parametrize("name", GAMMAS)
def test_kinematic_curvature_matches_differences_of_the_analytic_gradient(name):
    """∇²_γ Σ w_k·p_k by the O(M²) recursion against central differences of ∇_γ."""
    gamma = GAMMAS[name]
    w = rng.normal(size=(len(gamma) + 1, 3))

    def gradient(x):
        p, R, D, Jl, B, G, coef = fk.chain(x.reshape(-1, 3), L_SEG, R0)
        return fk.force_gradient(p, B, G, w).ravel()

    p, R, D, Jl, B, G, coef = fk.chain(gamma, L_SEG, R0)
    H = fk.force_hessian(gamma, L_SEG, p, R, D, Jl, B, coef, w)
    x, h = gamma.ravel(), 1e-6
    numeric = np.column_stack([(gradient(x + h * e) - gradient(x - h * e)) / (2 * h)
                               for e in np.eye(len(x))])
    assert np.max(np.abs(H - numeric)) <= 1e-6 * np.max(np.abs(H))
    assert np.allclose(H, H.T, rtol=0, atol=1e-14 * np.max(np.abs(H)))


def _lumen_hessian_error(lumen, points, h=1e-7):
    H = lumen.signed_distance_hessian(points)
    numeric = np.stack([(lumen.signed_distance(points + h * e)[1]
                         - lumen.signed_distance(points - h * e)[1]) / (2 * h)
                        for e in np.eye(3)], axis=-1)
    return np.max(np.abs(H - numeric)) / max(np.max(np.abs(H)), 1.0)


def test_torus_distance_is_the_distance_to_its_centreline_circle():
    # A torus tilted and moved off the origin: d = r - |p - nearest point of the circle|.
    center, normal = np.array([0.01, -0.02, 0.005]), np.array([0.3, -0.2, 1.0])
    torus = TorusLumen(0.04, 0.012, center, normal)
    n = normal / np.linalg.norm(normal)
    u = np.cross(n, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    circle_point = center + 0.04 * u
    offsets = np.array([0.0, 0.012, -0.005, 0.02])  # along n: centreline, wall, inside, out
    d, grad = torus.signed_distance(circle_point + offsets[:, None] * n)
    np.testing.assert_allclose(d, 0.012 - np.abs(offsets), rtol=0, atol=1e-15)
    np.testing.assert_allclose(grad[1:], -np.sign(offsets[1:])[:, None] * n, atol=1e-12)


def test_lumen_hessians_match_finite_differences():
    points = rng.normal(size=(6, 3)) * 0.006 + np.array([0.04, 0.0, 0.0])
    assert _lumen_hessian_error(TorusLumen(0.04, 0.012), points) <= 1e-5
    assert _lumen_hessian_error(TubeLumen(0.005, (0.001, 0, 0), (0.2, 0.3, 1.0)), points) <= 1e-5
    assert np.all(FreeSpace().signed_distance_hessian(points) == 0)


@pytest.fixture(scope="module")
def arch():
    from drake_cath.anatomy.anatomy import load_anatomy
    return load_anatomy(ARCH)


def arch_statics(anatomy, solver):
    return TelescopingStatics([load_tool("radifocus_glidewire_035")], L_SEG, anatomy.p_WB,
                              anatomy.R_WB, anatomy.lumen, solver=solver)


def test_smooth_field_hessian_matches_finite_differences(arch):
    points = arch.p_WB + np.array([0, 0, 0.03]) + rng.normal(size=(8, 3)) * 0.005
    assert np.all(arch.lumen.covers(points))
    assert _lumen_hessian_error(arch.lumen, points, h=1e-6) <= 1e-4


def test_fast_path_evaluates_the_same_mathematical_program():
    """Cost, gradient, constraint values and Jacobian equal those of build_program's
    bindings (AutoDiff through Drake's evaluators) at an arbitrary γ near the wall."""
    statics, theta = torus_tube_case("fast")
    problem = statics.problem([30], [theta], tip_force_W=[0.0, 0.01, 0.02])
    x = (problem.gamma_rest + rng.normal(size=problem.gamma_rest.shape) * 0.05).ravel()
    program = build_program(statics, problem)
    prog = program.prog
    x_ad = InitializeAutoDiff(x)
    costs = [b.evaluator().Eval(x_ad) for b in prog.GetAllCosts()]
    cost = sum(ExtractValue(c).ravel()[0] for c in costs)
    cost_grad = sum(ExtractGradient(c).ravel() for c in costs)
    assert len(prog.GetAllConstraints()) == 1
    c_ad = program.lumen.evaluator().Eval(x_ad)
    point = _Point(SqpSolver(statics, problem), x)
    assert point.f == pytest.approx(cost, rel=1e-12)
    assert np.allclose(point.grad, cost_grad, rtol=0, atol=1e-12 * np.max(np.abs(cost_grad)))
    assert np.allclose(point.c, ExtractValue(c_ad).ravel(), rtol=0, atol=1e-12)
    A = point.jacobian(np.arange(problem.num_segments), statics.l)
    assert np.allclose(A, ExtractGradient(c_ad), rtol=0, atol=1e-10 * np.max(np.abs(A)))


def assert_same_equilibria(reference, candidate):
    for a, b in zip(reference, candidate):
        assert a.success and b.success, (a.status, b.status)
        assert b.solver == "fast", b.status
        assert abs(a.energy_J - b.energy_J) <= 1e-8 * abs(a.energy_J)
        assert np.max(np.abs(a.p_W - b.p_W)) <= 1e-6  # 1e-3 mm
        assert a.max_violation_m <= 1e-9 and b.max_violation_m <= 1e-9
        assert set(a.contact_nodes.tolist()) == set(b.contact_nodes.tolist())


def sequence(statics, configurations, start):
    out, previous = [], start
    for M, theta in configurations:
        previous = statics.solve([M], [theta], warm_start=previous)
        out.append(previous)
    return out


def approach(statics, theta, M):
    result = None
    for m in range(1, M + 1):
        result = statics.solve([m], [theta], warm_start=result)
        assert result.success, result.status
    return result.gamma.copy()


def check_sequences(snopt, fast, theta, first_M, insertion_steps, rotation_steps):
    start = approach(fast, theta, first_M - 1)
    insertion = [(m, theta) for m in range(first_M, first_M + insertion_steps)]
    ref, got = sequence(snopt, insertion, start), sequence(fast, insertion, start)
    assert_same_equilibria(ref, got)
    M = insertion[-1][0]
    rotation = [(M, theta + math.radians(5.0) * k) for k in range(1, rotation_steps + 1)]
    ref_rot, got_rot = sequence(snopt, rotation, ref[-1]), sequence(fast, rotation, got[-1])
    assert_same_equilibria(ref_rot, got_rot)
    return ref + ref_rot


def test_fast_agrees_with_snopt_along_insertion_and_rotation_in_the_torus():
    snopt, theta = torus_tube_case("snopt")
    fast, _ = torus_tube_case("fast")
    results = check_sequences(snopt, fast, theta, 40, 5, 4)
    assert all(len(r.contact_nodes) >= 1 for r in results)  # the wire leans on the wall


def test_fast_agrees_with_snopt_along_insertion_and_rotation_in_the_default_arch(arch):
    results = check_sequences(arch_statics(arch, "snopt"), arch_statics(arch, "fast"), 0.0,
                              62, 4, 3)
    assert all(len(r.contact_nodes) >= 1 for r in results)
    # Independently of the smooth field: the exact mesh distance keeps the wire inside.
    worst = min(np.min(arch.exact_signed_distance(r.p_W[1:])) for r in results)
    assert worst - load_tool("radifocus_glidewire_035").radius_m >= -0.05e-3


def test_multipliers_are_the_wall_forces_of_the_equilibrium():
    """∇U = Σ_k f_k J_kᵀ ∇d(p_k) with the reported contact forces f_k (N)."""
    fast, theta = torus_tube_case("fast")
    start = approach(fast, theta, 44)
    result = fast.solve([45], [theta], warm_start=start)
    assert result.solver == "fast" and len(result.active_set) >= 1
    assert set(result.active_set.tolist()) <= set(result.contact_nodes.tolist())
    problem = fast.problem([45], [theta])
    chain = ChainState(result.gamma, fast.l, fast.p_WB, fast.R_WB)
    J = chain.flat_jacobian()
    grad_U = (problem.Q * (result.gamma - problem.gamma_rest).ravel()
              - np.einsum("ki,kij->j", problem.node_force_W, J))
    _, normals = fast.lumen.signed_distance(chain.p_W[1:])
    wall = np.einsum("k,ki,kij->j", result.multipliers, normals, J[1:])
    assert np.max(np.abs(grad_U - wall)) <= 1e-6 * np.max(np.abs(grad_U))
    assert np.all(result.multipliers >= 0)


def test_a_base_outside_the_lumen_is_refused():
    wire = load_tool("radifocus_glidewire_035")
    lumen = TubeLumen(0.005, origin=(0, 0, 0), axis=(0, 0, 1))
    statics = TelescopingStatics([wire], L_SEG, [0.02, 0, 0], np.column_stack(
        [[0, 1, 0], [0, 0, 1], [1, 0, 0]]), lumen, solver="fast")
    result = statics.solve([10], [0.0])
    assert not result.success and result.status.startswith("refused")
    assert result.p_W is None and result.gamma is None


def test_a_start_with_nodes_outside_the_wall_ends_inside_or_is_reported():
    """The introducer aims 30° into the wall of a 3 mm tube: the straight start leaves it."""
    wire = load_tool("radifocus_glidewire_035")
    lumen = TubeLumen(0.003)
    R_WB = base_rotation([math.sin(math.radians(30)), 0.0, math.cos(math.radians(30))],
                         [1.0, 0.0, 0.0])
    statics = TelescopingStatics([wire], L_SEG, [0.001, 0, 0], R_WB, lumen, solver="fast")
    problem = statics.problem([12], [0.0])
    start = statics.chain(problem.gamma_rest).p_W
    assert np.min(lumen.signed_distance(start)[0]) < -1e-3  # 1 mm outside at the start
    result = statics.solve([12], [0.0])
    assert result.status
    if result.success:
        clearance = lumen.signed_distance(result.p_W[1:])[0] - wire.radius_m
        assert np.min(clearance) >= -0.05e-3
        assert len(result.contact_nodes) >= 1
    else:
        assert result.p_W is None


def test_a_failed_fast_iteration_falls_back_to_snopt():
    fast, theta = torus_tube_case("fast")
    snopt, _ = torus_tube_case("snopt")
    problem = fast.problem([30], [theta])
    result = FastSqp(max_iterations=1).solve(fast, problem, None, time.perf_counter())
    assert result.solver == "fast->snopt" and result.status.startswith("fast failed")
    assert result.success
    reference = snopt.solve([30], [theta])
    assert abs(result.energy_J - reference.energy_J) <= 1e-8 * abs(reference.energy_J)
    # In contact, the fallback's wall forces are SNOPT's duals on the lumen constraint: the
    # fast path's own forces at the same equilibrium.
    contact = fast.solve([40], [theta])
    fallback = FastSqp(max_iterations=1).solve(fast, fast.problem([40], [theta]),
                                               0.99 * contact.gamma, time.perf_counter())
    assert fallback.solver == "fast->snopt" and len(contact.active_set) >= 1
    assert list(fallback.active_set) == list(contact.active_set)
    assert np.allclose(fallback.multipliers, contact.multipliers, rtol=0,
                       atol=1e-6 * np.max(contact.multipliers))


def test_an_infeasible_problem_is_reported_not_returned_as_a_shape():
    """A lumen narrower than the wire: no shape exists; both paths must say so."""
    wire = load_tool("radifocus_glidewire_035")
    statics = TelescopingStatics([wire], L_SEG, [0, 0, 0], np.eye(3),
                                 TubeLumen(0.3e-3), solver="fast")
    result = statics.solve([4], [0.0])
    assert not result.success
    assert result.solver == "fast->snopt" and "fast failed" in result.status
    assert result.p_W is None and result.max_violation_m > 0.1e-3


def test_compiled_smooth_lumen_gives_the_fields_own_numbers(arch):
    from drake_cath.statics.sqp import CompiledSmoothLumen
    compiled = CompiledSmoothLumen.wrap(arch.lumen)
    assert isinstance(compiled, CompiledSmoothLumen)
    points = arch.p_WB + np.array([0, 0, 0.03]) + rng.normal(size=(40, 3)) * 0.008
    points[:3] += 0.3  # outside the field's box: the conservative fallback answers
    d, g = arch.lumen.signed_distance(points)
    d_c, g_c = compiled.signed_distance(points)
    assert np.allclose(d_c, d, rtol=0, atol=1e-15) and np.allclose(g_c, g, rtol=0, atol=1e-12)
    H = arch.lumen.signed_distance_hessian(points)
    assert np.allclose(compiled.signed_distance_hessian(points), H, rtol=0,
                       atol=1e-9 * np.max(np.abs(H)))
    assert CompiledSmoothLumen.wrap(TorusLumen(0.04, 0.012)).__class__ is TorusLumen


def test_fast_path_passes_the_exact_validation_cases():
    """Free space, two telescoping tools, gravity and tip loads (validation.py)."""
    from drake_cath.statics import validation
    for case in validation.exact_cases("fast"):
        assert case["tip_error_over_L"] <= 1e-9, case
    for kind, load in (("udl", 10), ("end", 5)):
        fast = validation.cantilever_tip_deflection(kind, load, 10, "fast")
        snopt = validation.cantilever_tip_deflection(kind, load, 10, "snopt")
        assert fast == pytest.approx(snopt, rel=1e-7)


@pytest.mark.parametrize("case", ["torus", "arch"])
def test_a_cold_solve_through_the_wall_is_the_quasi_static_insertion(case, arch):
    """The rest shape at M = 60 crosses the wall in both lumens; the cold solve must be the
    equilibrium an insertion one segment per step from M = 1 reaches (not wherever an
    optimizer lands from the straight shape), feasible and resting on the wall."""
    if case == "torus":
        fast, theta = torus_tube_case("fast")
    else:
        fast, theta = arch_statics(arch, "fast"), 0.0
    M = 60
    rest = fast.chain(fast.problem([M], [theta]).gamma_rest).p_W
    assert np.min(fast.lumen.signed_distance(rest[1:])[0]) < -1e-3
    cold = fast.solve([M], [theta])
    assert cold.success and cold.solver == "fast" and "cold: inserted" in cold.status
    inserted = None
    for m in range(1, M + 1):
        inserted = fast.solve([m], [theta], warm_start=inserted)
    assert np.max(np.abs(cold.p_W - inserted.p_W)) <= 1e-9
    assert cold.max_violation_m <= 1e-9 and len(cold.contact_nodes) >= 1
    assert set(cold.contact_nodes.tolist()) == set(inserted.contact_nodes.tolist())
