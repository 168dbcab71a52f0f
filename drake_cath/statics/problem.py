"""What every statics backend shares: one configuration's problem (ChainProblem), the checked
equilibrium it returns (StaticsResult), the tolerances of that check, and the interface a
backend implements (StaticsBackend)."""

import dataclasses
from typing import ClassVar, Optional, Protocol

import numpy as np

# A node within this distance of its wall limit counts as touching it.
CONTACT_TOLERANCE_M = 1e-6
# A solve whose worst wall violation exceeds this is a failure (tighter than any check).
FEASIBILITY_TOLERANCE_M = 1e-8


@dataclasses.dataclass
class StaticsResult:
    success: bool
    status: str
    solver: str
    segments: list[int]
    rotations_rad: list[float]
    energy_J: float
    max_violation_m: float
    solve_time_s: float
    gamma: Optional[np.ndarray] = None  # (M_max, 3), None when the solve failed
    p_W: Optional[np.ndarray] = None  # (M_max+1, 3)
    R_W: Optional[np.ndarray] = None  # (M_max+1, 3, 3)
    contact_nodes: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, int))
    # The solver's last iterate, kept for diagnosis even when the solve failed.
    last_iterate: Optional[np.ndarray] = None
    # Wall contact force per node 1..M (N; the lumen multipliers) and the nodes where it is
    # positive: the fast path fills them and warm-starts from them.
    multipliers: Optional[np.ndarray] = None
    active_set: Optional[np.ndarray] = None
    # forces.insertion_push per tool, kept with the statics that computed it: the search's
    # force check, the shortcut's and the plan's forces ask for the same equilibrium's push.
    pushes: dict = dataclasses.field(default_factory=dict, repr=False, compare=False)
    # With the friction solve (statics/friction.py): the wall friction force on each node (N).
    friction_force_W: Optional[np.ndarray] = None

    @property
    def p_tip_W(self) -> Optional[np.ndarray]:
        return None if self.p_W is None else self.p_W[self.segments[0]]

    @property
    def R_tip_W(self) -> Optional[np.ndarray]:
        return None if self.R_W is None else self.R_W[self.segments[0]]

    def tool_nodes(self, j: int) -> np.ndarray:
        """Node positions of tool j (node 0 at the base)."""
        return self.p_W[: self.segments[j] + 1]


@dataclasses.dataclass
class ChainProblem:
    """Everything about one (segments, rotations) configuration that does not depend on γ."""
    segments: list[int]
    rotations_rad: list[float]
    Q: np.ndarray  # (3M,) diagonal of the energy Hessian
    gamma_rest: np.ndarray  # (M, 3): the minimiser of the elastic energy alone
    elastic_offset: float  # energy at gamma_rest of the quadratic part
    node_force_W: np.ndarray  # (M+1, 3) constant force on each node (gravity + tip load)
    node_radius: np.ndarray  # (M+1,) wall clearance each node needs
    # The lagged friction dissipation added to U (friction.FrictionTerm), or None.
    friction: Optional[object] = None

    @property
    def num_segments(self) -> int:
        return len(self.gamma_rest)


class StaticsBackend(Protocol):
    """How a TelescopingStatics solves one ChainProblem (program.Snopt, program.Ipopt,
    sqp.FastSqp). `statics` is the TelescopingStatics asking; a backend reads its model
    (chain, wall_clearance, initial_guess) and returns statics.make_result(...)."""

    # Named in plan files (provenance.solver), StaticsResult.solver and the CLI's --solver.
    name: ClassVar[str]

    def prepare(self, statics) -> None:
        """Once, when the statics is built (e.g. loading compiled kernels)."""

    def solve(self, statics, problem: ChainProblem, warm_start,
              start_time: float) -> StaticsResult:
        """The equilibrium of `problem`, from `warm_start` (a StaticsResult, a γ array or
        None); solve_time_s counts from start_time (time.perf_counter())."""

    def checked_chain(self, statics, x: np.ndarray):
        """(p_W, R_W, lumen) at γ = x for make_result's independent check."""
