"""Guided mode: a deterministic best-first search over motion primitives, ordered by the
distance still to go along the lumen (drake_cath.planning.geodesic).

Why this and not a better random tree. Every explored configuration is a statics solve, the
expensive part, so the search must spend solves where they help. The paper's RRT samples V
uniformly: most samples pull the tree toward insertions and rotations that lead nowhere, and
nothing tells it that the LSA is a dead end. The authors' 2026 follow-up (arXiv 2601.07945)
replaced it with deterministic motion primitives and reported 100 % convergence; we do the
same, guided by the in-lumen geodesic distance g, which the anatomy alone defines:

- Priority h = g(leading tip) + ½·lag: the leading tip (of whichever tool is inserted
  furthest) opens the route, and the innermost tool, `lag` behind it along the tools, must
  still follow. The ½ makes advancing the set together best, a leading catheter alone next
  and the wire alone last while it is inside the catheter. On the route h is never more
  than g(tip) of the innermost tool itself (near the goal a catheter may lead past the
  target). A leading tool whose own tip is farther from the target along the lumen than the
  innermost tip has left the route (into the LSA, say): then h = g(leading tip) + ½·lag, so
  its lead counts against it. Without that, every move of a stray catheter ties with the
  wire's g and the search sweeps them all: on the default arch ~110 configurations at the
  LSA. With one tool h = g(tip).
- The field's dead ends are the avoid branches and, for a branch goal, each branch of the way
  past the ostium where the route turns off it (BranchGoal.way_exits); a tip there is off the
  route (g = ∞) even where the field's lookup sees a free voxel across the wall. A point's
  shortest path cuts over a fork's crotch, which tools whose bodies follow their tips do not:
  in the bovine arch, where the LCCA leaves the BCA trunk 7 mm up at 50° to it, g fell along
  the trunk to a minimum 15.5 mm up, by the crotch, and every tree of the shelf spent its 1500
  solves there (docs/results.md). A target that leaves the root vessel has no such exit.
- Primitives, tried lazily one solve at a time in the order a clinician would: advance the
  actuated tools together (a leading catheter keeps its lead), advance each alone
  (innermost first), rotate the leading pre-bent tool by ±Δθ (first the way that swings
  its curve toward -∇g across the tip, where the route goes), retract each. Rotating a tool
  without a pre-bend, or one whose curve is inside another tool, hardly moves anything, so
  it is not tried.
- A rotation child inherits its parent's priority when it is worse: a tip turning toward a
  branch ostium first moves away from the target, and without this the search would give
  up on the turn after one step. So rotations sweep quasi-statically, Δθ per step, trying
  to advance at each angle, until the sweep finds a better route or reaches ±180°.
- Steps come from the task and the tools (drake_cath.planning.scenario.derived_steps): ΔM·l ≤ 2ε,
  so an advancing tip cannot step over the goal ball, and Δθ sweeps the pre-bent tip by ~ε.
  A tip passing beside the ball (against the vessel wall) meets a shorter chord of it, so
  within 2ε + ΔM·l of the target single-segment moves of the innermost tool come first, and
  every pre-bent tool may turn.
- Descent near the goal: each time a node within 2ε + ΔM·l of the target is closer than any
  earlier descent got, a pattern search starts from it (`descend`): single-segment moves and
  halving turns, to the first closer child each time. Inside a branch the size of the goal
  ball the pre-bent tip rides a wall, and only a few settings bring it within ε of the
  axis: on the default arch the lattice alone needed 540 explored configurations to find
  one, with the descent 184.
- Each child is solved from its parent's shape (DIR_KIN), so every edge is a quasi-static
  move; a configuration already in the tree is not solved again.

The search is deterministic (the seed is recorded but unused) and complete over the lattice
of primitives within the travel, given the budget. Its tree path zig-zags where the search
backed up; once the goal is reached the path is shortcut (Planner.shortcut): a stretch is
replaced by one primitive-sized move that lands on the same shape, and the shortened plan is
re-solved from V(0) and kept only if it still reaches the goal, so the plan stays a sequence
of small, checked moves.
"""

import heapq
import json
import itertools
import math

import numpy as np

from drake_cath.core.kinematics import rotation_about_z
from drake_cath.planning.geodesic import GeodesicField
from drake_cath.planning.planner import Node, Planner

LAG_WEIGHT = 0.5
NEAR_TURN_DIVISOR = 3
# The descent's turns halve from Δθ/NEAR_TURN_DIVISOR down to Δθ/FINEST_TURN_DIVISOR, which
# sweeps the tip by ~ε/24: finer than that is below the statics' and the robot's resolution.
FINEST_TURN_DIVISOR = 24
# The descent may turn a tool past ±180°, where the lattice sweep stops: a shape repeats every
# turn, but the move from 179° to 181° is a 2° move, not a 358° one. One turn either way is
# within any robot's rotation limit we know of (ours: 1080°), which execute checks anyway.
DESCENT_ROTATION_LIMIT_RAD = 2 * math.pi
# Past the goal, a move must bring the tip this fraction of ε closer to count: the margin
# gained by smaller steps is below the model's own error, and each costs a solve.
POLISH_MIN_GAIN = 0.01
# The polish stops once the tip is within this fraction of ε: half the goal ball is then
# margin on every side, against the anatomy's motion and the model's error. Deeper in, each
# further 0.1 mm costs a full pattern of solves (on the default arch a third of the plan's).
POLISH_TARGET = 0.5


class GuidedSearch(Planner):
    mode = "guided"
    shorten = True

    def __init__(self, *args, geodesic: GeodesicField, **kwargs):
        super().__init__(*args, **kwargs)
        self.geodesic = geodesic
        self._queue = []
        self._order = itertools.count()
        self._priority: dict[int, float] = {}
        self._descended_to = math.inf  # the best distance a descent has ended at
        self._polished: set[int] = set()  # goal nodes polish has run from or ended at

    def leading_tool(self, node: Node) -> int:
        return int(np.argmax(node.segments))  # ties: the innermost

    def heuristic(self, node: Node) -> float:
        def g(p_W):
            # A point past a way exit is off the route even where the field's lookup sees a
            # free voxel across the wall (by a fork's crotch).
            d = math.inf if self.task.past_way_exits(p_W[None])[0] else \
                float(self.geodesic(p_W[None])[0])
            return d if math.isfinite(d) else 1e3 + float(np.linalg.norm(p_W -
                                                                          self.task.p_W_target))
        lead = max(node.segments)
        g_lead, g_tip = g(node.result.p_W[lead]), g(node.tip_W)
        following = g_lead + LAG_WEIGHT * (lead - node.segments[0]) * self.statics.l
        if lead == node.segments[0]:
            return following
        # A leading tool whose tip is farther from the target along the lumen than the
        # innermost tip has left the route (into a side branch or back down the aorta): its
        # lead is a cost. On the route (or past the target, near the goal) it is not.
        return following if g_lead > g_tip else min(g_tip, following)

    def primitives(self, node: Node):
        """(configuration, is_rotation) reachable by one primitive, in the order tried."""
        space = self.space
        actuated = list(space.actuated)
        segments, rotations = list(node.segments), list(node.rotations_rad)
        moves = []
        # Near the goal the tip may pass beside the ball, where the chord inside it is
        # shorter than ΔM·l: there single-segment moves come first.
        near = self.is_near(node)
        inner = actuated[0]
        if near and space.step_segments > 1:  # the innermost tip is the one to place
            moves.append((_shifted(segments, inner, +1), rotations, False))
            moves.append((_shifted(segments, inner, -1), rotations, False))
        if len(actuated) > 1:
            moves.append(([m + space.step_segments if j in actuated else m
                           for j, m in enumerate(segments)], rotations, False))
        for j in actuated:
            moves.append((_shifted(segments, j, space.step_segments), rotations, False))
        lead = self.leading_tool(node)
        # Near the goal every pre-bent tool may turn (innermost first): a curve inside another
        # tool still shifts the tip across the vessel there.
        steerable = [j for j in actuated if _has_prebend(self.statics.tools[j])
                     and (near or segments[j] == segments[lead])]
        # Near the goal the tip must be placed to a fraction of ε, so turns are finer there.
        turn = space.step_rotation_rad / (NEAR_TURN_DIVISOR if near else 1)
        for j in steerable:
            first = self.aim_sign(node, j)
            for sign in (first, -first):
                moves.append((segments, _shifted(rotations, j, sign * turn), True))
        for j in actuated:
            moves.append((_shifted(segments, j, -space.step_segments), rotations, False))
        lo, hi = space.rotation_bounds_rad
        for m, t, is_rotation in moves:
            key = space.clamp(m, t)
            if key == node.key or any(not lo - 1e-9 <= x <= hi + 1e-9 for x in t):
                continue
            yield key, is_rotation

    def aim_sign(self, node: Node, j: int) -> int:
        """+1 or -1: which way to turn tool j so its tip's curve swings toward the way down
        the geodesic (-∇g, across the tip's tangent), which is where the route goes."""
        k = node.segments[j]
        p, R = node.result.p_W[k], node.result.R_W[k]
        h = self.geodesic.spacing_m
        offsets = np.vstack([np.eye(3), -np.eye(3)]) * h
        g = self.geodesic(p + offsets)
        if not np.all(np.isfinite(g)):
            return +1
        descent = -(g[:3] - g[3:]) / (2 * h)
        tangent = R[:, 2]
        descent -= tangent * (tangent @ descent)
        bend = R @ rotation_about_z(node.rotations_rad[j])[:, 0]
        return +1 if tangent @ np.cross(bend, descent) >= 0 else -1

    def _push(self, node: Node, priority: float):
        self._priority[node.index] = priority
        heapq.heappush(self._queue, (priority, -next(self._order), node.index,
                                     self.primitives(node)))

    def search(self):
        if not self.nodes:
            root = self.root()
            self._push(root, self.heuristic(root))
        while self.budget_left() and self._queue:
            _, _, index, moves = self._queue[0]
            item = next(moves, None) if self.live(self.nodes[index]) else None
            if item is None:
                heapq.heappop(self._queue)
                continue
            key, is_rotation = item
            if key in self.index_of or (index, key) in self.tried:
                continue
            child = self.dir_kin(self.nodes[index], *key)
            if child is None:
                continue
            priority = self.heuristic(child)
            if is_rotation:
                priority = min(priority, self._priority[index])
            self._push(child, priority)
            if self.is_near(child) and child.distance_m < self._descended_to:
                self.descend(child)
        if self.goal is not None and self.goal.index not in self._polished:
            self.polish()
            self._polished.add(self.goal.index)

    def on_discard(self):
        """Every live node is queued again with fresh primitives: a move that was skipped
        because its configuration was already in the tree (reached through the discarded
        move) is open again. Moves already solved from a node are not solved again."""
        self._descended_to = math.inf
        for node in self.nodes:
            if self.live(node):
                self._push(node, self._priority[node.index])

    def is_near(self, node: Node) -> bool:
        return node.distance_m < 2 * self.task.tolerance_m + \
            self.space.step_segments * self.statics.l

    def polish(self):
        """Once the goal is reached, the descent goes on from the goal node until the tip is
        within POLISH_TARGET·ε or no move brings it POLISH_MIN_GAIN·ε closer (within the
        budgets): the plan then ends inside the goal ball with margin against the anatomy's
        motion and the model's error, not with a tip that scraped in at ε."""
        reached = self.goal
        tolerance = self.task.tolerance_m
        end = self.descend(reached, stop_at_goal=False, min_gain_m=POLISH_MIN_GAIN * tolerance,
                           stop_within_m=POLISH_TARGET * tolerance)
        self._polished.add(reached.index)
        if end.distance_m < reached.distance_m:
            self.goal = end

    def descend(self, node: Node, stop_at_goal: bool = True, min_gain_m: float = 0.0,
                stop_within_m: float = 0.0) -> Node:
        """Pattern search on the tip's distance to the target from a new best node near it:
        single-segment insertions and retractions of each actuated tool and turns of each
        pre-bent one, moving to the first child that is closer; when none is, the turn
        halves, down to Δθ/FINEST_TURN_DIVISOR. The lattice search alone places the tip only
        to its own step, while inside a narrow branch the pre-bent tip rides a wall and only a
        few settings of the turns bring it within ε of the axis. Every child is a
        quasi-static move from the current node and joins the tree (and the queue)."""
        space = self.space
        turn = space.step_rotation_rad / NEAR_TURN_DIVISOR
        finest = space.step_rotation_rad / FINEST_TURN_DIVISOR
        current = node

        def budget_left():
            return self.budget_left() if stop_at_goal else self.within_budget()

        while budget_left() and turn >= finest * (1 - 1e-9) and \
                current.distance_m >= stop_within_m:
            segments, rotations = list(current.segments), list(current.rotations_rad)
            moves = []
            for j in space.actuated:
                moves += [(_shifted(segments, j, d), rotations) for d in (+1, -1)]
                if _has_prebend(self.statics.tools[j]):
                    first = self.aim_sign(current, j)
                    moves += [(segments, _shifted(rotations, j, s * turn))
                              for s in (first, -first)]
            better = None
            for m, t in moves:
                key = space.clamp(m, t, rotation_limit_rad=DESCENT_ROTATION_LIMIT_RAD)
                if key == current.key or key in self.index_of or \
                        any(abs(x) > DESCENT_ROTATION_LIMIT_RAD + 1e-9 for x in t) or \
                        not budget_left():
                    continue
                child = self.dir_kin(current, *key)
                if child is None:
                    continue
                self._push(child, min(self.heuristic(child),
                                      self._priority.get(current.index, math.inf)))
                if child.distance_m < current.distance_m - min_gain_m:
                    better = child
                    break
            if better is None:
                turn /= 2
            else:
                current = better
        self._descended_to = min(self._descended_to, current.distance_m)
        return current


def _shifted(values, j, delta):
    out = list(values)
    out[j] += delta
    return out


def _has_prebend(tool) -> bool:
    return any(abs(s.bend_angle_deg) > 0 for s in tool.tip_sections)


def build_geodesic(task, anatomy, statics, space) -> GeodesicField:
    """The heuristic field for a task in an anatomy, within the tools' reach."""
    reach = max(space.segments_max) * statics.l + 4 * task.tolerance_m
    clearance = statics.tools[0].radius_m
    key = f"{anatomy.sha256}:{np.round(anatomy.X_WAp.GetAsMatrix4(), 9).tolist()}"
    regions = {}
    goal = task.branch_goal
    exits = goal.way_exits if goal is not None else ()
    if goal is not None:
        regions["goal_region"] = task.in_goal_region
    if task.avoid_branches:
        regions["blocked"] = task.in_avoid_branches
    if exits:
        regions["blocked"] = task.off_route
    if regions:
        key = [goal.record() if goal is not None else None,
               [a.record() for a in task.avoid_branches]]
        if exits:  # fields without exits keep their cache keys
            key.append(goal.way_exits_record(task.branch_names))
        regions["region_key"] = json.dumps(key)
    return GeodesicField.build(task.exact_signed_distance, task.p_W_target, statics.p_WB, reach,
                               clearance, anatomy.mesh_W.bounds, task.avoid, cache_key=key,
                               **regions)

