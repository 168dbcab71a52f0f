"""The plan file's `forces`: each step's push and torque at every tool's base, frictionless and
with each tool's coating friction (drake_cath.statics.forces), the wall and wire-catheter
contact forces, and the Euler load of the free length at the introducer."""

from typing import Optional, Sequence

from drake_cath.core.tools import check_friction_coefficient
from drake_cath.statics.forces import CLAMPED_PINNED_K, equilibrium_forces

FORCES_MODEL = ("frictionless push: central difference of the minimised energy over one "
                "segment; torque: envelope theorem; friction: Coulomb, capstan-type bound "
                "from the wall multipliers along the tool")


def friction_coefficients(tools, mu: Optional[float] = None,
                          where: str = "planner.friction_coefficient") -> list[Optional[float]]:
    """Each tool's wall μ: `mu` for all (checked in [0, 1]), else its coating's (None when
    its YAML gives no coating)."""
    if mu is not None:
        mu = check_friction_coefficient(mu, where)
        return [mu] * len(tools)
    return [None if t.coating is None else t.coating.friction_coefficient for t in tools]


def step_forces(statics, result, mu: Sequence[Optional[float]]) -> dict:
    forces = equilibrium_forces(statics, result, [m or 0.0 for m in mu])
    record = forces.record()
    for tool, m in zip(record["tools"], mu):
        if m is None:  # no coating: no friction figures rather than μ = 0 ones
            for key in ("push_friction_N", "pull_friction_N", "torque_friction_Nm",
                        "inner_friction_N"):
                tool[key] = None
    return record


def plan_forces(statics, results, mu: Optional[float] = None,
                limits: Optional[dict] = None) -> dict:
    """The `forces` record of a plan whose step equilibria are `results` (V(0) first);
    `limits`: what the planner checked them against (limits_record)."""
    coefficients = friction_coefficients(statics.tools, mu)
    return {"limits": limits or {"checked": False},"model": FORCES_MODEL, "units": {"force": "N", "torque": "N*m"},
            "friction_coefficients": coefficients,
            "friction_sources": [("planner.friction_coefficient" if mu is not None else
                                  (t.coating.source if t.coating is not None else None))
                                 for t in statics.tools],
            "buckling_length_factor": CLAMPED_PINNED_K,
            "steps": [dict(step_forces(statics, r, coefficients),
                           move_mean_push_N=move_mean_push(statics, p, r))
                      for p, r in zip([None] + list(results[:-1]), results)]}


def move_mean_push(statics, parent, result) -> list[Optional[float]]:
    """Per tool, the frictionless push averaged over the move from `parent`: the energy's
    change over the insertion, where that tool's insertion alone changed (else None)."""
    out = [None] * len(result.segments)
    if parent is None or list(parent.rotations_rad) != list(result.rotations_rad):
        return out
    moved = [j for j, (a, b) in enumerate(zip(parent.segments, result.segments)) if a != b]
    if len(moved) == 1:
        j = moved[0]
        insertion = (result.segments[j] - parent.segments[j]) * statics.l
        out[j] = float(f"{(result.energy_J - parent.energy_J) / insertion:.6g}")
    return out


def limits_record(force_limits, tools) -> dict:
    """What a plan was checked against: each driven axis's thrust (N) and torque (N·m)."""
    if force_limits is None:
        return {"checked": False}
    return {"checked": True,
            "thrust_N": {tools[j].name: round(v, 6) for j, v in force_limits.thrust_N.items()},
            "torque_Nm": {tools[j].name: round(v, 6) for j, v in force_limits.torque_Nm.items()},
            "buckling": "Euler, clamped at the introducer, pinned at the first contact"}
