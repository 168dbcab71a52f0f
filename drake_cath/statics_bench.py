"""`drake-cath bench statics`: median ms per equilibrium solve in the torus tube.

For M = 40 and 80: a cold solve (from the rest shape) and a quasi-static insertion (one
segment per step, each warm-started from the last), per solver, in one run. SNOPT is the
baseline: `ratio` = snopt_ms / <solver>_ms, so > 1 means faster than SNOPT.
"""

import statistics
import time

from drake_cath.errors import DrakeCathError
from drake_cath.validation import torus_tube_case

SEGMENT_COUNTS = (40, 80)
INSERTION_STEPS = 10
SOLVERS = ("snopt", "ipopt")


def _timed(fn):
    start = time.perf_counter()
    result = fn()
    if not result.success:
        raise DrakeCathError(f"benchmark solve failed: {result.status}")
    return result, 1e3 * (time.perf_counter() - start)


def measure(solver: str, M: int, repeats: int, approach) -> dict:
    statics, theta = torus_tube_case(solver)
    cold = [_timed(lambda: statics.solve([M], [theta]))[1] for _ in range(repeats)]
    steps = []
    result = approach
    for m in range(M - INSERTION_STEPS + 1, M + 1):
        result, ms = _timed(lambda: statics.solve([m], [theta], warm_start=result))
        steps.append(ms)
    return {"cold_ms": statistics.median(cold), "insertion_step_ms": statistics.median(steps),
            "energy_J": result.energy_J, "contacts": int(len(result.contact_nodes))}


def approach_shapes():
    """The quasi-static SNOPT shape INSERTION_STEPS short of each M, shared by all solvers."""
    statics, theta = torus_tube_case("snopt")
    shapes, result = {}, None
    for m in range(1, max(SEGMENT_COUNTS) + 1):
        result = statics.solve([m], [theta], warm_start=result)
        if m + INSERTION_STEPS in SEGMENT_COUNTS:
            shapes[m + INSERTION_STEPS] = result
    return shapes


def run(args) -> dict:
    repeats = max(1, getattr(args, "repeats", 5))
    shapes = approach_shapes()
    report = {}
    for M in SEGMENT_COUNTS:
        rows = {}
        for solver in SOLVERS:
            # IPOPT is an order of magnitude slower here; a single cold run keeps the bench short.
            rows[solver] = measure(solver, M, repeats if solver == "snopt" else 1, shapes[M])
        base = rows["snopt"]
        for kind in ("cold_ms", "insertion_step_ms"):
            entry = {f"{s}_ms": rows[s][kind] for s in SOLVERS}
            entry.update({f"ratio_{s}": base[kind] / rows[s][kind] for s in SOLVERS[1:]})
            entry["ratio"] = entry[f"ratio_{SOLVERS[1]}"]
            report[f"torus_M{M}_{kind.removesuffix('_ms')}"] = entry
        report[f"torus_M{M}_energy_J"] = {s: rows[s]["energy_J"] for s in SOLVERS}
    return report
