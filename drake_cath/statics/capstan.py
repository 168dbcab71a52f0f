"""The capstan case of `drake-cath validate`: a nearly rope-like wire wrapped over an arc φ of
a post and pulled at its tip. Holding the tip load T with Coulomb friction μ on the post, the
base must pull T e^{μφ} (the capstan equation, Euler-Eytelwein); frictionless it pulls T.

The statics gives the frictionless equilibrium and the post's normal forces (its wall
multipliers); forces.friction_along walks them from the tip to the base. The ratio of the
friction-bounded pull to the frictionless one is compared with e^{μφ}.

The same with friction in the shapes (capstan_validation's second list): from each wrapped equilibrium the
base retracts one segment (the wire slides over the post toward the base) or inserts one
(it slides out) as a lagged friction solve (statics/friction.py), and the base force comes
from the force balance of the solved wire: T e^{μφ} pulling in, T e^{-μφ} paying out.
"""

import math

import numpy as np

from drake_cath.core.errors import DrakeCathError
from drake_cath.core.units import MM
from drake_cath.statics.forces import equilibrium_forces
from drake_cath.statics.friction import (SLIP_PER_SEGMENT, FrictionModel, base_push_N,
                                         friction_substep, require_shape)
from drake_cath.statics.telescoping import TelescopingStatics

CAPSTAN_MUS = (0.05, 0.1, 0.2)
CAPSTAN_ANGLES_DEG = (60, 120, 180)
CAPSTAN_TOLERANCE = 0.02
POST_RADIUS_M = 10 * MM
SEGMENT_M = 0.5 * MM
TIP_LOAD_N = 10.0
# EI / (T R²) ≈ 1e-3: a rope to within the tolerance, a rod for the statics.
WIRE_EI_NM2 = 1e-7
SWEEP_STEP_DEG = 5


class PostExterior:
    """The space outside a cylinder of `radius` about the world z axis (d = ρ - radius)."""

    def __init__(self, radius: float):
        self.radius = float(radius)

    def signed_distance(self, p_W):
        p = np.atleast_2d(p_W)
        radial = p.copy()
        radial[:, 2] = 0.0
        rho = np.maximum(np.linalg.norm(radial, axis=1), 1e-300)
        return rho - self.radius, radial / rho[:, None]

    def signed_distance_hessian(self, p_W):
        p = np.atleast_2d(p_W)
        radial = p.copy()
        radial[:, 2] = 0.0
        rho = np.maximum(np.linalg.norm(radial, axis=1), 1e-300)
        u = radial / rho[:, None]
        across = np.diag([1.0, 1.0, 0.0]) - u[:, :, None] * u[:, None, :]
        return across / rho[:, None, None]


def capstan_statics(tool, solver: str = "fast"):
    """The wire's base on the post (touching it), inserting along +y (tangent), z up."""
    contact_radius = POST_RADIUS_M + tool.radius_m
    R_WB = np.column_stack([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    return TelescopingStatics([tool], SEGMENT_M, [contact_radius, 0.0, 0.0], R_WB,
                              PostExterior(POST_RADIUS_M), gravity_W=(0, 0, 0), solver=solver)


def _wrapped(statics, tool):
    """(φ in degrees, M, the tip load, the equilibrium) at each of CAPSTAN_ANGLES_DEG: the tip
    load turned from along the wire (ψ = 0) to ψ = φ about the post in steps, each
    warm-started from the last, so the wire wraps the post over φ."""
    contact_radius = POST_RADIUS_M + tool.radius_m
    tail = 15 * MM
    M = int(math.ceil((contact_radius * math.pi + tail) / SEGMENT_M))
    result = None
    for psi_deg in range(0, max(CAPSTAN_ANGLES_DEG) + 1, SWEEP_STEP_DEG):
        psi = math.radians(psi_deg)
        load = TIP_LOAD_N * np.array([-math.sin(psi), math.cos(psi), 0.0])
        result = statics.solve([M], [0.0], warm_start=result, tip_force_W=load)
        if not result.success:
            raise DrakeCathError(f"capstan case: no equilibrium at a {psi_deg}° wrap "
                                 f"({result.status})")
        if psi_deg in CAPSTAN_ANGLES_DEG:
            yield psi_deg, M, load, result


def capstan_validation(tool, solver: str = "fast") -> tuple[list[dict], list[dict]]:
    """(the capstan-type bound's rows, the friction solve's rows) from one sweep of wraps."""
    statics = capstan_statics(tool, solver)
    bound, solved = [], []
    for psi_deg, M, load, result in _wrapped(statics, tool):
        bound += _bound_rows(statics, psi_deg, result)
        solved += _solve_rows(statics, psi_deg, M, load, result, CAPSTAN_MUS)
    return bound, solved


def _bound_rows(statics, psi_deg, result) -> list[dict]:
    psi = math.radians(psi_deg)
    rows = []
    # Retracting against the tip load: frictionless the base pulls T.
    free = equilibrium_forces(statics, result, [0.0], pushes=[(-TIP_LOAD_N, "load")])
    wrap = _wrap_angle(result)
    for mu in CAPSTAN_MUS:
        rough = equilibrium_forces(statics, result, [mu], pushes=[(-TIP_LOAD_N, "load")])
        ratio = float(rough.tools[0].pull_friction_N / free.tools[0].pull_friction_N)
        exact = math.exp(mu * psi)
        rows.append({"name": f"capstan_mu{mu:g}_phi{psi_deg}", "mu": mu,
                     "phi_deg": psi_deg, "wrap_deg": round(math.degrees(wrap), 3),
                     "force_ratio": ratio, "exact": exact,
                     "relative_error": abs(ratio - exact) / exact,
                     "within_tolerance": bool(abs(ratio - exact) <= CAPSTAN_TOLERANCE * exact),
                     "reference": "capstan equation e^(mu phi)"})
    return rows


def _wrap_angle(result) -> float:
    """The angle the touching nodes span about the post."""
    p = result.p_W[result.contact_nodes]
    angles = np.unwrap(np.arctan2(p[:, 1], p[:, 0]))
    return float(angles.max() - angles.min()) if len(p) else 0.0


def _solve_rows(statics, psi_deg, M, load, result, mus) -> list[dict]:
    psi = math.radians(psi_deg)
    rows = []
    free = statics.solve([M - 1], [0.0], warm_start=result, tip_force_W=load)
    free_pull = -base_push_N(statics, free, load)
    for mu in mus:
        model = FrictionModel((mu,), slip_m=SLIP_PER_SEGMENT * SEGMENT_M)
        for direction, step, sign in (("pull", -1, 1.0), ("pay_out", +1, -1.0)):
            moved = require_shape(friction_substep(statics, model, result, [M + step], [0.0],
                                                   tip_force_W=load),
                                  f"capstan friction solve, {direction} at {psi_deg}°")
            ratio = -base_push_N(statics, moved, load) / free_pull
            exact = math.exp(sign * mu * psi)
            rows.append({"name": f"capstan_solve_{direction}_mu{mu:g}_phi{psi_deg}",
                         "mu": mu, "phi_deg": psi_deg, "direction": direction,
                         "force_ratio": ratio, "exact": exact,
                         "relative_error": abs(ratio - exact) / exact,
                         "within_tolerance": bool(abs(ratio - exact)
                                                  <= CAPSTAN_TOLERANCE * exact),
                         "reference": f"capstan equation e^({'+' if sign > 0 else '-'}mu phi)"})
    return rows
