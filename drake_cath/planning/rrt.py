"""Paper mode: the contact-aware RRT of Algorithm 1 (Tamhankar & Pittiglio, section III).

    V(0) -> G;  while the tip is farther than ε from q and the budget lasts:
        V_rand = RAND_CONF();  V_near = NEAREST_VERTEX(V_rand, G)
        V_new = STEER(V_near, V_rand, ΔV);  DIR_KIN(V_new) from V_near's shape;  add V_new

- RAND_CONF draws, for every actuated tool, M_j uniformly among the whole segment counts of
  its travel and θ_j uniformly in [-180°, 180°); tools the planner does not move keep V(0)'s
  values, as do the degrees of freedom a robot does not drive. The draws come from a seeded
  numpy Generator, so a seed fixes the plan.
- NEAREST_VERTEX uses ‖V - V'‖ with each coordinate measured in its own steer step:
  d² = Σ_j ((M_j - M'_j)/ΔM)² + ((θ_j - θ'_j)/Δθ)². One step of insertion and one step of
  rotation are then equally far, which is the scaling under which STEER's unit moves are
  isotropic; the paper leaves the scaling unstated.
- STEER moves every actuated coordinate by sign(V_rand - V_near)·ΔV (the paper's eq.),
  clamped to the travel and the rotation range.
- A configuration already in the tree is not solved again (it would cost a solve and add
  nothing); such draws do not count as explored.
- The plan is the tree path from V(0) to the first node within ε of the target (a tree has
  exactly one path, so it is also the shortest).
"""

import numpy as np

from drake_cath.planning.planner import Node, Planner

# Draws that only hit configurations already in the tree, per explored configuration,
# before the search counts the reachable space as exhausted.
MAX_DUPLICATE_DRAWS_PER_NODE = 200


class PaperRRT(Planner):
    mode = "paper"

    def rand_conf(self):
        space = self.space
        segments = list(space.initial_segments)
        rotations = list(space.initial_rotations_rad)
        lo, hi = space.rotation_bounds_rad
        for j in space.actuated:
            if space.inserts(j):
                segments[j] = int(self.rng.integers(space.segments_min[j],
                                                    space.segments_max[j] + 1))
            if space.rotates(j):
                rotations[j] = float(self.rng.uniform(lo, hi))
        return np.array(segments, float), np.array(rotations, float)

    def _coordinates(self, nodes):
        """(n, 2k) actuated coordinates of the nodes, in steer steps."""
        a = self.space.actuated
        m = np.array([[n.segments[j] for j in a] for n in nodes], float)
        t = np.array([[n.rotations_rad[j] for j in a] for n in nodes], float)
        return np.hstack([m / self.space.step_segments, t / self.space.step_rotation_rad])

    def nearest_vertex(self, v_rand) -> Node:
        a = self.space.actuated
        query = np.concatenate([v_rand[0][a] / self.space.step_segments,
                                v_rand[1][a] / self.space.step_rotation_rad])
        d2 = np.sum((self._coords - query) ** 2, axis=1)
        return self.nodes[int(np.argmin(d2))]

    def on_discard(self):
        self._coords[sorted(self.discarded)] = np.inf  # never the nearest vertex again

    def steer(self, near: Node, v_rand):
        segments = list(near.segments)
        rotations = list(near.rotations_rad)
        for j in self.space.actuated:
            segments[j] += int(np.sign(v_rand[0][j] - segments[j])) * self.space.step_segments
            rotations[j] += float(np.sign(v_rand[1][j] - rotations[j])) * \
                self.space.step_rotation_rad
        return self.space.clamp(segments, rotations)

    def search(self):
        if not self.nodes:
            self._coords = self._coordinates([self.root()])
        duplicates = 0
        while self.budget_left():
            v_rand = self.rand_conf()
            near = self.nearest_vertex(v_rand)
            segments, rotations = self.steer(near, v_rand)
            if (segments, rotations) in self.index_of or \
                    (near.index, (segments, rotations)) in self.tried:
                duplicates += 1
                if duplicates > MAX_DUPLICATE_DRAWS_PER_NODE * (len(self.nodes) + 1):
                    break
                continue
            node = self.dir_kin(near, segments, rotations)
            if node is not None:
                self._coords = np.vstack([self._coords, self._coordinates([node])])
