"""Quasi-static Coulomb friction with the wall that changes the shapes: the lagged, smoothed
friction dissipation of incremental-potential contact (Li et al. 2020, "Incremental Potential
Contact", ACM SIGGRAPH, section 5), solved as a short sequence of the frictionless problem.

Each quasi-static sub-step from the previous equilibrium x⁻ minimises

    U(γ) + Σ_k μ_k λ̄_k f0(‖T̄_kᵀ (p_k(γ) - q_k)‖)   s.t. the wall,

with λ̄_k the wall normal force and T̄_k (3×2) the wall's tangent plane at node k, both lagged
from the previous iterate, and q_k where the material now at node k was at x⁻: after tool j's
insertion changes by ΔM segments, node k - ΔM of x⁻ (the introducer pushes material in), with
j the outermost tool at node k; behind the introducer, on its axis. f0 is IPC's C² mollifier
of |y| (its eq. 16, with ε_v h the slip ε below which the contact sticks):

    f0(y) = -y³/(3ε²) + y²/ε + ε/3  (y < ε),   y  (y ≥ ε).

Its Hessian in the tangential slip u is positive semi-definite everywhere, so the term adds a
PSD block J_kᵀ T̄ ∇²_u T̄ᵀ J_k and the chain-curvature term of its force to the SQP's Hessian.
The first iterate's λ̄, T̄ come from the frictionless solve of the sub-step (warm-started
from x⁻ as the frictionless move is, so on the same branch of equilibria), and each friction
solve starts from the iterate before it. (Restarted from x⁻ instead, a solve on the default
plan's step 16 at μ = 0.1 alternated between two equilibria 1.28 mm apart; from the last
iterate the lagging contracts ~7× an iteration there.) The lagging repeats until the shape
moves less than `settle_m` and the normal forces less than `settle_force_rtol` between
iterates, else the sub-step fails (never returned as a shape). Friction between the tools (they share one
centreline here) and torsional friction are not in the shapes; forces.py bounds them.
"""

import dataclasses
import time
from typing import Optional, Sequence

import numpy as np

from drake_cath.core.errors import DrakeCathError
from drake_cath.statics.forces import wall_normal_forces
from drake_cath.statics.problem import StaticsResult


# IPC's slip ε_v h below which a contact sticks, as a fraction of the segment length l (the
# default): a quasi-static sub-step slides a contact by up to one segment, so its friction is
# sliding friction to within ε.
SLIP_PER_SEGMENT = 0.01


class FrictionSolveError(DrakeCathError):
    """A friction solve that did not converge: no shape is returned."""


@dataclasses.dataclass(frozen=True)
class FrictionModel:
    """The statics' wall friction: μ per tool (innermost first), IPC's slip ε (m), and the
    lagging's budget and when it has settled: the largest node move between iterates (m) and
    the largest change of a lagged normal force, relative to the largest one."""
    mu: tuple
    slip_m: float
    lagging_iterations: int = 12
    settle_m: float = 1e-6
    settle_force_rtol: float = 1e-4

    @property
    def active(self) -> bool:
        return any(m > 0.0 for m in self.mu)


@dataclasses.dataclass
class FrictionTerm:
    """The lagged friction dissipation of one solve, on the nodes in contact."""
    nodes: np.ndarray  # (n,) node indices 1..M
    weight_N: np.ndarray  # (n,) μ_k λ̄_k
    tangents: np.ndarray  # (n, 3, 2) T̄_k, orthonormal, ⟂ the lagged wall normal
    origin_W: np.ndarray  # (n, 3) q_k
    slip_m: float

    def evaluate(self, p_W: np.ndarray):
        """(D in J, ∂D/∂p_k (n, 3), ∂²D/∂p_k² (n, 3, 3)) at node positions p_W (M+1, 3)."""
        eps = self.slip_m
        u = np.einsum("nia,ni->na", self.tangents, p_W[self.nodes] - self.origin_W)
        y = np.linalg.norm(u, axis=1)
        stick = y < eps
        f0 = np.where(stick, -y ** 3 / (3 * eps ** 2) + y ** 2 / eps + eps / 3, y)
        safe = np.where(y > 0, y, 1.0)
        f1_over_y = np.where(stick, 2.0 / eps - y / eps ** 2, 1.0 / safe)
        # ∇²_u f0 = (f1/y) I + (d(f1/y)/dy / y) u uᵀ: -1/(ε² y) inside, -1/y³ outside.
        radial = np.where(stick, -1.0 / (eps ** 2 * safe), -1.0 / safe ** 3)
        radial = np.where(y > 0, radial, 0.0)
        H_u = (f1_over_y[:, None, None] * np.eye(2) +
               radial[:, None, None] * u[:, :, None] * u[:, None, :])
        w = self.weight_N
        grad = w[:, None] * np.einsum("nia,na->ni", self.tangents, f1_over_y[:, None] * u)
        hess = w[:, None, None] * np.einsum("nia,nab,njb->nij", self.tangents, H_u,
                                            self.tangents)
        return float(np.sum(w * f0)), grad, hess

    def node_forces_W(self, p_W: np.ndarray) -> np.ndarray:
        """(M+1, 3) the friction force on each node, -∂D/∂p_k (N)."""
        out = np.zeros_like(p_W)
        out[self.nodes] = -self.evaluate(p_W)[1]
        return out


def tangent_bases(normals: np.ndarray) -> np.ndarray:
    """(n, 3, 2) two orthonormal vectors ⟂ each unit normal."""
    n = normals / np.linalg.norm(normals, axis=1)[:, None]
    helper = np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    t1 = np.cross(n, helper)
    t1 /= np.linalg.norm(t1, axis=1)[:, None]
    t2 = np.cross(n, t1)
    return np.stack([t1, t2], axis=2)


def outermost_tool(segments: Sequence[int], M: int) -> np.ndarray:
    """(M+1,) the outermost tool at each node (tools innermost first; tool t covers k ≤ M_t)."""
    k = np.arange(M + 1)
    out = np.full(M + 1, -1)
    for t, m in enumerate(segments):
        out[k <= m] = t
    return out


def material_origins(statics, previous: StaticsResult, segments: Sequence[int]) -> np.ndarray:
    """(M+1, 3) where the material now at each node was in `previous` (module doc)."""
    M = max(segments)
    owner = outermost_tool(segments, M)
    shift = np.array([segments[j] - previous.segments[j] for j in range(len(segments))])
    source = np.arange(M + 1) - shift[np.maximum(owner, 0)]
    last = len(previous.p_W) - 1
    out = previous.p_W[np.clip(source, 0, last)].copy()
    behind = source < 0
    out[behind] = statics.p_WB + np.outer(source[behind] * statics.l, statics.R_WB[:, 2])
    return out


def node_mu(model: FrictionModel, segments: Sequence[int]) -> np.ndarray:
    """(M+1,) the wall μ at each node: its outermost tool's."""
    owner = outermost_tool(segments, max(segments))
    return np.asarray(model.mu, float)[np.maximum(owner, 0)]


def friction_term(statics, model: FrictionModel, current: StaticsResult,
                  origins: np.ndarray, wall_forces: np.ndarray) -> Optional[FrictionTerm]:
    """The term lagged from `current` (its shape and wall forces λ (M+1,))."""
    mu = node_mu(model, current.segments)
    nodes = np.flatnonzero((wall_forces > 0) & (mu > 0))
    nodes = nodes[nodes >= 1]
    if len(nodes) == 0:
        return None
    _, normals = statics.lumen.signed_distance(current.p_W[nodes])
    return FrictionTerm(nodes, mu[nodes] * wall_forces[nodes], tangent_bases(normals),
                        origins[nodes], model.slip_m)


def wall_forces_of(statics, result: StaticsResult) -> np.ndarray:
    """λ (N) per node 0..M: the solver's multipliers (every backend gives them for a friction
    solve), else, for a frictionless one, from its KKT conditions."""
    return wall_normal_forces(statics, result)


def friction_substep(statics, model: FrictionModel, previous: StaticsResult,
                     segments: Sequence[int], rotations_rad: Sequence[float], backend=None,
                     tip_force_W=None) -> StaticsResult:
    """One quasi-static sub-step from `previous` with the lagged friction (module doc). A
    sub-step whose lagging does not settle, or whose solve fails, is a failed result (no
    shape: gamma None) whose status says so."""
    start = time.perf_counter()
    backend = backend or statics.backend
    segments, rotations_rad = [int(m) for m in segments], [float(t) for t in rotations_rad]
    current = statics.solve(segments, rotations_rad, warm_start=previous,
                            tip_force_W=tip_force_W, backend=backend)
    if not current.success:
        return current
    origins = material_origins(statics, previous, segments)
    change, force_change = float("inf"), float("inf")
    lam = wall_forces_of(statics, current)
    for iteration in range(1, model.lagging_iterations + 1):
        term = friction_term(statics, model, current, origins, lam)
        if term is None and iteration == 1:
            return current  # no contact: no friction
        problem = statics.problem(segments, rotations_rad, tip_force_W)
        problem.friction = term
        new = backend.solve(statics, problem, current, time.perf_counter())
        if not new.success:
            return _failed(new, f"friction solve, lagging iteration {iteration}: {new.status}",
                           start)
        change = float(np.max(np.linalg.norm(new.p_W - current.p_W, axis=1)))
        new_lam = wall_forces_of(statics, new)
        force_change = float(np.max(np.abs(new_lam - lam)) / max(np.max(new_lam), 1e-300))
        new.friction_force_W = (term.node_forces_W(new.p_W) if term is not None
                                else np.zeros_like(new.p_W))
        current, lam = new, new_lam
        if change <= model.settle_m and force_change <= model.settle_force_rtol:
            current.status += f"; friction settled in {iteration} lagging iterations"
            current.solve_time_s = time.perf_counter() - start
            return current
    return _failed(current, f"friction solve did not settle: after {model.lagging_iterations} "
                   f"lagging iterations the shape still moved {change * 1e3:.3g} mm and the "
                   f"normal forces {force_change:.2g} (relative); lower mu or raise "
                   "friction.lagging_iterations", start)


def _failed(result: StaticsResult, status: str, start: float) -> StaticsResult:
    return dataclasses.replace(result, success=False, status=status, gamma=None, p_W=None,
                               R_W=None, contact_nodes=np.zeros(0, int),
                               solve_time_s=time.perf_counter() - start)


def base_force_W(statics, result: StaticsResult, tip_force_W=None) -> np.ndarray:
    """The force (N) the introducer exerts on the tools at `result`: minus the sum of every
    external force on the nodes (gravity and a tip load, the wall's normal forces λ_k ∇d(p_k)
    and the friction forces), whose resultant the clamp balances."""
    problem = statics.problem(result.segments, result.rotations_rad, tip_force_W)
    total = problem.node_force_W.sum(axis=0)
    lam = wall_forces_of(statics, result)
    if statics.has_walls:
        _, grad = statics.lumen.signed_distance(result.p_W[1:])
        total = total + np.sum(lam[1:, None] * grad, axis=0)
    friction = getattr(result, "friction_force_W", None)
    if friction is not None:
        total = total + friction.sum(axis=0)
    return -total


def base_push_N(statics, result: StaticsResult, tip_force_W=None) -> float:
    """The introducer's axial reaction on the tools (negative: it pulls). For a rope (the
    capstan) it is the push; a rod bent at the introducer differs from the work-conjugate push
    ∂E*/∂L (forces.insertion_push) by the sleeve's configurational force EI κ₀²/2 (Bigoni et
    al. 2015, "Eshelby-like forces acting on elastic structures"; 0.44 N on the torus case,
    within 1 % of the difference)."""
    return float(base_force_W(statics, result, tip_force_W) @ statics.R_WB[:, 2])


def require_shape(result: StaticsResult, what: str) -> StaticsResult:
    """`result`, or a FrictionSolveError naming `what` when it failed."""
    if not result.success:
        raise FrictionSolveError(f"{what}: no equilibrium ({result.status})")
    return result
