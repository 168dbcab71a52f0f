"""What an equilibrium costs the robot: the wall's contact forces, each tool's push and torque
at its base, frictionless and with Coulomb friction, and the wire-catheter contact forces.

- Wall normal forces: the multipliers λ_k of the wall constraint d(p_k) ≥ r_k (N; the fast
  SQP's own, or recovered from the KKT conditions ∇U = Σ λ_k ∇g_k, λ ≥ 0, for the program
  backends). They act on node k as λ_k ∇d(p_k).
- Push (frictionless): the derivative of the minimised energy E* in the tool's insertion,
  a central difference over one segment (E*(M_j + 1) - E*(M_j - 1)) / 2l, each solved as a
  quasi-static move from the equilibrium: with no friction the robot's work is the stored
  energy's change. `scaling_derivative` gives the exact dE*/dl (all insertions scaled with
  the segment length l) from the multipliers by the envelope theorem: for one tool it is
  M · dE*/dL, and the tests check it against a central difference of E*.
- Torque (frictionless): ∂E*/∂θ_j by the envelope theorem. The wall constraint does not
  depend on θ_j, so it is ∂U/∂θ_j at the equilibrium's γ: only the rotated rest curvature
  Rz(θ_j) γ̄ moves.
- Friction: Coulomb μ on a tool that slides where it is pressed, a capstan-type bound walked
  from the tool's tip to its base. At node k the friction is μ (N_k + ΔT_k φ_k): N_k the
  frictionless normal force there (wall or the tool around/inside it), φ_k the chain's turn
  at node k and ΔT_k the friction accumulated distal to k, whose pull around the turn adds
  that much normal force (a rope's N = T φ). On a rope (N_k = T φ_k) this is
  Π(1 + μ φ_k) → e^{μφ}, the capstan equation.
- Wire-catheter contact: where the wall presses the outer tool, the tools inside it bear
  their stiffness share of that load (interface_normal_forces, which says what it omits).
"""

import dataclasses
import math
import weakref
from typing import Optional, Sequence

import numpy as np
from scipy.optimize import nnls

from drake_cath.core.kinematics import rotation_about_z
from drake_cath.core.lumen import FreeSpace
from drake_cath.core.tools import check_friction_coefficient, segment_properties
from drake_cath.statics.problem import CONTACT_TOLERANCE_M, StaticsResult

# Euler buckling of a column clamped at the introducer and pinned at its first wall contact:
# P = π² EI / (K L)², K = 0.699 (Timoshenko & Gere, Theory of Elastic Stability, 2.5).
CLAMPED_PINNED_K = 0.699


@dataclasses.dataclass
class ToolForces:
    """One tool's forces at one equilibrium (N, N·m)."""
    push_N: float  # frictionless push at the base to insert (negative: it must be held back)
    push_friction_N: float  # with Coulomb friction (capstan-type bound), inserting
    pull_friction_N: float  # with friction, the pull to retract
    torque_Nm: float  # frictionless torque at the base about the insertion axis
    torque_friction_Nm: float  # |torque| plus the friction moment of its sliding contacts
    wall_normal_N: float  # Σ wall normal force where this tool is the outermost
    inner_normal_N: float  # Σ contact force from the tools inside/around it (overlap)
    inner_friction_N: float  # μ × inner_normal_N: the wire-catheter friction (frictionless
    # normal forces)
    push_method: str  # "central" | "forward" | "backward" | "failed"

    def record(self) -> dict:
        return {k: (v if isinstance(v, str) else _round(v)) for k, v in
                dataclasses.asdict(self).items()}


@dataclasses.dataclass
class EquilibriumForces:
    tools: list[ToolForces]
    wall_normal_N: np.ndarray  # (M+1,) λ_k, node 0 = 0
    first_contact_mm: Optional[float]  # free length from the introducer to the first contact
    buckling_load_N: float  # Euler load of that free length (inf without contact)
    friction_coefficients: list[float]  # wall μ per tool

    def record(self) -> dict:
        return {"tools": [t.record() for t in self.tools],
                "wall_normal_total_N": _round(float(np.sum(self.wall_normal_N))),
                "first_contact_mm": None if self.first_contact_mm is None
                else round(self.first_contact_mm, 6),
                "buckling_load_N": None if math.isinf(self.buckling_load_N)
                else _round(self.buckling_load_N)}


def _round(x: float) -> Optional[float]:
    return None if not math.isfinite(x) else float(f"{x:.6g}")


# ---- the wall's normal forces ---------------------------------------------------------------

def wall_normal_forces(statics, result: StaticsResult) -> np.ndarray:
    """λ_k (N) per node 0..M (node 0, the introducer, is not constrained)."""
    M = len(result.gamma)
    lam = np.zeros(M + 1)
    if not statics.has_walls:
        return lam
    if result.multipliers is not None and len(result.multipliers) == M:
        lam[1:] = result.multipliers
        return lam
    lam[1:] = kkt_multipliers(statics, result)
    return lam


def kkt_multipliers(statics, result: StaticsResult) -> np.ndarray:
    """λ ≥ 0 (N, nodes 1..M) that best satisfy ∇U(γ) = Σ_k λ_k ∇g_k on the touching nodes."""
    problem = statics.problem(result.segments, result.rotations_rad)
    chain = statics.chain(result.gamma)
    g, dg = statics.wall_clearance(problem, chain)
    grad = energy_gradient(statics, problem, result.gamma, chain)
    lam = np.zeros(len(g))
    active = np.flatnonzero(g <= CONTACT_TOLERANCE_M)
    if len(active):
        lam[active] = nnls(dg[active].T, grad)[0]
    return lam


def energy_gradient(statics, problem, gamma, chain) -> np.ndarray:
    dg = np.ravel(gamma) - problem.gamma_rest.ravel()
    return problem.Q * dg - np.einsum("ki,kij->j", problem.node_force_W, chain.flat_jacobian())


# ---- energy derivatives ---------------------------------------------------------------------

def scaling_derivative(statics, result: StaticsResult, lam: Optional[np.ndarray] = None,
                       relative_step: float = 1e-6) -> float:
    """dE*/dl (J/m): the minimised energy's derivative in the segment length l at fixed
    segment counts, from the multipliers (envelope theorem):

        dE*/dl = ∂U/∂l (γ*) - Σ_k λ_k ∇d(p_k)·∂p_k/∂l,   ∂p_k/∂l = (p_k - p_0)/l.

    ∂U/∂l at fixed γ (stiffness EI/l, rest bend and masses per segment) is an exact central
    difference of the explicit energy, which is smooth in l."""
    lam = wall_normal_forces(statics, result) if lam is None else lam
    h = relative_step * statics.l
    energies = []
    for length in (statics.l + h, statics.l - h):
        other = type(statics)(statics.tools, length, statics.p_WB, statics.R_WB, FreeSpace(),
                              statics.gravity_W, solver="snopt")
        problem = other.problem(result.segments, result.rotations_rad)
        energies.append(other.energy(problem, result.gamma))
    explicit = (energies[0] - energies[1]) / (2 * h)
    chain = statics.chain(result.gamma)
    if not statics.has_walls:
        return explicit
    _, grad_d = statics.lumen.signed_distance(chain.p_W[1:])
    lever = (chain.p_W[1:] - chain.p_W[0]) / statics.l
    return float(explicit - np.sum(lam[1:] * np.sum(grad_d * lever, axis=1)))


def insertion_push(statics, result: StaticsResult, j: int) -> tuple[float, str]:
    """(∂E*/∂L_j in N, how): a central difference over one segment of tool j's insertion,
    each side a quasi-static move from `result`; one-sided where a side has no equilibrium
    or would leave no segment. Kept on `result` (two solves each, computed once).

    A side the fast SQP cannot reach counts as one without an equilibrium, with no SNOPT
    fallback: its failure is usually a jump to another equilibrium, across which a
    difference is not the push on the branch the tools are on, and the fallback cost ~5 s
    a probe on the stEVE tree (up to 300 SNOPT major iterations)."""
    cached = result.pushes.get(j)
    if cached is not None and cached[0]() is statics:
        return cached[1]
    push = _insertion_push(statics, result, j)
    # A weak reference: a result copied into a Drake Value (deepcopy) must not copy the statics.
    result.pushes[j] = (weakref.ref(statics), push)
    return push


def _insertion_push(statics, result: StaticsResult, j: int) -> tuple[float, str]:
    energies = {}
    backend = statics.backend
    probe = (dataclasses.replace(backend, snopt_fallback=False)
             if getattr(backend, "snopt_fallback", False) else None)
    for step in (+1, -1):
        segments = list(result.segments)
        segments[j] += step
        if segments[j] < 1:
            continue
        moved = statics.move(result, segments, list(result.rotations_rad), backend=probe)
        if moved.success:
            energies[step] = moved.energy_J
    step, e0 = statics.l, result.energy_J
    if len(energies) == 2:
        return (energies[1] - energies[-1]) / (2 * step), "central"
    if 1 in energies:
        return (energies[1] - e0) / step, "forward"
    if -1 in energies:
        return (e0 - energies[-1]) / step, "backward"
    return float("nan"), "failed"


def base_torques(statics, result: StaticsResult) -> list[float]:
    """∂E*/∂θ_j (N·m) per tool: -Σ_s (γ_s - Rz γ̄_s)ᵀ K_s (dRz/dθ γ̄_s) over its segments."""
    gamma = np.asarray(result.gamma, float)
    out = []
    for tool, m, theta in zip(statics.tools, result.segments, result.rotations_rad):
        K, rest = segment_properties(tool, m, statics.l)
        c, s = math.cos(theta), math.sin(theta)
        dRz = np.array([[-s, -c, 0.0], [c, -s, 0.0], [0.0, 0.0, 0.0]])
        rotated = rest @ rotation_about_z(theta).T
        d_rotated = rest @ dRz.T
        out.append(float(-np.sum((gamma[:m] - rotated) * K * d_rotated)))
    return out


# ---- contact between the tools --------------------------------------------------------------

def interface_normal_forces(statics, result: StaticsResult, lam: np.ndarray,
                            i: int) -> np.ndarray:
    """(M+1,) the normal force (N) between the stack of tools 0..i and the tools around it,
    at the nodes both cover: where the wall presses the outer tool (λ_k), the stack inside
    bears its stiffness share ΣEI_inner / ΣEI of the bending load. The couples that tip
    pre-bends of different curvature exchange inside the overlap are left out: the shared
    centreline concentrates them at single nodes (a force ~ moment / l that grows as l
    shrinks), where a real tube spreads them over its clearance."""
    segments = list(result.segments)
    M = len(result.gamma)
    out = np.zeros(M + 1)
    if i + 1 >= len(segments):
        return out
    k = np.arange(M + 1)
    EI = np.array([t.body_bending_stiffness() for t in statics.tools])
    covers = np.array([k <= m for m in segments])  # (tools, M+1)
    inner = np.sum(EI[: i + 1, None] * covers[: i + 1], axis=0)
    total = np.sum(EI[:, None] * covers, axis=0)
    both = covers[: i + 1].any(axis=0) & covers[i + 1:].any(axis=0)
    out[both] = lam[both] * inner[both] / total[both]
    out[0] = 0.0
    return out


def _outermost_tool(segments: Sequence[int], M: int) -> np.ndarray:
    """(M+1,) the index of the outermost tool covering each node (tools innermost first);
    node k is covered by tool t when k ≤ M_t."""
    k = np.arange(M + 1)
    out = np.full(M + 1, -1)
    for t, m in enumerate(segments):
        out[k <= m] = t
    return out


def turning_angles(result: StaticsResult) -> np.ndarray:
    """(M+1,) the angle between the chords of the segments meeting at each node (0 at the
    base and the tip)."""
    p = np.asarray(result.p_W)
    chords = np.diff(p, axis=0)
    chords /= np.linalg.norm(chords, axis=1)[:, None]
    cosines = np.clip(np.sum(chords[1:] * chords[:-1], axis=1), -1.0, 1.0)
    phi = np.zeros(len(p))
    phi[1:-1] = np.arccos(cosines)
    return phi


def friction_along(tool_nodes: np.ndarray, normal: np.ndarray, mu: np.ndarray,
                   phi: np.ndarray, pressed: np.ndarray) -> float:
    """The capstan-type friction (N) of a tool sliding over `tool_nodes` (its nodes, tip
    first): at each node μ_k (N_k + ΔT φ_k) where it is pressed, ΔT the friction so far."""
    extra = 0.0
    for k in tool_nodes:
        if pressed[k]:
            extra += mu[k] * (normal[k] + extra * phi[k])
    return extra


def equilibrium_forces(statics, result: StaticsResult, wall_mu: Sequence[float],
                       pair_mu: Optional[Sequence[float]] = None,
                       pushes: Optional[list] = None) -> EquilibriumForces:
    """Every tool's forces at `result` (a successful equilibrium of `statics`). wall_mu[j]:
    tool j's Coulomb coefficient on the wall; pair_mu[i]: between tool i and the tool outside
    it (default: tool i's wall μ, its coating sliding in the outer tool's lumen). `pushes`:
    precomputed (push_N, method) per tool, else insertion_push."""
    if not result.success:
        raise ValueError("forces need a converged equilibrium; this solve failed")
    wall_mu = [check_friction_coefficient(m, "wall friction") for m in wall_mu]
    pair_mu = list(wall_mu) if pair_mu is None else \
        [check_friction_coefficient(m, "tool-tool friction") for m in pair_mu]
    segments = list(result.segments)
    M = len(result.gamma)
    n_tools = len(segments)
    lam = wall_normal_forces(statics, result)
    outermost = _outermost_tool(segments, M)
    phi = turning_angles(result)
    interfaces = [interface_normal_forces(statics, result, lam, i) for i in range(n_tools - 1)]
    torques = base_torques(statics, result)
    radius = [t.radius_m for t in statics.tools]
    touching = lam > 0
    tools = []
    for j in range(n_tools):
        push, method = pushes[j] if pushes is not None else insertion_push(statics, result, j)
        nodes = np.arange(segments[j], 0, -1)  # tip first
        normal, mu = np.zeros(M + 1), np.zeros(M + 1)
        pressed = np.zeros(M + 1, bool)
        wall_here = (outermost == j) & touching
        normal[wall_here] += lam[wall_here]
        mu[wall_here] = wall_mu[j]
        pressed |= wall_here
        torque_friction = float(np.sum(wall_mu[j] * lam[wall_here] * radius[j]))
        inner_normal = inner_friction = 0.0
        for i, around in ((j - 1, j), (j, j + 1)):  # the interface inside j, outside j
            if i < 0 or around >= n_tools:
                continue
            f = interfaces[i]
            # Inside a bent tool the sliding one is pressed wherever both run (ΔT φ_k).
            here = (np.arange(M + 1) <= min(max(segments[: i + 1]), max(segments[i + 1:])))
            here[0] = False
            normal[here] += f[here]
            mu[here] = np.maximum(mu[here], pair_mu[i])
            pressed |= here
            inner_normal += float(np.sum(f[: segments[j] + 1]))
            inner_friction += float(pair_mu[i] * np.sum(f[: segments[j] + 1]))
            torque_friction += float(pair_mu[i] * np.sum(f[: segments[j] + 1]) * radius[i])
        friction = friction_along(nodes, normal, mu, phi, pressed)
        tools.append(ToolForces(
            push_N=push, push_friction_N=push + friction, pull_friction_N=-push + friction,
            torque_Nm=torques[j], torque_friction_Nm=abs(torques[j]) + torque_friction,
            wall_normal_N=float(np.sum(lam[wall_here])), inner_normal_N=inner_normal,
            inner_friction_N=inner_friction, push_method=method))
    contacts = np.flatnonzero(touching)
    first = int(contacts[0]) if len(contacts) else None
    free_length = None if first is None else first * statics.l
    EI = sum(t.body_bending_stiffness() for t in statics.tools)
    buckling = math.inf if free_length is None else \
        math.pi**2 * EI / (CLAMPED_PINNED_K * free_length) ** 2
    return EquilibriumForces(tools, lam, None if free_length is None else free_length * 1e3,
                             buckling, wall_mu)

