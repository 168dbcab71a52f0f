"""Exact inextensible-elastica references for a horizontal clamped-free cantilever.

Method: the planar Euler-Bernoulli elastica in arc length s ∈ [0, 1] (lengths over L), with
θ(s) the tangent's angle below the horizontal,

    θ'' = -λ w(s) cos θ,    θ(0) = 0 (clamped),    θ'(1) = 0 (free end, no moment),
    x' = cos θ,   y' = sin θ,   x(0) = y(0) = 0,

where w(s) = 1 - s (the weight of the span beyond s) for a uniform load, λ = β = qL³/EI, and
w(s) = 1 for an end load, λ = α = PL²/EI. This boundary-value problem is solved by collocation
(scipy.integrate.solve_bvp) at a 1e-10 residual tolerance, continued load by load from the
straight beam so each solve starts from the previous, smaller deflection.
"""

import math
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_bvp

from drake_cath.core.errors import DrakeCathError

# The loads of the shared reference table (λ per case), in increasing order for continuation.
REFERENCE_LOADS = {
    "end": (0.25, 0.5, 1, 2, 3, 4, 5, 6, 8, 10, 15, 20),
    "udl": (0.5, 1, 2, 3, 4, 5, 6, 8, 10, 15, 20, 30),
}
TOLERANCE = 1e-10
_GUESS_NODES = 101
_MAX_NODES = 100_000
_FIRST_LOAD = 1.0


@dataclass
class CantileverResult:
    case: str  # "udl" (uniform load, β) or "end" (end load, α)
    load: float
    tip_deflection_over_L: float
    tip_x_over_L: float
    tip_angle_deg: float
    root_curvature_times_L: float

    def as_row(self) -> dict:
        return dict(vars(self))


def _load_profile(case: str, s: np.ndarray) -> np.ndarray:
    if case == "udl":
        return 1.0 - s
    if case == "end":
        return np.ones_like(s)
    raise DrakeCathError(f"unknown cantilever case {case!r} (udl or end)")


def _solve(case: str, load: float, s: np.ndarray, guess: np.ndarray):
    def rhs(s, y):
        theta, kappa = y[0], y[1]
        return np.vstack([kappa, -load * _load_profile(case, s) * np.cos(theta),
                          np.cos(theta), np.sin(theta)])

    def bc(y0, y1):
        return np.array([y0[0], y1[1], y0[2], y0[3]])

    solution = solve_bvp(rhs, bc, s, guess, tol=TOLERANCE, bc_tol=TOLERANCE,
                         max_nodes=_MAX_NODES)
    if not solution.success:
        raise DrakeCathError(f"elastica {case} load {load:g}: {solution.message}")
    return solution


def _continuation_loads(previous: float, target: float):
    """Loads from above `previous` up to `target`, each at most twice the one before."""
    load = 2 * previous if previous > 0 else _FIRST_LOAD
    while load < target:
        yield load
        load *= 2
    yield target


def cantilever_references(case: str, loads=None) -> list[CantileverResult]:
    """The elastica at each of `loads` (default: REFERENCE_LOADS[case])."""
    loads = sorted(float(v) for v in (REFERENCE_LOADS[case] if loads is None else loads))
    # Each solve starts from the last one on a fresh coarse mesh: carrying the refined mesh
    # over only grows it.
    s = np.linspace(0.0, 1.0, _GUESS_NODES)
    guess = np.vstack([np.zeros_like(s), np.zeros_like(s), s, np.zeros_like(s)])
    previous, results = 0.0, []
    for target in loads:
        for load in _continuation_loads(previous, target):
            solution = _solve(case, load, s, guess)
            guess = solution.sol(s)
        previous = target
        theta_tip, _, x_tip, y_tip = solution.y[:, -1]
        results.append(CantileverResult(
            case=case, load=target, tip_deflection_over_L=float(y_tip),
            tip_x_over_L=float(x_tip), tip_angle_deg=math.degrees(theta_tip),
            root_curvature_times_L=float(solution.y[1, 0])))
    return results


def reference_table() -> list[dict]:
    """Every case and load of REFERENCE_LOADS, with the shared reference file's keys."""
    return [r.as_row() for case in REFERENCE_LOADS for r in cantilever_references(case)]
