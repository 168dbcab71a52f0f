"""`drake-cath bench plan`: the LCCA scenario planned in paper mode and in guided mode, with
SNOPT and, where it exists, the fast solver. Planning time, explored configurations and
success per case, and ratios to the baseline (paper mode, SNOPT) measured in the same run.

Each case is planned after an untimed warm-up, and the median of its runs taken. A SNOPT
plan takes minutes (each explored configuration is a statics solve), so it is planned once;
a fast plan takes seconds and is planned `--repeats` times (5 by default). A seeded
paper-mode run and a guided run are deterministic, so repeats only measure time.
"""

import statistics


from drake_cath.core.paths import SCENARIOS_DIR
from drake_cath.planning.run import plan_scenario
from drake_cath.planning.scenario import load_scenario, with_overrides
from drake_cath.planning.setup import load_scenario_anatomy

# The paper explored 100 configurations; the guided mode uses the scenario's budget.
PAPER_BUDGET = 100
SCENARIO = SCENARIOS_DIR / "lcca_default.yaml"


def run(args) -> dict:
    scenario = load_scenario(getattr(args, "scenario", None) or SCENARIO)
    fast_repeats = max(1, int(getattr(args, "repeats", 5) or 1))
    anatomy = load_scenario_anatomy(scenario)
    solvers = ["snopt", "fast"]
    cases = {}
    for solver in solvers:  # warm-up: compiled kernels, caches (geodesic field, SDF)
        plan_scenario(with_overrides(scenario, mode="guided", solver=solver, max_explored=2),
                      anatomy)
    for mode in ("paper", "guided"):
        for solver in solvers:
            # Planning time is what is measured: the scenario's verification is left out.
            s = with_overrides(scenario, mode=mode, solver=solver, verify_with="none",
                               max_explored=PAPER_BUDGET if mode == "paper" else None)
            repeats = fast_repeats if solver == "fast" else 1
            times, outcome = [], None
            for _ in range(repeats):
                outcome = plan_scenario(s, anatomy)
                times.append(outcome.result.planning_s)
            r = outcome.result
            cases[f"{mode}_{solver}"] = {
                "planning_s": statistics.median(times), "explored": r.explored,
                "reached": r.reached, "tip_error_mm": outcome.plan.result["tip_error_mm"],
                "plan_steps": len(outcome.plan.steps), "repeats": repeats,
                "planning_s_range": [min(times), max(times)]}
    base = cases["paper_snopt"]["planning_s"]
    for name, row in cases.items():
        row["ratio"] = row["planning_s"] / base if base > 0 else float("nan")
    cases["guided_fast"]["ratio_to_guided_snopt"] = (
        cases["guided_fast"]["planning_s"] / cases["guided_snopt"]["planning_s"])
    out = {"scenario": scenario.name, "baseline": "paper_snopt", **cases}
    return out
