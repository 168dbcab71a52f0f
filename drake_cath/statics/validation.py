"""`drake-cath validate`: the statics against exact results.

- Horizontal cantilevers under self-weight (β = qL³/EI) and an end load (α = PL²/EI) at
  N = 10, 20, 40 segments, against the inextensible elastica (drake_cath.statics.elastica:
  scipy solve_bvp at 1e-10, computed here at run time; `--reference PATH` reads another table).
- An unloaded pre-bent tool: an exact circular arc.
- Two aligned planar pre-curved tools overlapping: an arc of κ = Σ EI_j κ_j / Σ EI_j, and
  telescoped (inner tool extended): two tangent arcs.
- The capstan (drake_cath.statics.capstan): a wire wrapped over a post and pulled, its
  friction-bounded pull over the frictionless one against e^{μφ} (solved by the fast SQP),
  and the base's pull and pay-out with friction in the shapes against e^{±μφ}.
"""

import argparse
import json
import math
from pathlib import Path

import numpy as np

from drake_cath.core.errors import DrakeCathError
from drake_cath.core.lumen import TorusLumen
from drake_cath.core.tools import Material, TipSection, ToolSpec, load_tool
from drake_cath.core.units import MM
from drake_cath.statics.capstan import CAPSTAN_TOLERANCE, WIRE_EI_NM2, capstan_validation
from drake_cath.statics.elastica import cantilever_references
from drake_cath.statics.telescoping import TelescopingStatics

GRAVITY = 9.81
CANTILEVER_LOADS = {"udl": (1, 5, 10, 20), "end": (1, 2, 5, 10)}
SEGMENT_COUNTS = (10, 20, 40)
ELASTICA_REFERENCE = "elastica (solve_bvp 1e-10)"


def load_reference(path=None) -> tuple[dict, str]:
    """({(case, load): row}, label): the elastica computed here, or the JSON list of rows
    (each with case, load and tip_deflection_over_L) at `path`."""
    if path is None:
        rows = [r.as_row() for case, loads in CANTILEVER_LOADS.items()
                for r in cantilever_references(case, loads)]
        label = ELASTICA_REFERENCE
    else:
        path = Path(path)
        if not path.is_file():
            raise DrakeCathError(f"reference results not found at {path}")
        rows, label = json.loads(path.read_text()), path.name
    return {(r["case"], float(r["load"])): r for r in rows}, label


def synthetic_tool(EI: float, mass_per_length: float = 0.0, bend_deg: float = 0.0,
                   length: float = 1.0, name: str = "validation") -> ToolSpec:
    """A uniform tool of bending stiffness EI (N·m²) and mass per length (kg/m), optionally
    pre-curved by bend_deg over its whole length."""
    diameter_mm = 1.0
    area = math.pi * (diameter_mm * MM) ** 2 / 4
    return ToolSpec(
        name=name, outer_diameter_mm=diameter_mm, length_mm=length / MM, travel_mm=length / MM,
        material=Material(youngs_modulus_GPa=1.0, poisson_ratio=0.3,
                          density_g_cm3=mass_per_length / area / 1e3),
        bending_stiffness_Nmm2=EI * 1e6,
        tip_sections=[TipSection(length_mm=length / MM, bend_angle_deg=bend_deg)])


# Horizontal base along world +x, bend reference (and gravity) along -z.
BASE_R_WB = np.column_stack([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])


def cantilever_tip_deflection(case: str, load: float, N: int, solver: str = "snopt") -> float:
    L, EI = 1.0, 1.0
    if case == "udl":
        tool = synthetic_tool(EI, mass_per_length=load * EI / L**3 / GRAVITY)
        statics = TelescopingStatics([tool], L / N, np.zeros(3), BASE_R_WB,
                                     gravity_W=(0, 0, -GRAVITY), solver=solver)
        tip_force = None
    else:
        statics = TelescopingStatics([synthetic_tool(EI)], L / N, np.zeros(3), BASE_R_WB,
                                     gravity_W=(0, 0, 0), solver=solver)
        tip_force = np.array([0.0, 0.0, -load * EI / L**2])
    # Load in increments, each warm-started from the last: large deflections from a
    # straight guess are where a local solver can stall.
    result = None
    for fraction in np.linspace(0.25, 1.0, 4):
        if case == "udl":
            statics.gravity_W = np.array([0, 0, -GRAVITY * fraction])
            force = None
        else:
            force = tip_force * fraction
        result = statics.solve([N], [0.0], warm_start=result, tip_force_W=force)
        if not result.success:
            raise DrakeCathError(f"validation solve failed ({case} {load}, N={N}): "
                                 f"{result.status}")
    return -result.p_tip_W[2] / L


def arc_tip(kappa: float, length: float) -> np.ndarray:
    """Tip of a planar arc starting at the origin along +z, bending toward +x (base frame)."""
    if abs(kappa) < 1e-12:
        return np.array([0.0, 0.0, length])
    return np.array([(1 - math.cos(kappa * length)) / kappa, 0.0, math.sin(kappa * length) / kappa])


def exact_cases(solver: str = "snopt") -> list[dict]:
    cases = []
    R = np.eye(3)
    # An unloaded pre-bent tool: 90° over 50 mm.
    L, N = 0.05, 40
    tool = synthetic_tool(2e-3, bend_deg=90.0, length=L)
    statics = TelescopingStatics([tool], L / N, np.zeros(3), R, gravity_W=(0, 0, 0),
                                 solver=solver)
    tip = statics.solve([N], [0.0]).p_tip_W
    exact = arc_tip(math.pi / 2 / L, L)
    cases.append(_exact_row("prebent_arc", N, tip, exact, L))
    # Two aligned pre-curved tools, same length: one arc of the stiffness-weighted curvature.
    EI1, EI2, k1, k2 = 2e-3, 5e-4, 60.0, -20.0
    t1 = synthetic_tool(EI1, bend_deg=math.degrees(k1 * L), length=L, name="inner")
    t2 = synthetic_tool(EI2, bend_deg=math.degrees(k2 * L), length=L, name="outer")
    statics = TelescopingStatics([t1, t2], L / N, np.zeros(3), R, gravity_W=(0, 0, 0),
                                 solver=solver)
    tip = statics.solve([N, N], [0.0, 0.0]).p_tip_W
    kappa = (EI1 * k1 + EI2 * k2) / (EI1 + EI2)
    cases.append(_exact_row("overlap_arc", N, tip, arc_tip(kappa, L), L))
    # Telescoped: the outer tool covers the first N2 segments; beyond it the inner tool alone.
    N2 = 24
    L2 = L * N2 / N
    t2_short = synthetic_tool(EI2, bend_deg=math.degrees(k2 * L2), length=L2, name="outer")
    statics = TelescopingStatics([t1, t2_short], L / N, np.zeros(3), R, gravity_W=(0, 0, 0),
                                 solver=solver)
    tip = statics.solve([N, N2], [0.0, 0.0]).p_tip_W
    cases.append(_exact_row("telescoped_arcs", N, tip,
                            _two_arcs_tip(kappa, L2, k1, L - L2), L))
    return cases


def _two_arcs_tip(k_a, L_a, k_b, L_b) -> np.ndarray:
    p_a = arc_tip(k_a, L_a)
    phi = k_a * L_a  # tangent turned toward +x about +y
    R = np.array([[math.cos(phi), 0, math.sin(phi)], [0, 1, 0], [-math.sin(phi), 0, math.cos(phi)]])
    return p_a + R @ arc_tip(k_b, L_b)


def _exact_row(name, N, tip, exact, L) -> dict:
    return {"name": name, "N": N, "tip_error_over_L": float(np.linalg.norm(tip - exact) / L),
            "reference": "exact arc"}


def run_validation(reference_path=None, solver: str = "snopt") -> dict:
    reference, label = load_reference(reference_path)
    cases, orders = [], []
    for case, loads in CANTILEVER_LOADS.items():
        for load in loads:
            if (case, float(load)) not in reference:
                raise DrakeCathError(f"the reference has no {case} case at load {load:g}")
            ref = reference[(case, float(load))]["tip_deflection_over_L"]
            errors = []
            for N in SEGMENT_COUNTS:
                error = abs(cantilever_tip_deflection(case, load, N, solver) - ref)
                errors.append(error)
                symbol = "beta" if case == "udl" else "alpha"
                cases.append({"name": f"{'self_weight' if case == 'udl' else 'end_load'}_"
                                      f"{symbol}{load:g}", "N": N,
                              "tip_error_over_L": error, "reference": label})
            slope = np.polyfit(np.log(SEGMENT_COUNTS), np.log(errors), 1)[0]
            orders.append(-slope)
    cases.extend(exact_cases(solver))
    bound, solved = capstan_validation(synthetic_tool(WIRE_EI_NM2, length=0.06,
                                                      name="capstan_wire"))
    return {"cases": cases, "convergence_order": float(min(orders)),
            "capstan": {"tolerance": CAPSTAN_TOLERANCE, "solver": "fast", "cases": bound,
                        "friction_solve": solved}}


def register(subparsers):
    p = subparsers.add_parser("validate", help="check the statics against exact results")
    p.add_argument("--json", action="store_true")
    p.add_argument("--reference", metavar="PATH",
                   help="a JSON list of {case, load, tip_deflection_over_L} rows to compare "
                        "against instead of the elastica computed here")
    p.add_argument("--solver", choices=["snopt", "ipopt"], default="snopt")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    report = run_validation(args.reference, args.solver)
    if args.json:
        print(json.dumps(report, indent=1))
        return 0
    print(f"{'case':28s} {'N':>4s} {'tip error / L':>14s}  reference")
    for row in report["cases"]:
        print(f"{row['name']:28s} {row['N']:4d} {row['tip_error_over_L']:14.3e}  "
              f"{row['reference']}")
    print(f"observed convergence order (worst case): {report['convergence_order']:.3f}")
    print(f"{'capstan case':34s} {'ratio':>8s} {'e^(mu phi)':>10s} {'rel. error':>10s}")
    for row in report["capstan"]["cases"] + report["capstan"]["friction_solve"]:
        print(f"{row['name']:34s} {row['force_ratio']:8.5f} {row['exact']:10.5f} "
              f"{row['relative_error']:10.2e}")
    return 0


# The contact benchmark of the statics issue: the paper's guidewire pushed into a curved
# tube (torus lumen, centreline radius 40 mm, lumen radius 12 mm), entering tangent to the
# centreline with its pre-bend toward the inside of the curve.
TORUS_BEND_RADIUS_M = 0.040
TORUS_LUMEN_RADIUS_M = 0.012
TORUS_SEGMENT_LENGTH_M = 1.25 * MM


def torus_tube_case(solver: str = "snopt", tool_name: str = "radifocus_glidewire_035"):
    """(statics, rotation_rad) for the torus contact case; the base sits on the centreline
    at +x, inserting along +y, bend reference +x (outward), so rotation π bends inward."""
    lumen = TorusLumen(TORUS_BEND_RADIUS_M, TORUS_LUMEN_RADIUS_M)
    R_WB = np.column_stack([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    statics = TelescopingStatics([load_tool(tool_name)], TORUS_SEGMENT_LENGTH_M,
                                 [TORUS_BEND_RADIUS_M, 0, 0], R_WB, lumen, solver=solver)
    return statics, math.pi


def torus_centreline_guess(num_segments: int,
                           segment_length_m: float = TORUS_SEGMENT_LENGTH_M) -> np.ndarray:
    """γ that follows the torus centreline from the base: a start for long insertions."""
    return np.tile([0.0, -segment_length_m / TORUS_BEND_RADIUS_M, 0.0], (num_segments, 1))
