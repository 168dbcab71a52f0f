"""Guided mode: a deterministic best-first search over motion primitives, ordered by the tip's
distance to the target along the lumen (drake_cath.planning.geodesic).

Why this and not a better random tree. Every explored configuration is a statics solve, the
expensive part, so the search must spend solves where they help. The paper's RRT samples V
uniformly: most samples pull the tree toward insertions and rotations that lead nowhere, and
nothing tells it that the LSA is a dead end. The authors' 2026 follow-up (arXiv 2601.07945)
replaced it with deterministic motion primitives and reported 100 % convergence; we do the
same, with the in-lumen geodesic distance as the guide, which the anatomy alone defines:
- a node's priority is the geodesic distance from its tip to the target (smaller first;
  the newer node wins a tie, which keeps a straight run going);
- each node's primitives are tried lazily, one solve at a time, in the order a clinician
  would: advance the innermost actuated tool, then rotate it by ±Δθ, then advance the other
  actuated tools, then retract (rotating a tool without a pre-bend does nothing, so it is
  never tried);
- the steps come from the task and the tools (drake_cath.scenario.derived_steps): ΔM·l ≤ 2ε,
  so an advancing tip cannot step over the goal ball, and Δθ sweeps the pre-bent tip by ~ε;
- each child is solved from its parent's shape (DIR_KIN), so every edge is a quasi-static
  move, and a configuration already in the tree is not solved again.
The search is deterministic (the seed is recorded but unused) and complete over the lattice
of primitives within the budget: when greedy advancing stalls (the LSA is rejected, or the
tip buckles into the arch) it backs up to the best remaining node and tries its rotations.
"""

import heapq
import itertools
import math

import numpy as np

from drake_cath.planning.geodesic import GeodesicField
from drake_cath.planning.planner import Node, Planner


class GuidedSearch(Planner):
    mode = "guided"

    def __init__(self, *args, geodesic: GeodesicField, **kwargs):
        super().__init__(*args, **kwargs)
        self.geodesic = geodesic
        self._queue = []
        self._order = itertools.count()

    def heuristic(self, node: Node) -> float:
        h = float(self.geodesic(node.tip_W[None])[0])
        return h if math.isfinite(h) else 1e3 + node.distance_m

    def primitives(self, node: Node):
        """Configurations reachable by one primitive, in the order they are tried."""
        space, statics = self.space, self.statics
        moves = []
        actuated = list(space.actuated)
        for rank, j in enumerate(actuated):
            advance = list(node.segments)
            advance[j] += space.step_segments
            moves.append((advance, list(node.rotations_rad)))
            if rank == 0 and _has_prebend(statics.tools[j]):
                for sign in (+1, -1):
                    turned = list(node.rotations_rad)
                    turned[j] += sign * space.step_rotation_rad
                    moves.append((list(node.segments), turned))
        for j in actuated[1:]:
            if _has_prebend(statics.tools[j]):
                for sign in (+1, -1):
                    turned = list(node.rotations_rad)
                    turned[j] += sign * space.step_rotation_rad
                    moves.append((list(node.segments), turned))
        for j in actuated:
            retract = list(node.segments)
            retract[j] -= space.step_segments
            moves.append((retract, list(node.rotations_rad)))
        for segments, rotations in moves:
            key = space.clamp(segments, rotations)
            lo, hi = space.rotation_bounds_rad
            if key == node.key or any(not lo <= t <= hi for t in rotations):
                continue
            yield key

    def _push(self, node: Node):
        heapq.heappush(self._queue, (self.heuristic(node), -next(self._order), node.index,
                                     self.primitives(node)))

    def search(self):
        self._push(self.root())
        while self.budget_left() and self._queue:
            h, order, index, moves = self._queue[0]
            key = next(moves, None)
            if key is None:
                heapq.heappop(self._queue)
                continue
            if key in self.index_of or (index, key) in self.tried:
                continue
            child = self.dir_kin(self.nodes[index], *key)
            if child is not None:
                self._push(child)


def _has_prebend(tool) -> bool:
    return any(abs(s.bend_angle_deg) > 0 for s in tool.tip_sections)


def build_geodesic(task, anatomy, statics, space) -> GeodesicField:
    """The heuristic field for a task in an anatomy, within the innermost tool's reach."""
    l = statics.l
    reach = max(space.segments_max) * l + 4 * task.tolerance_m
    clearance = statics.tools[0].radius_m
    key = f"{anatomy.sha256}:{np.round(anatomy.X_WAp.GetAsMatrix4(), 9).tolist()}"
    return GeodesicField.build(task.exact_signed_distance, task.p_W_target, statics.p_WB, reach,
                               clearance, anatomy.mesh_W.bounds, task.avoid, cache_key=key)
