"""What every planning mode shares: the configuration space V = {M_j, θ_j}, DIR_KIN, the
goal and avoid checks, the tree, the path and the Plan built from it.

DIR_KIN moves the tools quasi-statically from the PARENT node's shape (TelescopingStatics.move:
sub-steps of one segment / 10° each, warm-started in turn), so each tree edge is a
quasi-static move of the real wire from the parent's equilibrium, and the path from V(0) to
any node replays exactly as a sequence of warm-started solves (`replay_steps`). V(0) itself is
solved cold (the tools inserted straight, as an operator would).

A node is rejected (kept out of the tree, counted as explored) when the solve fails, when any
node of any tool lies inside an avoid region, or when the exact mesh distance shows the
shape penetrating the wall by more than MAX_PENETRATION_M (the solver sees a smooth field),
or, with the robot's force limits on, when the move needs more push or torque than the robot
gives or would buckle the tools (planning/force_limits.py).
"""

import dataclasses
import math
import time
from typing import Callable, Iterator, Optional, Sequence

import numpy as np

from drake_cath.anatomy.anatomy import AvoidSphere
from drake_cath.anatomy.exact_distance import ScreenedPenetration
from drake_cath.core.errors import PlanningError
from drake_cath.core.robot import INSERTION, ROTATION
from drake_cath.core.units import MM
from drake_cath.planning.goals import (
    BranchAvoid,
    BranchGoal,
    resolve_branch_avoid,
    resolve_branch_goal,
)
from drake_cath.planning.scenario import derived_steps
from drake_cath.statics.telescoping import StaticsResult, TelescopingStatics

MAX_PENETRATION_M = 0.05 * MM
BANNED_REASON = "multi-stable move: the reference solver lands elsewhere (discarded)"
# Two shapes of one configuration this close at every node are the same state (shortcut).
SAME_SHAPE_M = 1e-6


@dataclasses.dataclass
class Task:
    """Where the tip must go and where no part of a tool may go: the paper's point goal
    (within tolerance of p_W_target) and avoid spheres, or a branch goal and branch avoid
    regions (drake_cath.planning.goals), or both kinds of avoid region."""
    p_W_target: np.ndarray
    tolerance_m: float
    avoid: list[AvoidSphere]
    # Exact signed distance to the wall (m, positive inside) for the physical check; None
    # skips it (analytic lumens, whose solver field is exact).
    exact_signed_distance: Optional[Callable] = None
    # The branch form. With a branch goal p_W_target is the goal interval's entry on the
    # branch's centreline and tolerance_m still sets the step sizes (derived_steps).
    branch_goal: Optional[BranchGoal] = None
    avoid_branches: list[BranchAvoid] = dataclasses.field(default_factory=list)
    # p_W (n, 3) -> (branch index, depth m): the anatomy's labels (Anatomy.branch_of_W).
    branch_of: Optional[Callable] = None
    branch_names: list[str] = dataclasses.field(default_factory=list)
    # The point form's target (the scenario's target_mm or the anatomy's target), kept beside
    # a branch goal for the paper's criterion (the study reports both).
    p_W_point_target: Optional[np.ndarray] = None

    @classmethod
    def from_anatomy(cls, anatomy, scenario=None) -> "Task":
        target_W = np.asarray(anatomy.p_W_target, float)
        tolerance = anatomy.target_tolerance_m
        if scenario is not None and scenario.target_mm is not None:
            target_W = anatomy.X_WAp @ (np.asarray(scenario.target_mm, float) * MM)
        if scenario is not None and scenario.target_tolerance_mm is not None:
            tolerance = scenario.target_tolerance_mm * MM
        goal_spec = scenario.goal if scenario is not None else None
        avoid_specs = scenario.avoid if scenario is not None else None
        goal = resolve_branch_goal(anatomy, goal_spec) if goal_spec is not None else None
        point_target_W = target_W
        if goal is not None:
            target_W = goal.samples_W[0]
        avoid, avoid_branches = [], []
        if avoid_specs is None:
            avoid = [AvoidSphere(a.name, np.asarray(a.center_W, float), a.radius_m)
                     for a in anatomy.avoid]
        else:
            avoid_branches = resolve_branch_avoid(anatomy, avoid_specs,
                                                  goal.branch if goal is not None else None)
        labelled = goal is not None or avoid_branches
        return cls(target_W, tolerance, avoid, anatomy.exact_signed_distance, goal,
                   avoid_branches, anatomy.branch_of_W if labelled else None,
                   anatomy.branches.names if labelled else [], point_target_W)

    @property
    def point_target_W(self) -> np.ndarray:
        return self.p_W_target if self.p_W_point_target is None else self.p_W_point_target

    @property
    def goal_form(self) -> str:
        return "point" if self.branch_goal is None else "branch"

    def tip_distance_m(self, p_tip_W: np.ndarray) -> float:
        """How far the tip is from the goal: from the target point (point form); 0 in the
        goal region, else from the goal interval's centreline (branch form)."""
        if self.branch_goal is None:
            return float(np.linalg.norm(p_tip_W - self.p_W_target))
        if self.in_goal_branch(p_tip_W):
            return 0.0
        return self.branch_goal.distance_m(p_tip_W)

    def in_goal_branch(self, p_tip_W: np.ndarray) -> bool:
        return bool(self.in_goal_region(np.asarray(p_tip_W)[None])[0])

    def in_goal_region(self, p_W: np.ndarray) -> np.ndarray:
        """(n,) True where a point is in the goal branch at the goal depth (branch form)."""
        ids, depth = self.branch_of(p_W)
        lo, hi = self.branch_goal.depth_m
        return (ids == self.branch_goal.index) & (depth >= lo) & (depth <= hi)

    def in_avoid_branches(self, p_W: np.ndarray) -> np.ndarray:
        """(n,) True where a point is deeper than beyond_m into an avoid branch."""
        ids, depth = self.branch_of(p_W)
        inside = np.zeros(len(p_W), bool)
        for region in self.avoid_branches:
            inside |= (ids == region.index) & (depth > region.beyond_m)
        return inside

    def off_route(self, p_W: np.ndarray) -> np.ndarray:
        """(n,) True where a point is in an avoid branch past beyond_m, or in a branch of the
        goal's way past where the route turns off it (BranchGoal.way_exits): the guided
        heuristic's dead ends."""
        ids, depth = self.branch_of(p_W)
        off = np.zeros(len(p_W), bool)
        for region in self.avoid_branches:
            off |= (ids == region.index) & (depth > region.beyond_m)
        if self.branch_goal is not None:
            off |= self.branch_goal.past_way_exits(ids, depth)
        return off

    def past_way_exits(self, p_W: np.ndarray) -> np.ndarray:
        """(n,) True where a point is in a branch of the goal's way past where the route turns
        off it (BranchGoal.way_exits); all False without such exits (no labelling then)."""
        if self.branch_goal is None or not self.branch_goal.way_exits:
            return np.zeros(len(p_W), bool)
        return self.branch_goal.past_way_exits(*self.branch_of(p_W))

    def tip_branch(self, p_tip_W: np.ndarray) -> tuple[str, float]:
        """(branch name, depth m) of the tip (branch form only)."""
        ids, depth = self.branch_of(np.asarray(p_tip_W)[None])
        return self.branch_names[int(ids[0])], float(depth[0])

    def reached(self, p_tip_W: np.ndarray, distance_m: Optional[float] = None) -> bool:
        """The goal test: within tolerance of the target (point form), in the goal branch at
        the goal depth (branch form). `distance_m`: the tip's tip_distance_m, if known."""
        if self.branch_goal is None:
            d = self.tip_distance_m(p_tip_W) if distance_m is None else distance_m
            return d < self.tolerance_m
        return self.in_goal_branch(p_tip_W)

    def check_target(self, tip_radius_m: float):
        """Refuses a target the tip cannot occupy, before any planning."""
        if self.exact_signed_distance is None:
            return
        d = float(self.exact_signed_distance(self.p_W_target[None])[0])
        if d <= 0:
            p = self.p_W_target / MM
            raise PlanningError(
                f"the target ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) mm is outside the lumen "
                f"(signed distance {d / MM:.2f} mm, positive inside); refused before planning. "
                f"Move the target inside the vessel (anatomy YAML 'target.point' or the "
                f"scenario's 'target_mm').")
        if d < tip_radius_m and d + self.tolerance_m < tip_radius_m:
            raise PlanningError(f"the target is {d / MM:.2f} mm from the wall, closer than the "
                                f"tip's radius {tip_radius_m / MM:.2f} mm plus the tolerance; "
                                f"move it toward the vessel's centre.")

    def entered_avoid(self, p_W: np.ndarray) -> Optional[str]:
        for region in self.avoid:
            if np.any(np.linalg.norm(p_W - region.center_W, axis=1) < region.radius_m):
                return region.name
        if self.avoid_branches:
            ids, depth = self.branch_of(p_W)
            for region in self.avoid_branches:
                if np.any((ids == region.index) & (depth > region.beyond_m)):
                    return region.branch
        return None

    def goal_record(self) -> dict:
        """The plan file's `goal` (mm): the form, the target point and ε, the regions."""
        record = {"form": self.goal_form} if self.branch_goal is not None else {}
        record.update({"target_mm": [round(float(x) / MM, 6) for x in self.p_W_target],
                       "tolerance_mm": self.tolerance_m / MM,
                       "avoid": [{"name": a.name,
                                  "center_mm": [round(float(x) / MM, 6) for x in a.center_W],
                                  "radius_mm": a.radius_m / MM} for a in self.avoid]})
        if self.branch_goal is not None:
            record["branch"] = self.branch_goal.record()
        if self.avoid_branches:
            record["avoid_branches"] = [a.record() for a in self.avoid_branches]
        return record


@dataclasses.dataclass
class SearchSpace:
    """Bounds and steps of V = {M_j, θ_j} (innermost tool first)."""
    initial_segments: list[int]
    initial_rotations_rad: list[float]
    segments_min: list[int]
    segments_max: list[int]
    actuated: list[int]
    step_segments: int
    step_rotation_rad: float
    rotation_bounds_rad: tuple = (-math.pi, math.pi)
    # The actuated tools whose insertion / rotation moves (None: all of them); the others
    # stay at V(0) (a robot that drives only some degrees of freedom).
    inserted: Optional[list[int]] = None
    rotated: Optional[list[int]] = None

    def __post_init__(self):
        self.inserted = list(self.actuated) if self.inserted is None else self.inserted
        self.rotated = list(self.actuated) if self.rotated is None else self.rotated

    @classmethod
    def from_scenario(cls, scenario, tools, tolerance_m: float) -> "SearchSpace":
        m0 = scenario.initial_segments()
        step_m, step_theta = derived_steps(scenario, tools, tolerance_m)
        return cls(m0, scenario.initial_rotations_rad(), list(m0), scenario.max_segments(tools),
                   scenario.actuated_indices(tools), step_m, step_theta,
                   inserted=scenario.driven_indices(tools, INSERTION),
                   rotated=scenario.driven_indices(tools, ROTATION))

    def inserts(self, j: int) -> bool:
        return j in self.inserted

    def rotates(self, j: int) -> bool:
        return j in self.rotated

    def clamp(self, segments, rotations, rotation_limit_rad: Optional[float] = None):
        """Within the travel and the rotation range; a degree of freedom that does not move
        (see `inserted`, `rotated`) kept at V(0)."""
        segments = [int(min(max(m, lo), hi)) if j in self.inserted else self.initial_segments[j]
                    for j, (m, lo, hi) in
                    enumerate(zip(segments, self.segments_min, self.segments_max))]
        lo, hi = self.rotation_bounds_rad if rotation_limit_rad is None else \
            (-rotation_limit_rad, rotation_limit_rad)
        rotations = [round(float(min(max(t, lo), hi)), 12) if j in self.rotated
                     else self.initial_rotations_rad[j] for j, t in enumerate(rotations)]
        return tuple(segments), tuple(rotations)


@dataclasses.dataclass
class Node:
    index: int
    parent: int  # -1 for V(0)
    segments: tuple
    rotations_rad: tuple
    result: StaticsResult
    distance_m: float  # tip to target
    penetration_m: float  # worst exact-mesh penetration of this shape
    depth: int

    @property
    def tip_W(self) -> np.ndarray:
        return self.result.p_tip_W

    @property
    def key(self):
        return self.segments, self.rotations_rad


@dataclasses.dataclass
class Attempt:
    """One explored configuration (one DIR_KIN call)."""
    parent: int
    segments: tuple
    rotations_rad: tuple
    accepted: bool
    reason: str  # "" when accepted
    tip_W: Optional[np.ndarray]
    node: int = -1


@dataclasses.dataclass
class PlanningResult:
    nodes: list[Node]
    attempts: list[Attempt]
    goal: Optional[Node]
    planning_s: float
    stop_reason: str
    # The plan after shortcutting the tree path (guided mode), and the solves that cost.
    shortened: Optional[list[Node]] = None
    shortcut_solves: int = 0
    # Tree nodes reached through a move a reference solver does not reproduce (discard_move).
    discarded: frozenset = frozenset()

    @property
    def explored(self) -> int:
        return len(self.attempts)

    @property
    def reached(self) -> bool:
        return self.goal is not None

    @property
    def best(self) -> Node:
        return min((n for n in self.nodes if n.index not in self.discarded),
                   key=lambda n: n.distance_m)

    def path(self, node: Optional[Node] = None) -> list[Node]:
        """The plan: V(0) ... the goal (shortcut if it was), else the node nearest the target;
        with `node`, the tree path to it."""
        if node is None and self.shortened is not None:
            return self.shortened
        node = node or self.goal or self.best
        path = [node]
        while path[-1].parent >= 0:
            path.append(self.nodes[path[-1].parent])
        return path[::-1]

    def explored_tips_W(self) -> np.ndarray:
        return np.array([n.tip_W for n in self.nodes])


class Planner:
    """The shared machinery; a mode implements `search()`."""

    mode = "base"

    def __init__(self, statics: TelescopingStatics, task: Task, space: SearchSpace, *,
                 max_explored: int = 100, time_budget_s: float = 900.0, seed: int = 0,
                 progress: Optional[Callable[[int, int, float], None]] = None):
        self.statics = statics
        self.task = task
        self.space = space
        self.max_explored = int(max_explored)
        self.time_budget_s = float(time_budget_s)
        self.seed = int(seed)
        self.rng = np.random.default_rng(self.seed)
        self.progress = progress
        self.nodes: list[Node] = []
        self.attempts: list[Attempt] = []
        self.index_of: dict = {}  # configuration -> node index
        self.tried: set = set()  # (parent index, configuration) already solved
        self.goal: Optional[Node] = None
        # Moves (from configuration, to configuration) a reference solver lands elsewhere on,
        # and the tree nodes reached through one (see discard_move).
        self.banned: set = set()
        self.discarded: set = set()
        self._start = 0.0
        # The run's stop (planning.budget.RunControl.stop_reason): why to stop now, or None.
        self.run_stop: Optional[Callable[[], Optional[str]]] = None
        self._penetration: Optional[ScreenedPenetration] = None  # the exact check's cache
        # The robot's force limits (planning.force_limits.ForceLimits), None: not checked.
        self.force_limits = None

    # ---- budget ------------------------------------------------------------------------

    def elapsed_s(self) -> float:
        return time.perf_counter() - self._start

    def budget_left(self) -> bool:
        return self.goal is None and self.within_budget()

    def within_budget(self) -> bool:
        return len(self.attempts) < self.max_explored and self.time_left()

    def time_left(self) -> bool:
        """Within the planning time budget, and the run (run_stop) goes on."""
        return self.elapsed_s() < self.time_budget_s and \
            (self.run_stop is None or self.run_stop() is None)

    def stop_reason(self) -> str:
        if self.goal is not None:
            return "goal reached"
        run_stop = self.run_stop() if self.run_stop is not None else None
        if run_stop is not None:
            return run_stop
        if len(self.attempts) >= self.max_explored:
            return f"explored-configuration budget ({self.max_explored}) used up"
        if self.elapsed_s() >= self.time_budget_s:
            return f"time budget ({self.time_budget_s:.0f} s) used up"
        return "search space exhausted"

    # ---- DIR_KIN -----------------------------------------------------------------------

    def penetration_m(self, result: StaticsResult) -> float:
        if self.task.exact_signed_distance is None:
            return max(0.0, result.max_violation_m)
        problem = self.statics.problem(result.segments, result.rotations_rad)
        if self._penetration is None or \
                self._penetration.signed_distance is not self.task.exact_signed_distance:
            self._penetration = ScreenedPenetration(self.task.exact_signed_distance)
        return self._penetration(result.p_W[1:], problem.node_radius[1:])

    def check(self, result: StaticsResult, segments,
              parent: Optional[StaticsResult] = None) -> tuple[str, float]:
        """(why the shape, or the move to it from `parent`, is rejected, or ""; its exact-mesh
        penetration)."""
        if not result.success:
            return f"statics failed: {result.status}", 0.0
        region = self.task.entered_avoid(result.p_W[: max(segments) + 1])
        if region is not None:
            return f"entered {region}", 0.0
        penetration = self.penetration_m(result)
        if penetration > MAX_PENETRATION_M:
            return f"exact-mesh penetration {penetration / MM:.3f} mm", penetration
        if self.force_limits is not None:
            reason = self.force_limits.reason(parent, result)
            if reason:
                return reason, penetration
        return "", penetration

    def dir_kin(self, parent: Optional[Node], segments, rotations) -> Optional[Node]:
        """Solves V from the parent's shape; returns the new node, or None if rejected."""
        segments, rotations = tuple(int(m) for m in segments), tuple(rotations)
        if parent is not None and (parent.key, (segments, rotations)) in self.banned:
            self.tried.add((parent.index, (segments, rotations)))
            self.attempts.append(Attempt(parent.index, segments, rotations, False,
                                         BANNED_REASON, None))
            return None
        warm = parent.result if parent is not None else None
        result = self.statics.move(warm, list(segments), list(rotations))
        parent_index = parent.index if parent is not None else -1
        self.tried.add((parent_index, (segments, rotations)))
        reason, penetration = self.check(result, segments, warm)
        tip = result.p_tip_W if result.success else None
        attempt = Attempt(parent_index, segments, rotations, not reason, reason,
                          None if tip is None else tip.copy())
        self.attempts.append(attempt)
        node = None
        if not reason:
            distance = self.task.tip_distance_m(result.p_tip_W)
            depth = parent.depth + 1 if parent is not None else 0
            node = Node(len(self.nodes), parent_index, segments, rotations, result, distance,
                        penetration, depth)
            self.nodes.append(node)
            self.index_of[node.key] = node.index
            attempt.node = node.index
            if self.goal is None and self.node_reached(node):
                self.goal = node
        if self.progress is not None:
            best = min((n.distance_m for n in self.nodes if self.live(n)), default=math.inf)
            self.progress(len(self.attempts), self.max_explored, best)
        return node

    def node_reached(self, node: Node) -> bool:
        return self.task.reached(node.tip_W, node.distance_m)

    def root(self) -> Node:
        node = self.dir_kin(None, self.space.initial_segments, self.space.initial_rotations_rad)
        if node is None:
            raise PlanningError(f"the start configuration V(0) is infeasible "
                                f"({self.attempts[-1].reason}); check the start pose and the "
                                f"initial insertion in the anatomy and scenario YAML.")
        return node

    # ---- the run -----------------------------------------------------------------------

    def search(self):
        raise NotImplementedError

    # ---- shortcutting ------------------------------------------------------------------

    shorten = False  # a mode sets it to shortcut its tree path once the goal is reached

    def within_one_step(self, a: Node, b: Node) -> bool:
        space = self.space
        return all(abs(x - y) <= space.step_segments for x, y in zip(a.segments, b.segments)) \
            and all(abs(x - y) <= space.step_rotation_rad + 1e-9
                    for x, y in zip(a.rotations_rad, b.rotations_rad))

    def moved_node(self, previous: Node, segments, rotations) -> Optional[Node]:
        """The configuration moved to from `previous`'s shape, as a new node (not in the
        tree), or None if it is rejected."""
        if (previous.key, (tuple(segments), tuple(rotations))) in self.banned:
            return None
        result = self.statics.move(previous.result, list(segments), list(rotations))
        reason, penetration = self.check(result, segments, previous.result)
        if reason:
            return None
        distance = self.task.tip_distance_m(result.p_tip_W)
        return Node(-1, -1, tuple(segments), tuple(rotations), result, distance, penetration,
                    previous.depth + 1)

    def replay_from(self, start: Node, keys) -> tuple[Optional[list[Node]], int]:
        """The configurations `keys` moved to in turn from `start`'s shape, as new nodes (not
        in the tree), or None if any is rejected; and the number of moves solved."""
        out, previous = [], start
        for k, (segments, rotations) in enumerate(keys):
            previous = self.moved_node(previous, segments, rotations)
            if previous is None:
                return None, k + 1
            out.append(previous)
        return out, len(keys)

    def shortcut(self, path: list[Node]) -> tuple[list[Node], int]:
        """Walks the tree path as the real tools would move, greedily replacing a stretch of
        it by one primitive-sized move (each tool's insertion and rotation change by at most
        ΔM and Δθ) that lands on the same shape as the stretch's end (within SAME_SHAPE_M at
        every node): from the same state the rest of the plan moves the same way. Every
        move is solved from the shape the walk has reached, so after the first cut the rest
        of the plan is re-solved as it goes (before it, it is the tree path, each node solved
        from its parent). The shortened plan is kept only if every move of it avoids every
        region and it ends within ε; else the tree path stands."""
        plan, solves, i, cut = [path[0]], 0, 0, False
        while i < len(path) - 1:
            if self.time_left() and solves < len(self.attempts):
                jump, cost = self._farthest_cut(path, i, plan[-1])
                solves += cost
                if jump is not None:
                    i, cut = jump[0], True
                    plan.append(jump[1])
                    continue
            if not cut:
                plan.append(path[i + 1])
            else:
                step, cost = self.replay_from(plan[-1], [path[i + 1].key])
                solves += cost
                if step is None:
                    return path, solves
                plan.append(step[0])
            i += 1
        if not cut or not self.node_reached(plan[-1]):
            return path, solves
        return plan, solves

    def _farthest_cut(self, path: list[Node], i: int, at: Node):
        """((j, the node moved to), solves) for the farthest path[j], j ≥ i + 2, one move
        from path[i] that lands on path[j]'s shape when moved to from `at`'s; (None, solves)
        if there is none."""
        solves = 0
        for j in range(len(path) - 1, i + 1, -1):
            if not self.within_one_step(path[i], path[j]):
                continue
            edge, cost = self.replay_from(at, [path[j].key])
            solves += cost
            if edge is not None and np.max(np.abs(edge[0].result.p_W -
                                                  path[j].result.p_W)) <= SAME_SHAPE_M:
                return (j, edge[0]), solves
        return None, solves

    def plan(self) -> PlanningResult:
        self._start = time.perf_counter()
        return self.resume()

    def resume(self) -> PlanningResult:
        """Searches on from the tree as it stands (after discard_move) within the budgets."""
        self.search()
        stop = self.stop_reason()
        shortened, solves = None, 0
        if self.goal is not None and self.shorten:
            tree_path = PlanningResult(self.nodes, self.attempts, self.goal, 0.0, stop).path()
            shortened, solves = self.shortcut(tree_path)
        return PlanningResult(self.nodes, self.attempts, self.goal, self.elapsed_s(), stop,
                              shortened, solves, frozenset(self.discarded))

    def pause(self, seconds: float):
        """Leaves `seconds` (spent outside the search, e.g. verifying a plan) out of the
        planning time and its budget."""
        self._start += seconds

    # ---- agreement with a reference solver ---------------------------------------------

    def discard_move(self, from_key, to_key):
        """Bans the move from configuration `from_key` to `to_key`: a reference solver, from
        the same shape, lands on another equilibrium (the step is multi-stable, so a real
        wire could snap either way), or fails. Every tree node reached through the move is
        dropped; its configuration may be reached again by another route. A goal among them
        is no longer the goal."""
        self.banned.add((from_key, to_key))
        for node in self.nodes:  # parents precede their children
            if node.parent < 0 or node.index in self.discarded:
                continue
            parent = self.nodes[node.parent]
            if parent.index in self.discarded or (parent.key, node.key) in self.banned:
                self.discarded.add(node.index)
                if self.index_of.get(node.key) == node.index:
                    del self.index_of[node.key]
        if self.goal is not None and self.goal.index in self.discarded:
            self.goal = None
        self.on_discard()

    def on_discard(self):
        """A mode's hook to forget search state built on discarded nodes."""

    def live(self, node: Node) -> bool:
        return node.index not in self.discarded


def replay_steps(statics: TelescopingStatics, segments: Sequence[Sequence[int]],
                 rotations_rad: Sequence[Sequence[float]]) -> list[StaticsResult]:
    """Solves a sequence of configurations as the real wire sees them: V(0) cold, then each
    step moved to quasi-statically from the previous step's shape (statics.move, the same
    rule as DIR_KIN); up to and including the first step that fails."""
    return list(iter_replay(statics, segments, rotations_rad))


def iter_replay(statics: TelescopingStatics, segments: Sequence[Sequence[int]],
                rotations_rad: Sequence[Sequence[float]]) -> Iterator[StaticsResult]:
    """replay_steps one step at a time, for a caller that may stop early."""
    previous = None
    for m, theta in zip(segments, rotations_rad):
        result = statics.move(previous, list(m), list(theta))
        yield result
        if not result.success:
            return
        previous = result
