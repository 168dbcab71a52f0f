"""`drake-cath bench study`: the one-axis grid (a, b, α each ±15 in 2.5 steps: 37 points),
run in this process (`--workers 1`) and on the local process pool, end to end.

Both runs start cold (the serial run loads its world in-process, the pool's workers load
theirs), so the ratio includes the pool's start-up. The plan is a fixed control sequence
on the default LCCA scenario (both tools advanced together into the arch, in contact), or
the plan in $DRAKE_CATH_STUDY_BENCH_PLAN (with $DRAKE_CATH_STUDY_BENCH_SCENARIO).
Each figure is one run, with SNOPT (the reference solver, ~0.1-0.5 s a step) and with the
fast path (a few ms a step, where the pool's start-up, ~3-4 s per worker to import Drake and
load the anatomy, dominates a 37-point grid).
"""

import os
import statistics
import tempfile
import time
from pathlib import Path

from drake_cath.study_grid import GridSpec, grid_points

REPO = Path(__file__).resolve().parents[1]
SCENARIO = REPO / "models" / "scenarios" / "lcca_default.yaml"
# Steps of the bench plan: V(0) of the scenario, then both tools 3 segments further each.
STEPS = 8


def bench_plan(folder: Path):
    from drake_cath.scenario import load_scenario
    from drake_cath.study_replay import plan_from_controls
    scenario = load_scenario(SCENARIO)
    m0 = scenario.initial_segments()
    segments = [[m + 3 * k for m in m0] for k in range(STEPS)]
    rotations = [[0.0] * len(m0) for _ in range(STEPS)]
    path = folder / "bench_plan.json"
    plan_from_controls(scenario, segments, rotations, path)
    return SCENARIO, path


def run(args) -> dict:
    from drake_cath import study_exec
    workers = max(2, os.cpu_count() or 2)
    with tempfile.TemporaryDirectory() as tmp:
        if os.environ.get("DRAKE_CATH_STUDY_BENCH_PLAN"):
            scenario = Path(os.environ.get("DRAKE_CATH_STUDY_BENCH_SCENARIO", SCENARIO))
            plan = Path(os.environ["DRAKE_CATH_STUDY_BENCH_PLAN"])
        else:
            scenario, plan = bench_plan(Path(tmp))
        spec = GridSpec()
        spec.joint.pairs = []
        points = grid_points(spec)
        return {f"one_axis_grid_{solver}": _serial_vs_pool(
            study_exec.WorldSource(str(scenario), str(plan), spec.frame, solver), points,
            workers) for solver in ("snopt", "fast")}


def _serial_vs_pool(source, points, workers: int) -> dict:
    from drake_cath import study_exec
    times, rows = {}, {}
    for name in ("serial", "pool"):
        study_exec._WORLD, study_exec._WORLD_KEY = None, None  # cold, like a fresh command
        collected = {}
        start = time.perf_counter()
        if name == "serial":
            study_exec.run_serial(source, points, lambda p, r: collected.__setitem__(p, r))
        else:
            study_exec.run_pool(source, points, workers,
                                lambda p, r: collected.__setitem__(p, r))
        times[name] = time.perf_counter() - start
        rows[name] = collected
    same = all(rows["serial"][p]["success"] == rows["pool"][p]["success"]
               and rows["serial"][p]["tip_error_mm"] == rows["pool"][p]["tip_error_mm"]
               for p in points)
    per_point = [r["seconds"] for r in rows["serial"].values()]
    return {"points": len(points), "plan_steps": len(rows["serial"][points[0]]["tips_mm"]),
            "workers": workers, "serial_s": round(times["serial"], 3),
            "pool_s": round(times["pool"], 3),
            "ratio": round(times["serial"] / times["pool"], 3),
            "median_point_s": round(statistics.median(per_point), 3),
            "identical_results": same, "load_average": round(os.getloadavg()[0], 2),
            "successes": sum(r["success"] for r in rows["serial"].values())}
