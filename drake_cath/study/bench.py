"""`drake-cath bench study`: the one-axis grid (a, b, α each ±15 in 2.5 steps: 37 points),
run in this process (`--workers 1`) and on the local process pool, end to end.

Every run starts cold (the serial run loads its world in-process; the pool loads it in the
parent and forks the workers from there, or with 'spawn' each worker loads its own), so the
ratio includes the pool's start-up. The plans:
- fast path: the guided LCCA plan of the default scenario, planned first (not timed), the
  study's real workload; or the plan in $DRAKE_CATH_STUDY_BENCH_PLAN (with
  $DRAKE_CATH_STUDY_BENCH_SCENARIO);
- SNOPT (the reference solver, ~0.1-0.5 s a solve, too slow for the whole LCCA plan on 37
  points): a fixed control sequence, both tools advanced 3 segments a step up the
  descending aorta into the arch, in contact.
With the fast path a spawned worker's start-up (~3-4 s to import Drake and load the
anatomy) is a large share of the grid: `pool_spawn_s` shows what the fork saves.
"""

import os
import statistics
import tempfile
import time
from pathlib import Path

from drake_cath.core.paths import REPO_DIR
from drake_cath.planning.run import plan_scenario
from drake_cath.planning.scenario import load_scenario
from drake_cath.study import execution as study_exec
from drake_cath.study.grid import GridSpec, grid_points
from drake_cath.study.replay import plan_from_controls

REPO = REPO_DIR
SCENARIO = REPO / "models" / "scenarios" / "lcca_default.yaml"
# Steps of the SNOPT bench plan: V(0) of the scenario, then both tools 3 segments further
# each step (the guided LCCA plan's first 14 steps, and 2 more). Replayed with SNOPT the
# nominal point enters the LSA at step 12 (the plan passes it closely), so points run <= 13.
STEPS = 16


def bench_plan(folder: Path):
    scenario = load_scenario(SCENARIO)
    m0 = scenario.initial_segments()
    segments = [[m + 3 * k for m in m0] for k in range(STEPS)]
    rotations = [[0.0] * len(m0) for _ in range(STEPS)]
    path = folder / "bench_plan.json"
    plan_from_controls(scenario, segments, rotations, path)
    return SCENARIO, path


def lcca_plan(folder: Path):
    outcome = plan_scenario(load_scenario(SCENARIO))
    return SCENARIO, Path(outcome.plan.write(folder / "lcca_plan.json"))


def run(args) -> dict:
    workers = max(2, os.cpu_count() or 2)
    spec = GridSpec()
    spec.joint.pairs = []
    points = grid_points(spec)
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        if os.environ.get("DRAKE_CATH_STUDY_BENCH_PLAN"):
            fast = (Path(os.environ.get("DRAKE_CATH_STUDY_BENCH_SCENARIO", SCENARIO)),
                    Path(os.environ["DRAKE_CATH_STUDY_BENCH_PLAN"]))
        else:
            fast = lcca_plan(Path(tmp))
        for solver, (scenario, plan) in (("snopt", bench_plan(Path(tmp))), ("fast", fast)):
            out[f"one_axis_grid_{solver}"] = _serial_vs_pool(
                study_exec.WorldSource(str(scenario), str(plan), spec.frame, solver), points,
                workers)
    return out


def _serial_vs_pool(source, points, workers: int) -> dict:
    runs = {"serial": None, "pool": None}
    if source.solver == "fast":
        runs["pool_spawn"] = "spawn"
    times, rows = {}, {}
    for name in runs:
        study_exec._WORLD, study_exec._WORLD_KEY = None, None  # cold, like a fresh command
        collected = {}
        start = time.perf_counter()
        if name == "serial":
            study_exec.run_serial(source, points, lambda p, r: collected.__setitem__(p, r))
        else:
            study_exec.run_pool(source, points, workers,
                                lambda p, r: collected.__setitem__(p, r), context=runs[name])
        times[name] = time.perf_counter() - start
        rows[name] = collected
    same = all(rows["serial"][p]["success"] == rows[name][p]["success"]
               and rows["serial"][p]["tip_error_mm"] == rows[name][p]["tip_error_mm"]
               for p in points for name in runs)
    per_point = [r["seconds"] for r in rows["serial"].values()]
    out = {"points": len(points), "plan_steps": len(rows["serial"][points[0]]["tips_mm"]),
           "workers": workers, "start_method": study_exec.default_context(),
           "serial_s": round(times["serial"], 3), "pool_s": round(times["pool"], 3),
           "ratio": round(times["serial"] / times["pool"], 3)}
    if "pool_spawn" in times:
        out["pool_spawn_s"] = round(times["pool_spawn"], 3)
        out["ratio_spawn"] = round(times["serial"] / times["pool_spawn"], 3)
    return {**out, "median_point_s": round(statistics.median(per_point), 3),
            "identical_results": same, "load_average": round(os.getloadavg()[0], 2),
            "successes": sum(r["success"] for r in rows["serial"].values())}
