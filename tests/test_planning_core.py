"""The planners on a synthetic curved vessel (a torus, whose signed distance is exact):
determinism, the goal and avoid checks, and the replay of a plan through the statics."""

import math

import numpy as np
import pytest

from drake_cath.core.lumen import TorusLumen
from drake_cath.core.tools import load_tool
from drake_cath.core.units import MM
from drake_cath.planning.geodesic import GeodesicField
from drake_cath.planning.guided import GuidedSearch
from drake_cath.planning.planner import AvoidSphere, SearchSpace, Task, replay_steps
from drake_cath.planning.rrt import PaperRRT
from drake_cath.planning.scenario import Scenario, derived_steps, tip_offset_m
from drake_cath.statics.telescoping import TelescopingStatics

BEND_RADIUS = 40 * MM
LUMEN_RADIUS = 4 * MM
L = 1.25 * MM


def _torus_case(target_angle_deg=35.0, travel_segments=26, avoid=(), target_offset=0.0):
    """A wire entering a torus tangentially at (R, 0, 0) along +y; the target
    `target_angle_deg` further round, `target_offset` outward of the centreline."""
    lumen = TorusLumen(BEND_RADIUS, LUMEN_RADIUS)
    wire = load_tool("radifocus_glidewire_035")
    p_WB = np.array([BEND_RADIUS, 0.0, 0.0])
    R_WB = np.column_stack([[-1.0, 0, 0], [0, 0, 1.0], [0, 1.0, 0]])  # z = +y, x toward centre
    statics = TelescopingStatics([wire], L, p_WB, R_WB, lumen)
    phi = math.radians(target_angle_deg)
    target = (BEND_RADIUS + target_offset) * np.array([math.cos(phi), math.sin(phi), 0.0])
    task = Task(target, 2 * MM, list(avoid),
                exact_signed_distance=lambda p: lumen.signed_distance(p)[0])
    space = SearchSpace([4], [0.0], [4], [4 + travel_segments], [0], 3, math.radians(30))
    return statics, task, space


def _plan_signature(result):
    return [(n.segments, n.rotations_rad, tuple(np.round(n.tip_W, 12))) for n in result.path()]


def test_paper_rrt_same_seed_same_plan_and_tree():
    runs = []
    for _ in range(2):
        statics, task, space = _torus_case(target_angle_deg=80.0)  # out of reach: full budget
        runs.append(PaperRRT(statics, task, space, max_explored=12, seed=7).plan())
    a, b = runs
    assert a.explored == b.explored == 12
    assert [(x.segments, x.rotations_rad) for x in a.attempts] == \
        [(x.segments, x.rotations_rad) for x in b.attempts]
    assert _plan_signature(a) == _plan_signature(b)
    statics, task, space = _torus_case(target_angle_deg=80.0)
    c = PaperRRT(statics, task, space, max_explored=12, seed=8).plan()
    assert [(x.segments, x.rotations_rad) for x in c.attempts] != \
        [(x.segments, x.rotations_rad) for x in a.attempts]


def test_paper_rrt_steer_moves_every_actuated_coordinate_by_one_step():
    statics, task, space = _torus_case(target_angle_deg=80.0)
    result = PaperRRT(statics, task, space, max_explored=10, seed=3).plan()
    for n in result.nodes[1:]:
        parent = result.nodes[n.parent]
        dm = abs(n.segments[0] - parent.segments[0])
        dt = abs(n.rotations_rad[0] - parent.rotations_rad[0])
        # sign(0) = 0: a draw with the same segment count leaves it unchanged.
        assert dm in (0, space.step_segments) or n.segments[0] in (space.segments_min[0],
                                                                   space.segments_max[0])
        assert dt == pytest.approx(space.step_rotation_rad) or \
            abs(abs(n.rotations_rad[0]) - math.pi) < 1e-9


def _torus_geodesic(task, statics):
    lumen = statics.lumen
    bounds = (np.array([-50, -50, -6]) * MM, np.array([50, 50, 6]) * MM)
    return GeodesicField.build(lambda p: lumen.signed_distance(p)[0], task.p_W_target,
                               statics.p_WB, 60 * MM, statics.tools[0].radius_m, bounds,
                               task.avoid, spacing_m=1 * MM)


def test_geodesic_distance_follows_the_torus():
    statics, task, space = _torus_case(target_angle_deg=180.0)
    field = _torus_geodesic(task, statics)
    # Half way round, the shortest path of the wire's centre hugs the inner wall: an arc of
    # radius R - (r - r_tool), far longer than the chord 2R through the torus' hole.
    inner = BEND_RADIUS - (LUMEN_RADIUS - statics.tools[0].radius_m)
    g = float(field(statics.p_WB[None])[0])
    assert math.pi * inner * 0.99 < g < math.pi * inner * 1.09
    assert g > 1.3 * np.linalg.norm(statics.p_WB - task.p_W_target)


def _guided_on_the_outer_wall(max_explored, solver=None):
    """A guided planner for a target 35° round the torus, 2.5 mm outward of its centreline:
    pushed round the bend, the wire rides the outer wall."""
    statics, task, space = _torus_case(target_angle_deg=35.0, target_offset=2.5 * MM)
    if solver is not None:
        statics = TelescopingStatics(statics.tools, L, statics.p_WB, statics.R_WB,
                                     statics.lumen, solver=solver)
    return GuidedSearch(statics, task, space, max_explored=max_explored,
                        geodesic=_torus_geodesic(task, statics))


def _replay_gap_m(statics, path) -> float:
    """The largest tip distance between the path's nodes and a replay of its steps."""
    replay = replay_steps(statics, [n.segments for n in path], [n.rotations_rad for n in path])
    assert all(r.success for r in replay)
    tips = np.array([r.p_tip_W for r in replay])
    return float(np.max(np.linalg.norm(tips - np.array([n.tip_W for n in path]), axis=1)))


def test_guided_reaches_target_and_replay_reproduces_tips():
    planner = _guided_on_the_outer_wall(max_explored=40)
    statics, task = planner.statics, planner.task
    result = planner.plan()
    assert result.reached, result.stop_reason
    path = result.path()
    assert np.linalg.norm(path[-1].tip_W - task.p_W_target) < task.tolerance_m
    assert path[0].segments == (4,) and path[0].parent == -1
    # Every step of the (shortcut) plan is one primitive-sized move.
    for a, b in zip(path, path[1:]):
        assert planner.within_one_step(a, b) and a.key != b.key
    # The shapes along the path are those of a sequential replay from V(0): the shortcut
    # solves every move from the shape its walk has reached, as the replay does.
    assert _replay_gap_m(statics, path) < 1e-9
    # A torus pushes the wire against its outer wall: the plan is contact-aware.
    assert max(len(n.result.contact_nodes) for n in path) > 0
    assert max(n.penetration_m for n in path) <= 0.05 * MM


def test_nodes_entering_an_avoid_region_are_rejected():
    # A sphere on the centreline 20° round the torus: every straight advance must cross it.
    phi = math.radians(20.0)
    sphere = AvoidSphere("blocked", BEND_RADIUS * np.array([math.cos(phi), math.sin(phi), 0]),
                         LUMEN_RADIUS + 0.5 * MM)
    statics, task, space = _torus_case(target_angle_deg=35.0, avoid=[sphere],
                                       target_offset=2.5 * MM)
    planner = GuidedSearch(statics, task, space, max_explored=8,
                           geodesic=_torus_geodesic(task, statics))
    result = planner.plan()
    assert not result.reached
    assert any(a.reason == "entered blocked" for a in result.attempts)
    for n in result.nodes:
        p = n.result.p_W[: max(n.segments) + 1]
        assert np.all(np.linalg.norm(p - sphere.center_W, axis=1) >= sphere.radius_m)


def test_derived_steps_from_tolerance_and_tip_shape():
    wire = load_tool("radifocus_glidewire_035")
    # 45° over the distal 10 mm: the tip's offset from the body's axis is L(1 - cos φ)/φ.
    phi = math.radians(45)
    exact = 10 * MM * (1 - math.cos(phi)) / phi
    assert tip_offset_m(wire, L) == pytest.approx(exact, rel=1e-9)
    scenario = Scenario(anatomy="x", tools=["radifocus_glidewire_035"],
                        initial_insertion_mm=[12.5])
    step_m, step_theta = derived_steps(scenario, [wire], 2 * MM)
    assert step_m == 3  # 3 x 1.25 mm <= 2ε = 4 mm < 4 x 1.25 mm
    assert step_theta == pytest.approx(2 * MM / exact)


def test_descent_places_the_tip_between_the_lattice_turns():
    """The target is the tip of V* = (16 segments, 47°), reached from V(0) quasi-statically,
    with ε = 0.1 mm. The lattice turns by Δθ = 30° and, near the goal, Δθ/3 = 10°: its
    nearest turns at 16 segments (40°, 50°) land farther than ε, so only the descent, whose
    turns halve down to Δθ/24 = 1.25°, can reach it, at a turn within 1.25° of 47°."""
    statics, task, space = _torus_case(target_angle_deg=35.0)
    v0 = statics.solve([4], [0.0])
    target = statics.move(v0, [16], [math.radians(47.0)])
    task.p_W_target, task.tolerance_m = target.p_tip_W.copy(), 0.1 * MM
    for lattice_turn in (40.0, 50.0):
        near = statics.move(v0, [16], [math.radians(lattice_turn)])
        assert np.linalg.norm(near.p_tip_W - task.p_W_target) > task.tolerance_m
    planner = GuidedSearch(statics, task, space, max_explored=200,
                           geodesic=_torus_geodesic(task, statics))
    result = planner.plan()
    assert result.reached, result.stop_reason
    goal = result.path()[-1]
    assert goal.distance_m < task.tolerance_m
    assert goal.segments == (16,)
    assert abs(math.degrees(goal.rotations_rad[0]) - 47.0) <= 1.25


def _moves(path):
    return list(zip((n.key for n in path), (n.key for n in path[1:])))


def test_a_discarded_move_is_never_taken_again_and_the_search_goes_on():
    planner = _guided_on_the_outer_wall(max_explored=150)
    first = planner.plan()
    assert first.reached, first.stop_reason
    path = first.path()
    banned = (path[-2].key, path[-1].key)  # the move onto the goal
    planner.discard_move(*banned)
    second = planner.resume()
    assert second.reached, second.stop_reason
    assert banned not in _moves(second.path())
    # Exactly the tree nodes whose tree path takes the banned move are discarded.
    for n in second.nodes:
        assert (n.index in second.discarded) == (banned in _moves(second.path(n)))
    assert second.goal.index not in second.discarded
    assert _replay_gap_m(planner.statics, second.path()) < 0.1 * MM


class _ShiftedReference:
    """A test fake of a reference solver: the real statics, except that one configuration's
    shape lands 1 mm off along x (as SNOPT does at a multi-stable step)."""

    def __init__(self, statics, key):
        self.statics, self.key, self.solver_name = statics, key, "shifted-fake"

    def move(self, previous, segments, rotations):
        result = self.statics.move(previous, segments, rotations)
        if (tuple(segments), tuple(rotations)) == self.key:
            result.p_W = result.p_W + np.array([1 * MM, 0, 0])
        return result


def test_verification_discards_the_move_the_reference_does_not_reproduce():
    from drake_cath.planning.run import verify_plan
    planner = _guided_on_the_outer_wall(max_explored=150)
    first = planner.plan()
    path = first.path()
    k = len(path) // 2
    reference = _ShiftedReference(planner.statics, path[k].key)
    result, record = verify_plan(planner, first, reference, max_rounds=4)
    assert record["discarded_moves"][0]["step"] == k
    assert record["agreed"] and result.reached and record["plans_replayed"] == 2
    assert path[k].key not in [n.key for n in result.path()]


def test_verification_with_snopt_accepts_the_fast_plan_it_reproduces():
    from drake_cath.planning.run import verify_plan
    planner = _guided_on_the_outer_wall(max_explored=40, solver="fast")
    first = planner.plan()
    assert first.reached, first.stop_reason
    reference = _guided_on_the_outer_wall(max_explored=1).statics  # SNOPT
    result, record = verify_plan(planner, first, reference, max_rounds=2)
    assert record["solver"] == "snopt"
    assert record["agreed"] and record["discarded_moves"] == []
    assert record["plans_replayed"] == 1 and result is first


def test_verification_of_a_search_that_did_not_reach_says_it_did_not_run():
    from drake_cath.planning.cli import _verification_note
    from drake_cath.planning.run import verify_plan
    planner = _guided_on_the_outer_wall(max_explored=1)
    first = planner.plan()
    assert not first.reached
    _, record = verify_plan(planner, first, planner.statics, max_rounds=2)
    assert record["plans_replayed"] == 0 and not record["agreed"]
    assert "not run" in _verification_note(record)


def test_a_leading_tool_off_the_route_counts_against_the_configuration():
    """h with a catheter (tool 1) leading the wire (tool 0) by 12 segments. A field that is
    the distance along x (a test stand-in for the geodesic) puts the catheter's tip on the
    route ahead of the wire (smaller g) or off it (larger g)."""
    from types import SimpleNamespace
    statics, task, space = _torus_case()
    along_x = lambda p: np.asarray(p)[:, 0]  # noqa: E731
    planner = GuidedSearch(statics, task, space, geodesic=along_x)

    def node(g_wire, g_catheter):
        p_W = np.zeros((31, 3))
        p_W[18, 0], p_W[30, 0] = g_wire, g_catheter
        return SimpleNamespace(segments=(18, 30), result=SimpleNamespace(p_W=p_W),
                               tip_W=p_W[18])

    lag_cost = 0.5 * 12 * L
    on_route = node(g_wire=0.030, g_catheter=0.020)
    assert planner.heuristic(on_route) == pytest.approx(min(0.030, 0.020 + lag_cost))
    off_route = node(g_wire=0.020, g_catheter=0.034)
    assert planner.heuristic(off_route) == pytest.approx(0.034 + lag_cost)
