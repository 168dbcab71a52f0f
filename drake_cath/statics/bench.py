"""`drake-cath bench statics`: SNOPT vs the fast path (and IPOPT in the torus), per solve.

Two lumens: the torus tube of the statics issue (centreline radius 40 mm, lumen radius
12 mm, pre-bend toward the inside of the curve) and the default arch
(models/anatomy/arch_type1.yaml, the guidewire from the anatomy's start pose). In each:

- cold: a solve at M = 40 and 80 with no warm start (median of `--repeats` runs). Where
  the rest shape crosses the wall the fast path makes it as a quasi-static insertion and
  SNOPT solves from the rest shape, so they may find different equilibria: the row gives
  both energies, a `note`, and the fast SQP from SNOPT's own start (`fast_from_rest_*`);
- warm insertion: the quasi-static insertion M = 40 -> 80, one segment per step, each
  solver warm-started from its own previous shape; the row for M is the median over the
  INSERTION_WINDOW steps ending at M (M = 40: the first steps of the sequence);
- warm rotation: 5° per step from the inserted shape at M (ROTATION_STEPS[M] steps), the
  median per step.

Both sequences start from the same shape at M = 39 (a quasi-static insertion from M = 1
with the fast path, given as a bare γ). Every step of both sequences is also compared:
energy, node positions, wall violation and contact set (`agreement`). SNOPT is the
baseline: `ratio` = snopt_ms / fast_ms (> 1: the fast path is faster), from wall-clock
time; `cpu_ratio` is the same from this process's CPU time, which the other jobs on a
shared machine inflate less.
"""

import math
import statistics
import time

import numpy as np

from drake_cath.anatomy.anatomy import load_anatomy
from drake_cath.core.errors import DrakeCathError
from drake_cath.core.paths import ANATOMY_DIR
from drake_cath.core.tools import load_tool
from drake_cath.statics.telescoping import TelescopingStatics
from drake_cath.statics.validation import torus_tube_case

SEGMENT_COUNTS = (40, 80)
INSERTION_WINDOW = 10
ROTATION_STEP_RAD = math.radians(5.0)
ROTATION_STEPS = {40: 6, 80: 18}
IPOPT_INSERTION_STEPS = 3  # IPOPT is an order of magnitude slower: a short look only
DEFAULT_ARCH = ANATOMY_DIR / "arch_type1.yaml"
GUIDEWIRE = "radifocus_glidewire_035"


def torus_case(solver: str):
    return torus_tube_case(solver)


def arch_case(solver: str):
    anatomy = load_anatomy(DEFAULT_ARCH)
    statics = TelescopingStatics([load_tool(GUIDEWIRE)], 1.25e-3, anatomy.p_WB, anatomy.R_WB,
                                 anatomy.lumen, solver=solver)
    return statics, 0.0


CASES = {"torus": torus_case, "arch": arch_case}


class Timing(float):
    """Wall-clock ms, with the process CPU ms beside it (the 2 cores here are shared, so
    wall time includes waiting for a core)."""

    def __new__(cls, wall_ms, cpu_ms):
        out = super().__new__(cls, wall_ms)
        out.cpu_ms = cpu_ms
        return out


def _timed_solve(statics, M, theta, warm_start=None):
    start, cpu = time.perf_counter(), time.process_time()
    result = statics.solve([M], [theta], warm_start=warm_start)
    ms = Timing(1e3 * (time.perf_counter() - start), 1e3 * (time.process_time() - cpu))
    if not result.success:
        raise DrakeCathError(f"benchmark solve failed ({statics.solver_name}, M={M}, "
                             f"θ={math.degrees(theta):.1f}°): {result.status}")
    return result, ms


def run_sequence(statics, configurations, start):
    """[(result, ms)] along [(M, θ)], each step warm-started from the last."""
    out, previous = [], start
    for M, theta in configurations:
        previous, ms = _timed_solve(statics, M, theta, previous)
        out.append((previous, ms))
    return out


def compare_sequences(reference, candidate) -> dict:
    """Worst differences between two sequences of results, step by step."""
    energy, nodes, violation, mismatched = 0.0, 0.0, 0.0, []
    for (a, _), (b, _) in zip(reference, candidate):
        energy = max(energy, abs(a.energy_J - b.energy_J) / max(abs(a.energy_J), 1e-300))
        nodes = max(nodes, float(np.max(np.abs(a.p_W - b.p_W))))
        violation = max(violation, a.max_violation_m, b.max_violation_m)
        if set(a.contact_nodes.tolist()) != set(b.contact_nodes.tolist()):
            mismatched.append(int(a.segments[0]))
    return {"steps": len(reference), "max_energy_rel": energy, "max_node_mm": 1e3 * nodes,
            "max_violation_m": violation, "contact_set_mismatches": len(mismatched),
            "fallbacks": sum(r.solver != "fast" for r, _ in candidate),
            "contacts_range": [min(len(r.contact_nodes) for r, _ in reference),
                               max(len(r.contact_nodes) for r, _ in reference)]}


def approach_shape(case: str, M: int) -> np.ndarray:
    """γ of the quasi-static insertion from M = 1 to M (fast path)."""
    statics, theta = CASES[case]("fast")
    result = None
    for m in range(1, M + 1):
        result, _ = _timed_solve(statics, m, theta, result)
    return result.gamma.copy()


def _median(times) -> Timing:
    times = list(times)
    return Timing(statistics.median(times), statistics.median(t.cpu_ms for t in times))


def _row(snopt_ms: Timing, fast_ms: Timing, contacts, **extra) -> dict:
    row = {"snopt_ms": float(snopt_ms), "fast_ms": float(fast_ms),
           "ratio": snopt_ms / fast_ms, "contacts": contacts,
           "snopt_cpu_ms": snopt_ms.cpu_ms, "fast_cpu_ms": fast_ms.cpu_ms,
           "cpu_ratio": snopt_ms.cpu_ms / fast_ms.cpu_ms}
    row.update(extra)
    return row


def _cold_comparison(solvers, M: int, results) -> dict:
    """What the two cold solves found. Where the rest shape crosses the wall the fast path
    inserts the tool quasi-statically, while SNOPT solves from the rest shape: they can end
    in different equilibria, and then the cold ratio compares two different answers. The
    fast SQP from the same rest shape as SNOPT (once) is the like-for-like solve."""
    fast, snopt = results["fast"], results["snopt"]
    statics, theta = solvers["fast"]
    from_rest, ms = _timed_solve(statics, M, theta,
                                 statics.problem([M], [theta]).gamma_rest.copy())
    rel = abs(fast.energy_J - snopt.energy_J) / abs(snopt.energy_J)
    same = rel <= 1e-8 and set(fast.contact_nodes.tolist()) == set(snopt.contact_nodes.tolist())
    inserted = "cold: inserted" in fast.status
    if same:
        note = "same equilibrium"
    else:
        note = (f"different equilibria: fast = the quasi-static insertion's "
                f"({fast.energy_J:.4g} J), snopt = its solve from the rest shape, which "
                f"crosses the wall ({snopt.energy_J:.4g} J): the ratio compares two answers"
                if inserted else "different equilibria from the same rest shape")
    return {"energy_rel_diff": rel, "fast_energy_J": fast.energy_J,
            "snopt_energy_J": snopt.energy_J, "snopt_contacts": len(snopt.contact_nodes),
            "fast_cold_path": fast.status.split("(cold: ")[-1].rstrip(")") if inserted
            else "direct", "note": note,
            "fast_from_rest_ms": float(ms), "fast_from_rest_solver": from_rest.solver,
            "fast_from_rest_energy_J": from_rest.energy_J,
            "fast_from_rest_vs_snopt_energy_rel": abs(from_rest.energy_J - snopt.energy_J)
            / abs(snopt.energy_J)}


def bench_case(case: str, repeats: int) -> tuple[dict, dict]:
    rows, agreement = {}, {}
    start = approach_shape(case, SEGMENT_COUNTS[0] - 1)
    solvers = {name: CASES[case](name) for name in ("snopt", "fast")}
    theta0 = solvers["snopt"][1]
    insertion = [(m, theta0) for m in range(SEGMENT_COUNTS[0], SEGMENT_COUNTS[-1] + 1)]
    runs = {name: run_sequence(s, insertion, start) for name, (s, _) in solvers.items()}
    agreement["insertion"] = compare_sequences(runs["snopt"], runs["fast"])
    rotation_runs = {}
    for M in SEGMENT_COUNTS:
        index = M - SEGMENT_COUNTS[0]
        rotation = [(M, theta0 + k * ROTATION_STEP_RAD) for k in range(1, ROTATION_STEPS[M] + 1)]
        rotation_runs[M] = {name: run_sequence(s, rotation, runs[name][index][0])
                            for name, (s, _) in solvers.items()}
        agreement[f"rotation_M{M}"] = compare_sequences(rotation_runs[M]["snopt"],
                                                        rotation_runs[M]["fast"])
    for M in SEGMENT_COUNTS:
        cold = {name: [] for name in solvers}
        results = {}
        for name, (s, theta) in solvers.items():
            for _ in range(repeats):
                results[name], ms = _timed_solve(s, M, theta)
                cold[name].append(ms)
        rows[f"{case}_M{M}_cold"] = _row(
            _median(cold["snopt"]), _median(cold["fast"]),
            len(results["fast"].contact_nodes), **_cold_comparison(solvers, M, results))
        index = M - SEGMENT_COUNTS[0]
        window = slice(max(0, index - INSERTION_WINDOW + 1), index + 1) if index else \
            slice(0, INSERTION_WINDOW)
        rows[f"{case}_M{M}_warm_insertion"] = _row(
            _median(ms for _, ms in runs["snopt"][window]),
            _median(ms for _, ms in runs["fast"][window]),
            len(runs["fast"][index][0].contact_nodes))
        rows[f"{case}_M{M}_warm_rotation"] = _row(
            _median(ms for _, ms in rotation_runs[M]["snopt"]),
            _median(ms for _, ms in rotation_runs[M]["fast"]),
            max(len(r.contact_nodes) for r, _ in rotation_runs[M]["fast"]))
        if case == "torus":
            ipopt, theta = torus_case("ipopt")
            rows[f"{case}_M{M}_cold"]["ipopt_ms"] = float(_timed_solve(ipopt, M, theta)[1])
            steps = run_sequence(ipopt, insertion[index + 1 - IPOPT_INSERTION_STEPS:index + 1]
                                 if index else insertion[:IPOPT_INSERTION_STEPS],
                                 runs["snopt"][index - IPOPT_INSERTION_STEPS][0]
                                 if index else start)
            rows[f"{case}_M{M}_warm_insertion"]["ipopt_ms"] = float(statistics.median(
                ms for _, ms in steps))
    return rows, agreement


def run(args) -> dict:
    repeats = max(1, getattr(args, "repeats", 5))
    report, agreement = {}, {}
    for case in CASES:
        rows, agreement[case] = bench_case(case, repeats)
        report.update(rows)
    report["agreement"] = agreement
    return report
