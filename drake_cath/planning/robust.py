"""Robust-plan mode: plan against a set of sampled anatomy perturbations at once.

A plan is open-loop: the same control sequence runs whatever the vessels did. So a node of
the tree is kept only if its control sequence (the tree path to it, each edge a quasi-static
move) is feasible in the nominal anatomy AND in every sampled perturbed anatomy: DIR_KIN
runs each configuration in every sample, each warm-started from the parent's shape in that
same sample, and rejects the node when any sample's solve fails, enters an avoid region or
penetrates the exact wall. The goal counts as reached only when the tip is within ε of the
target in every sample; a node's distance is the worst over the samples, which is what the
paper mode's nearest-node bookkeeping and the guided mode's best-node choice then use (the
guided mode's geodesic heuristic stays the nominal one).

This wraps the planner's own modes (drake_cath.planning.rrt.PaperRRT,
drake_cath.planning.guided.GuidedSearch) without changing them: the mixin overrides only
`dir_kin`. The written plan carries the nominal tips (so its nominal replay reproduces
them) and, under `robust`, the samples and the worst tip error over them.

Samples: the grid spec's `robust.samples` ([a_mm, b_mm, alpha_deg] each), or, when that list
is empty and a nominal study exists, `adaptive_samples`: on the lateral and rotation axes,
the ends of the nominal plan's tolerance ranges (to keep them) and the first failing grid
point beyond each end (to widen them).
"""

import dataclasses
from pathlib import Path
from typing import Optional

import numpy as np

from drake_cath.planning.planner import MAX_PENETRATION_M, Node, Task

MM = 1e-3


@dataclasses.dataclass
class Sample:
    label: str
    statics: object
    task: Task


class RobustMixin:
    """Overrides DIR_KIN so a node must work in every sample (module doc)."""

    samples: list[Sample]

    def init_samples(self, samples: list[Sample]):
        self.samples = samples
        self.sample_results: dict[int, list] = {}
        self.robust_rejections: dict[str, int] = {}

    def dir_kin(self, parent: Optional[Node], segments, rotations) -> Optional[Node]:
        node = super().dir_kin(parent, segments, rotations)
        if node is None:
            return None
        segments, rotations = list(node.segments), list(node.rotations_rad)
        results, worst, reason = [], node.distance_m, ""
        for k, sample in enumerate(self.samples):
            warm = self.sample_results[parent.index][k] if parent is not None else None
            r = sample.statics.solve(segments, rotations, warm_start=warm)
            if not r.success:
                reason = f"robust: statics failed at {sample.label}"
            else:
                region = sample.task.entered_avoid(r.p_W[: max(segments) + 1])
                if region is not None:
                    reason = f"robust: entered {region} at {sample.label}"
                elif _penetration_m(sample, r) > MAX_PENETRATION_M:
                    reason = f"robust: wall penetration at {sample.label}"
            if reason:
                self.robust_rejections[sample.label] = \
                    self.robust_rejections.get(sample.label, 0) + 1
                self._undo(node, reason)
                return None
            results.append(r)
            worst = max(worst, float(np.linalg.norm(r.p_tip_W - sample.task.p_W_target)))
        self.sample_results[node.index] = results
        node.nominal_distance_m = node.distance_m
        node.distance_m = worst
        reached = worst < self.task.tolerance_m
        if self.goal is node and not reached:
            self.goal = None
        elif self.goal is None and reached:
            self.goal = node
        return node

    def _undo(self, node: Node, reason: str):
        """Takes back the node the nominal DIR_KIN just added."""
        assert self.nodes[-1] is node
        self.nodes.pop()
        if self.index_of.get(node.key) == node.index:
            del self.index_of[node.key]
        attempt = self.attempts[-1]
        attempt.accepted, attempt.reason, attempt.node = False, reason, -1
        if self.goal is node:
            self.goal = None


def _penetration_m(sample: Sample, result) -> float:
    if sample.task.exact_signed_distance is None:
        return max(0.0, result.max_violation_m)
    problem = sample.statics.problem(result.segments, result.rotations_rad)
    d = sample.task.exact_signed_distance(result.p_W[1:])
    return float(max(0.0, np.max(problem.node_radius[1:] - d)))


def adaptive_samples(rows, tolerance_mm: float, axes=("a_mm", "alpha_deg"),
                     near_miss_factor: float = 3.0) -> list[list[float]]:
    """Where the nominal plan's one-axis tolerance ranges end: each non-zero end of a range
    (to keep it) and the first failing grid point beyond each end (to widen it), if the
    nominal plan only just missed there: it stalled with the tip within near_miss_factor·ε
    of the target. A point where the tools took another branch needs another route through
    the arch, which a sample set that demands it everywhere at once rarely leaves room for
    (measured on the default arch: five samples including such points left the robust
    search stuck 21.5 mm from the goal after 75 explored configurations).

    Only the lateral and rotation axes by default. An axial shift moves the target along
    the insertion direction while an open-loop tip stays where the insertion put it in the
    world, so whatever the plan its b range spans about 2ε (ε the target tolerance):
    samples on both sides of a range that is already that wide cannot all be met."""
    from drake_cath.study_grid import AXES
    from drake_cath.study_report import axis_rows, tolerance_range

    def near_miss(row) -> bool:
        e = row["tip_error_mm"]
        return (row["failure"].startswith("stalled") and e is not None
                and e < near_miss_factor * tolerance_mm)

    samples = []
    for i, axis in enumerate(AXES):
        line = axis_rows(rows, axis)
        r = tolerance_range(rows, axis)
        if axis not in axes or len(line) < 2 or r is None:
            continue
        lo, hi = r[0], r[1]
        wanted = [v for v in (lo, hi) if abs(v) > 1e-9]
        below = [x for x in line if x[axis] < lo]
        above = [x for x in line if x[axis] > hi]
        for beyond in (below[-1:], above[:1]):
            wanted += [x[axis] for x in beyond if near_miss(x)]
        for value in sorted(wanted):
            sample = [0.0, 0.0, 0.0]
            sample[i] = float(value)
            samples.append(sample)
    return samples


@dataclasses.dataclass
class RobustOutcome:
    plan_path: Path
    reached: bool
    summary: dict


def plan_robust(scenario_path, spec, out_path, *, solver=None, nominal_plan=None,
                nominal_rows=None, progress=None) -> RobustOutcome:
    """Plans the scenario robustly to the grid spec's samples and writes the plan file."""
    from drake_cath.errors import PlanningError
    from drake_cath.planning import run as planning_run
    from drake_cath.planning.guided import GuidedSearch, build_geodesic
    from drake_cath.planning.rrt import PaperRRT
    from drake_cath.scenario import build_statics, load_scenario
    from drake_cath.study_grid import CoronalFrame
    from drake_cath.study_replay import perturbed_anatomy

    scenario = planning_run.with_overrides(
        load_scenario(scenario_path), solver=solver,
        max_explored=spec.robust.max_explored)
    anatomy, tools, statics, task, space = planning_run.prepare(scenario)
    frame = CoronalFrame.from_spec(spec.frame, anatomy.landmarks_A())
    chosen = [list(map(float, s)) for s in spec.robust.samples]
    source = "grid spec robust.samples"
    if not chosen and nominal_rows is not None:
        chosen, source = adaptive_samples(nominal_rows, task.tolerance_m / MM), \
            "ends of the nominal plan's a and α ranges and the near misses beyond them"
    if not chosen:
        raise PlanningError("robust mode has no perturbations to plan against: give "
                            "robust.samples in the grid spec (or study a nominal plan first).")
    samples, dropped = [], []
    clearance = max(t.radius_m for t in tools)
    for a, b, alpha in chosen:
        label = f"(a={a:g} mm, b={b:g} mm, α={alpha:g}°)"
        moved = perturbed_anatomy(anatomy, frame.X_AAp(a, b, alpha))
        if float(moved.exact_signed_distance(statics.p_WB[None])[0]) < clearance:
            dropped.append(label + ": start outside lumen")
            continue
        samples.append(Sample(label, build_statics(scenario, moved, tools),
                              Task.from_anatomy(moved, scenario)))
    p = scenario.planner
    common = dict(max_explored=p.max_explored, time_budget_s=p.time_budget_s, seed=p.seed,
                  progress=progress)
    if p.mode == "paper":
        planner = type("RobustPaperRRT", (RobustMixin, PaperRRT), {})(
            statics, task, space, **common)
    else:
        planner = type("RobustGuidedSearch", (RobustMixin, GuidedSearch), {})(
            statics, task, space, geodesic=build_geodesic(task, anatomy, statics, space),
            **common)
    planner.init_samples(samples)
    result = planner.plan()
    plan = planning_run.make_plan(scenario, anatomy, tools, statics, task, space, result)
    end = result.path()[-1]
    nominal_error = getattr(end, "nominal_distance_m", end.distance_m)
    summary = {"mode": f"robust {p.mode}", "samples": [s.label for s in samples],
               "samples_from": source, "dropped_samples": dropped,
               "reached": result.reached, "explored": result.explored,
               "planning_s": round(result.planning_s, 3), "stop_reason": result.stop_reason,
               "worst_tip_error_mm": round(end.distance_m / MM, 6),
               "nominal_tip_error_mm": round(nominal_error / MM, 6),
               "rejections_by_sample": planner.robust_rejections,
               "nominal_plan": str(nominal_plan) if nominal_plan else None}
    plan.result["tip_error_mm"] = round(nominal_error / MM, 6)
    plan.result["reached"] = bool(nominal_error < task.tolerance_m)
    plan.provenance["mode"] = summary["mode"]
    plan.extra["robust"] = summary
    path = plan.write(out_path)
    return RobustOutcome(Path(path), result.reached, summary)
