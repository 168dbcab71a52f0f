"""The model of N telescoping pre-bent tools and their constrained equilibrium:

    min_γ  U(γ) = Σ_s Σ_{j on s} ½ (γ_s - γ̄_js)ᵀ K_js (γ_s - γ̄_js)  -  Σ_k m_k g·p_k  -  F·p_tip
    s.t.   d(p_k) ≥ r_k   for every node k ≥ 1 (inside the lumen)

Corrections to the paper (docs/design.md): the rest curvature γ̄ enters the energy (eq. 2 lacks
it); K = diag(EI, EI, GJ)/l with GJ = EI/(1+ν); gravity enters with a minus sign. The
telescoping constraint (eq. 3) is eliminated: where tools overlap they share one centreline
and so one γ per segment, and their energies add there. Tool j, rotated by θ_j at the base,
contributes its rest curvature rotated by Rz(θ_j) into the shared chain frame; this is the
same shape as rotating the base, and it assumes overlapping tools twist together.

Masses are lumped at nodes (half a segment each side): with the exact chord this converges
at second order to the elastica.

TelescopingStatics is the model (problem, energy, wall clearance, warm starts, the
quasi-static move and the solver-independent check of a result); a backend solves each
configuration: program.Snopt / program.Ipopt on the MathematicalProgram, or sqp.FastSqp.
"""

import time
from typing import Optional, Sequence, Union

import numpy as np

from drake_cath.core.kinematics import ChainState, rotation_about_z
from drake_cath.core.lumen import FreeSpace, Lumen
from drake_cath.core.substeps import quasi_static_substeps
from drake_cath.core.tools import ToolSpec, segment_properties
from drake_cath.statics.problem import (CONTACT_TOLERANCE_M, FEASIBILITY_TOLERANCE_M,
                                        ChainProblem, StaticsResult)
from drake_cath.statics.friction import FrictionModel, friction_substep
from drake_cath.statics.program import Ipopt, Snopt
from drake_cath.statics.sqp import FastSqp

# The statics backends, as a scenario chooses them (`statics: !FastSqp {...}`).
Backend = Union[Snopt, Ipopt, FastSqp]
BACKENDS = (Snopt, Ipopt, FastSqp)


def backend_named(name: str) -> Backend:
    """The default-constructed backend of that name (snopt | ipopt | fast)."""
    for backend in BACKENDS:
        if backend.name == name:
            return backend()
    raise ValueError(f"solver must be 'snopt', 'ipopt' or 'fast', got {name!r}")


class TelescopingStatics:
    """Equilibrium of telescoping tools from a fixed introducer at (p_WB, R_WB), solved by
    `solver`: a backend (Snopt(), Ipopt(), FastSqp(...)) or its name (backend_named)."""

    def __init__(self, tools: Sequence[ToolSpec], segment_length_m: float, p_WB, R_WB,
                 lumen: Optional[Lumen] = None, gravity_W=(0.0, 0.0, -9.81),
                 solver: Union[Backend, str] = "snopt",
                 friction: Optional[FrictionModel] = None):
        self.backend = backend_named(solver) if isinstance(solver, str) else solver
        self.tools = list(tools)
        self.l = float(segment_length_m)
        self.p_WB = np.asarray(p_WB, float)
        self.R_WB = np.asarray(R_WB, float)
        self.lumen = lumen if lumen is not None else FreeSpace()
        self.has_walls = not isinstance(self.lumen, FreeSpace)
        self.gravity_W = np.asarray(gravity_W, float)
        # Wall friction in the shapes (statics/friction.py); None or all μ = 0: frictionless.
        self.friction = friction
        self._properties: dict = {}  # (id(tool), M, l) -> (tool, K, γ̄): _segment_properties
        self.backend.prepare(self)

    @property
    def solver_name(self) -> str:
        return self.backend.name

    # ---- the model ---------------------------------------------------------------------

    def problem(self, segments: Sequence[int], rotations_rad: Sequence[float],
                tip_force_W=None) -> ChainProblem:
        segments = [int(m) for m in segments]
        if len(segments) != len(self.tools) or len(rotations_rad) != len(self.tools):
            raise ValueError("need one segment count and one rotation per tool")
        if min(segments) < 1:
            raise ValueError("every tool needs at least one segment inserted")
        M = max(segments)
        stiffness = np.zeros((M, 3))
        moment = np.zeros((M, 3))  # Σ K γ̄
        offset = 0.0
        mass = np.zeros(M)
        radius = np.zeros(M + 1)
        for tool, m, theta in zip(self.tools, segments, rotations_rad):
            K, rest = self._segment_properties(tool, m)
            rest = rest @ rotation_about_z(theta).T
            stiffness[:m] += K
            moment[:m] += K * rest
            offset += 0.5 * np.sum(K * rest * rest)
            mass[:m] += tool.mass_per_length() * self.l
            radius[: m + 1] = np.maximum(radius[: m + 1], tool.radius_m)
        gamma_rest = moment / stiffness
        elastic_offset = offset - 0.5 * np.sum(stiffness * gamma_rest**2)
        node_mass = np.zeros(M + 1)
        node_mass[:-1] += 0.5 * mass
        node_mass[1:] += 0.5 * mass
        force = node_mass[:, None] * self.gravity_W
        if tip_force_W is not None:
            force[segments[0]] += np.asarray(tip_force_W, float)
        return ChainProblem(segments, [float(t) for t in rotations_rad], stiffness.ravel(),
                            gamma_rest, elastic_offset, force, radius)

    def _segment_properties(self, tool: ToolSpec, m: int):
        """tools.segment_properties, remembered (read-only) per tool and insertion: a plan
        asks for the same few hundred insertions a thousand times."""
        key = (id(tool), m, self.l)
        hit = self._properties.get(key)
        if hit is None or hit[0] is not tool:
            K, rest = segment_properties(tool, m, self.l)
            K.flags.writeable = rest.flags.writeable = False
            hit = self._properties[key] = (tool, K, rest)
        return hit[1], hit[2]

    def chain(self, gamma) -> ChainState:
        return ChainState(gamma, self.l, self.p_WB, self.R_WB)

    def energy(self, problem: ChainProblem, gamma, chain: Optional[ChainState] = None) -> float:
        chain = chain or self.chain(gamma)
        return self._energy_at(problem, gamma, chain.p_W)

    def wall_clearance(self, problem: ChainProblem, chain: ChainState):
        """d(p_k) - r_k for nodes 1..M (m) and its gradient (M, 3M)."""
        d, grad = self.lumen.signed_distance(chain.p_W[1:])
        J = chain.flat_jacobian()[1:]
        return d - problem.node_radius[1:], np.einsum("ki,kij->kj", grad, J)

    # ---- warm starts -------------------------------------------------------------------

    def initial_guess(self, problem: ChainProblem, warm_start):
        """The previous shape (a StaticsResult or a γ array), truncated or extended: a newly
        inserted segment continues the tip (copies the last segment's bending). Cold: the
        unconstrained rest shape."""
        M = problem.num_segments
        if warm_start is None:
            return problem.gamma_rest.copy()
        previous = warm_start if isinstance(warm_start, np.ndarray) else warm_start.gamma
        if previous is None:
            return problem.gamma_rest.copy()
        previous = np.asarray(previous, float).reshape(-1, 3)
        if len(previous) >= M:
            return previous[:M].copy()
        extension = np.repeat(previous[-1:], M - len(previous), axis=0)
        return np.vstack([previous, extension])

    # ---- solving ------------------------------------------------------------------------

    def move(self, previous: Optional[StaticsResult], segments: Sequence[int],
             rotations_rad: Sequence[float], backend: Optional[Backend] = None
             ) -> StaticsResult:
        """The quasi-static move of the real tools from `previous`'s equilibrium (None: cold,
        the tools inserted straight) to (segments, rotations): solved through intermediate
        configurations, at most one segment and 10° per tool apart (core.substeps), each
        warm-started from the last. One solve across a larger move can land on another branch
        of equilibria (a snap-through the real wire would not take), and which branch it
        finds then depends on rounding; the sub-steps follow the branch the wire is on. Every
        plan step, replay and study uses this, so a plan replays as it was planned.
        `backend`: another of this statics' backend (default: its own). With an active
        `friction` model each sub-step is a lagged friction solve (statics/friction.py);
        V(0), solved cold, stays frictionless."""
        if previous is None or not previous.success:
            return self.solve(segments, rotations_rad, backend=backend)
        substeps = quasi_static_substeps(previous.segments, previous.rotations_rad, segments,
                                         rotations_rad)
        n = len(substeps)
        result, elapsed = previous, 0.0
        rough = self.friction is not None and self.friction.active
        for k, (m_k, t_k) in enumerate(substeps, start=1):
            if rough:
                result = friction_substep(self, self.friction, result, m_k, t_k, backend)
            else:
                result = self.solve([int(m) for m in m_k], [float(t) for t in t_k],
                                    warm_start=result, backend=backend)
            elapsed += result.solve_time_s
            if not result.success:
                if k < n:
                    result.status = f"sub-step {k}/{n} of the move: {result.status}"
                break
        result.solve_time_s = elapsed
        return result

    def solve(self, segments: Sequence[int], rotations_rad: Sequence[float],
              warm_start=None, tip_force_W=None,
              backend: Optional[Backend] = None) -> StaticsResult:
        start = time.perf_counter()
        problem = self.problem(segments, rotations_rad, tip_force_W)
        return (backend or self.backend).solve(self, problem, warm_start, start)

    def make_result(self, problem: ChainProblem, x, solver_success: bool, status: str,
                    solve_time_s: float, solver: Optional[str] = None) -> StaticsResult:
        """Checks a candidate equilibrium independently of the solver (the chain and field
        re-evaluated from γ alone: backend.checked_chain) and packages it."""
        x = np.asarray(x, float)
        p_W, R_W, lumen = self.backend.checked_chain(self, x)
        if self.has_walls:
            d, _ = lumen.signed_distance(p_W[1:])  # no Jacobian needed here
            clearance = d - problem.node_radius[1:]
        else:
            clearance = np.full(problem.num_segments, np.inf)
        violation = float(max(0.0, -np.min(clearance)))
        finite = bool(np.all(np.isfinite(x)))
        success = solver_success and finite and violation <= FEASIBILITY_TOLERANCE_M
        if solver_success and not success:
            status += f"; rejected: wall violation {violation:.3g} m"
        out = StaticsResult(
            success=success, status=status, solver=solver or self.solver_name,
            segments=problem.segments, rotations_rad=problem.rotations_rad,
            energy_J=self._energy_at(problem, x, p_W) if finite else float("nan"),
            max_violation_m=violation, solve_time_s=solve_time_s, last_iterate=x.reshape(-1, 3))
        if success:
            out.gamma = x.reshape(-1, 3)
            out.p_W, out.R_W = p_W, R_W
            out.contact_nodes = 1 + np.flatnonzero(clearance <= CONTACT_TOLERANCE_M)
        return out

    def _energy_at(self, problem: ChainProblem, gamma, p_W) -> float:
        dg = np.ravel(gamma) - problem.gamma_rest.ravel()
        elastic = 0.5 * np.sum(problem.Q * dg * dg) + problem.elastic_offset
        return float(elastic - np.sum(problem.node_force_W * p_W))

