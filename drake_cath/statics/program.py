"""The statics of one configuration as a Drake MathematicalProgram, and the backends that solve
it with SNOPT or IPOPT (the reference solvers; the fast SQP falls back to SNOPT here too).

    min_γ  U(γ)/max Q   s.t.   (d(p_k) - r_k)/l ≥ 0   for every node k ≥ 1

with U the energy of telescoping.py; costs are scaled to O(γ²) for the solvers and the
clearance to segment lengths, and energies are reported unscaled (make_result).
"""

import dataclasses
import functools
import time
from typing import ClassVar, Optional

import numpy as np
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.solvers import (Binding, Constraint, IpoptSolver, MathematicalProgram,
                             MathematicalProgramResult, SnoptSolver, SolverOptions)

from drake_cath.statics.problem import ChainProblem, StaticsResult


@dataclasses.dataclass
class ChainProgram:
    prog: MathematicalProgram
    gamma: np.ndarray  # the decision variables, γ flattened (3M,)
    # The wall constraint (its duals are the scaled contact forces); None in free space.
    lumen: Optional[Binding[Constraint]]


def build_program(statics, problem: ChainProblem) -> ChainProgram:
    """The MathematicalProgram of one configuration of `statics` (a TelescopingStatics)."""
    M = problem.num_segments
    prog = MathematicalProgram()
    gamma = prog.NewContinuousVariables(3 * M, "gamma")
    scale = 1.0 / np.max(problem.Q)
    b = -problem.Q * problem.gamma_rest.ravel()
    c = 0.5 * np.sum(problem.Q * problem.gamma_rest.ravel() ** 2)
    prog.AddQuadraticCost(np.diag(problem.Q * scale), b * scale, c * scale, gamma,
                          is_convex=True)
    cache = _ChainCache(statics)
    if np.any(problem.node_force_W):
        def potential(x):
            chain, value, jac = cache.get(x)
            energy = -np.sum(problem.node_force_W * chain.p_W)
            grad = -np.einsum("ki,kij->j", problem.node_force_W, chain.flat_jacobian())
            return _wrap(x, value, jac, np.array([energy * scale]), grad[None, :] * scale)[0]
        prog.AddCost(potential, gamma)
    if problem.friction is not None:
        term = problem.friction

        def dissipation(x):
            chain, value, jac = cache.get(x)
            D, d_dp, _ = term.evaluate(chain.p_W)
            grad = np.einsum("ki,kij->j", d_dp, chain.flat_jacobian()[term.nodes])
            return _wrap(x, value, jac, np.array([D * scale]), grad[None, :] * scale)[0]
        prog.AddCost(dissipation, gamma)
    lumen = None
    if statics.has_walls:
        inv_l = 1.0 / statics.l

        def clearance(x):
            chain, value, jac = cache.get(x)
            g, dg = statics.wall_clearance(problem, chain)
            return _wrap(x, value, jac, g * inv_l, dg * inv_l)
        lumen = prog.AddConstraint(clearance, np.zeros(M), np.full(M, np.inf), gamma,
                                   description="lumen")
        lumen.evaluator().SetGradientSparsityPattern(clearance_sparsity(M))
    return ChainProgram(prog, gamma, lumen)


@functools.lru_cache(maxsize=32)
def clearance_sparsity(M: int) -> list[tuple[int, int]]:
    """The (row, variable) pairs the clearance's gradient can be nonzero at: node k sits at
    the end of segments 0..k-1, so it moves with their 3k bending components only. Told this,
    SNOPT handles half the Jacobian (the same solutions to rounding, in about 2/3 the time)."""
    return [(k - 1, j) for k in range(1, M + 1) for j in range(3 * k)]


def snopt_options() -> SolverOptions:
    options = SolverOptions()
    sid = SnoptSolver.id()
    options.SetOption(sid, "Major optimality tolerance", 1e-8)
    options.SetOption(sid, "Major feasibility tolerance", 1e-10)
    options.SetOption(sid, "Minor feasibility tolerance", 1e-10)
    options.SetOption(sid, "Major iterations limit", 3000)
    options.SetOption(sid, "Iterations limit", 100000)
    return options


def ipopt_options() -> SolverOptions:
    options = SolverOptions()
    iid = IpoptSolver.id()
    options.SetOption(iid, "tol", 1e-9)
    options.SetOption(iid, "mu_strategy", "adaptive")
    options.SetOption(iid, "max_iter", 3000)
    options.SetOption(iid, "print_level", 0)
    return options


def status_text(result: MathematicalProgramResult) -> str:
    text = result.get_solution_result().name
    details = result.get_solver_details()
    info = getattr(details, "info", None)
    if info is not None:
        text += f" (info {info})"
    status = getattr(details, "status", None)
    if status is not None and info is None:
        text += f" (status {status})"
    return text


def exact_chain(statics, x: np.ndarray):
    """(p_W, R_W, lumen) at γ = x from numpy's ChainState and the lumen's own field."""
    chain = statics.chain(x)
    return chain.p_W, chain.R_W, statics.lumen


class _ProgramBackend:
    """A Drake solver on the MathematicalProgram of each configuration."""

    def prepare(self, statics) -> None:
        pass

    def solve(self, statics, problem: ChainProblem, warm_start,
              start_time: float) -> StaticsResult:
        program = build_program(statics, problem)
        guess = statics.initial_guess(problem, warm_start).ravel()
        result = self.solver().Solve(program.prog, guess, self.options())
        out = statics.make_result(problem, result.GetSolution(program.gamma),
                                  result.is_success(), status_text(result),
                                  time.perf_counter() - start_time)
        if problem.friction is not None and out.success and program.lumen is not None:
            # The wall forces the friction's lagging reads (N; the duals of the scaled rows).
            duals = np.maximum(result.GetDualSolution(program.lumen), 0.0)
            out.multipliers = duals * np.max(problem.Q) / statics.l
            out.active_set = 1 + np.flatnonzero(out.multipliers > 0)
        return out

    def checked_chain(self, statics, x: np.ndarray):
        return exact_chain(statics, x)


@dataclasses.dataclass
class Snopt(_ProgramBackend):
    """SNOPT on the MathematicalProgram: the reference solver."""
    name: ClassVar[str] = "snopt"

    def solver(self):
        return SnoptSolver()

    def options(self) -> SolverOptions:
        return snopt_options()


@dataclasses.dataclass
class Ipopt(_ProgramBackend):
    """IPOPT on the MathematicalProgram: the second reference, an interior-point method."""
    name: ClassVar[str] = "ipopt"

    def solver(self):
        return IpoptSolver()

    def options(self) -> SolverOptions:
        return ipopt_options()


class _ChainCache:
    """One chain evaluation per x, shared by the cost and the constraint."""

    def __init__(self, statics):
        self.statics = statics
        self.key = None
        self.entry = None

    def get(self, x):
        if x.dtype == object:
            value, jac = ExtractValue(x).ravel(), ExtractGradient(x)
        else:
            value, jac = np.asarray(x, float), None
        key = value.tobytes()
        if key != self.key:
            self.key, self.entry = key, self.statics.chain(value)
        return self.entry, value, jac


def _wrap(x, value, jac, y, dy_dx):
    """Returns y as floats, or as AutoDiff with the chain rule through x's own gradient."""
    if jac is None:
        return y
    # The solvers seed the decision variables with the identity gradient, and a product by I
    # is exact: skip it (a threaded BLAS took 40 ms over it on a loaded machine, most of a
    # SNOPT solve).
    if not _is_identity(jac):
        dy_dx = dy_dx @ jac
    return InitializeAutoDiff(y, dy_dx).ravel()


def _is_identity(jac: np.ndarray) -> bool:
    n = jac.shape[0]
    return jac.shape == (n, n) and np.count_nonzero(jac) == n and bool(np.all(jac.diagonal() == 1))
