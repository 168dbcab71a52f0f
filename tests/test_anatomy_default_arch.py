"""The smooth signed distance on the project's default anatomy (the generated type I arch):
within 0.05 mm of the exact mesh distance at random points within 3 mm of the wall, in
the whole region the tools can reach, with a gradient that matches its finite differences.

The field comes from the disk cache when `drake-cath bench sdf` or an earlier run built it;
otherwise it is built here (~30 s on 2 cores)."""

from pathlib import Path

import numpy as np
import pytest
import trimesh

from drake_cath.anatomy.anatomy import load_anatomy
from drake_cath.core.units import MM

YAML = Path(__file__).resolve().parents[1] / "models" / "anatomy" / "arch_type1.yaml"


@pytest.fixture(scope="module")
def arch():
    return load_anatomy(YAML)


def test_default_arch_is_clean(arch):
    assert arch.report.winding == "outward" and arch.report.watertight
    assert arch.report.warnings == []
    assert all(d > 2 * MM for d in arch.landmark_distances_m().values())


def test_smooth_distance_matches_the_exact_one(arch):
    rng = np.random.default_rng(7)
    mesh = arch.mesh_W
    p, face = trimesh.sample.sample_surface(mesh, 40000, seed=7)
    p = p + mesh.face_normals[face] * rng.uniform(-3 * MM, 3 * MM, len(p))[:, None]
    p = p[arch.lumen.covers(p)]
    exact = arch.exact_signed_distance(p)
    p, exact = p[np.abs(exact) <= 3 * MM], exact[np.abs(exact) <= 3 * MM]
    # The region in reach holds the arch, its three branches and both aortic limbs.
    assert len(p) > 20000
    assert np.ptp(p[:, 2]) > 0.1
    d, grad = arch.lumen.signed_distance(p)
    assert np.max(np.abs(d - exact)) <= 0.05 * MM
    step = 1e-7
    q = p[:3000]
    fd = np.stack([(arch.lumen.signed_distance(q + step * e)[0]
                    - arch.lumen.signed_distance(q - step * e)[0]) / (2 * step)
                   for e in np.eye(3)], axis=1)
    assert np.max(np.abs(fd - grad[:3000])) <= 1e-6
    # Near the wall the gradient is a unit normal, up to the spline's rounding of the creases:
    # across one between facets at angle θ the mean of the two normals has length cos(θ/2).
    norm = np.linalg.norm(grad, axis=1)
    assert np.quantile(np.abs(norm - 1.0), 0.999) <= 0.05
    sharpest = np.max(arch.mesh_W.face_adjacency_angles)
    assert np.all(norm >= np.cos(sharpest / 2) - 0.02) and np.all(norm <= 1.05)


def test_centreline_landmarks_are_rounded_from_below(arch):
    """The start and the target sit on centrelines, where the exact distance peaks in a cone
    (|Δn| = 2 across it): the spline rounds the peak off by up to ~0.23 |Δn| h, from below."""
    p = np.array([arch.p_WB, arch.p_W_target])
    d, _ = arch.lumen.signed_distance(p)
    exact = arch.exact_signed_distance(p)
    assert np.all(d <= exact + 0.01 * MM)
    assert np.all(exact - d <= 0.23 * 2 * arch.field.h)


def test_guidewire_inserted_60_mm_rests_on_the_arch_wall(arch):
    """The paper's guidewire pushed quasi-statically (one segment per step) 60 mm up the
    default arch from its start pose meets the outer wall of the arch: an equilibrium in
    contact whose exact-mesh penetration is <= 0.05 mm. SNOPT, the reference solver, takes
    the last step to the same shape."""
    from drake_cath.core.tools import load_tool
    from drake_cath.statics.telescoping import TelescopingStatics
    wire = load_tool("radifocus_glidewire_035")
    l = 1.25 * MM
    fast, snopt = (TelescopingStatics([wire], l, arch.p_WB, arch.R_WB, arch.lumen, solver=s)
                   for s in ("fast", "snopt"))
    result, previous = None, None
    for segments in range(8, round(60 * MM / l) + 1):
        previous, result = result, fast.solve([segments], [0.0], warm_start=result)
        assert result.success, result.status
    assert len(result.contact_nodes) > 0
    clearance = arch.exact_signed_distance(result.p_W[1:]) - wire.radius_m
    assert np.min(clearance) >= -0.05 * MM
    assert np.min(clearance) <= 0.05 * MM  # touching, by the exact distance
    reference = snopt.solve([result.segments[0]], [0.0], warm_start=previous)
    assert reference.success, reference.status
    assert np.max(np.abs(reference.p_W - result.p_W)) <= 1e-3 * MM


def test_fast_and_snopt_moves_agree_where_the_wire_leaves_the_catheter(arch):
    """The default scenario's opening moves: wire and angled catheter pushed together
    3 segments at a time from V(0) = 10 segments each to 43, then the wire alone 3 more, where
    it leaves the catheter next to the LSA's mouth. Two equilibria are close there (a secant
    predictor once led the fast path to one 11 mm from SNOPT's); from the same warm starts
    both solvers must find the same shapes at every move."""
    from drake_cath.planning.scenario import (
        build_statics,
        load_scenario,
        with_overrides,
    )
    scenario = load_scenario(YAML.parents[1] / "scenarios" / "lcca_default.yaml")
    tools = scenario.tool_specs()
    m0 = scenario.initial_segments()[0]
    moves = [[m, m] for m in range(m0, 44, 3)] + [[46, 43]]
    tips = {}
    for solver in ("fast", "snopt"):
        statics = build_statics(with_overrides(scenario, solver=solver), arch, tools)
        previous, tips[solver] = None, []
        for segments in moves:
            previous = statics.move(previous, segments, [0.0, 0.0])
            assert previous.success, (solver, segments, previous.status)
            tips[solver].append(previous.p_tip_W)
    assert np.max(np.linalg.norm(np.subtract(tips["fast"], tips["snopt"]), axis=1)) <= 1e-3 * MM
