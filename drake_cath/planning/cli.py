"""`drake-cath plan --scenario S --out DIR` (or `--anatomy A.yaml --target LCCA`, with the
default tools, budgets and avoid regions: planning.targets): plan the tools' insertions and
rotations to the goal, and write DIR/plan.json, DIR/tree.json (the explored tree),
DIR/replay.html (Meshcat), DIR/plan.png (the paper's Fig. 4 views) and DIR/forces.png (the
push and torque per step). Exit 0 only when the goal was reached."""

import argparse
import contextlib
import json
import math
import os
import signal
import sys
from pathlib import Path
from typing import Optional

import numpy as np
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
)
from rich.table import Table

from drake_cath.actuation import cli as actuation_cli
from drake_cath.core.errors import ConfigError
from drake_cath.core.regrip import count_regrips
from drake_cath.core.tools import load_shelf
from drake_cath.core.units import MM
from drake_cath.planning import run as planning_run
from drake_cath.planning import shelf as planning_shelf
from drake_cath.planning.budget import RunControl
from drake_cath.planning.goals import DEFAULT_DEPTH_MM
from drake_cath.planning.progress_lines import PlanningLines, stream_writer, verification_line
from drake_cath.planning.scenario import (
    PLANNER_MODES,
    REFERENCE_SOLVERS,
    SOLVERS,
    Scenario,
    load_scenario,
    with_overrides,
)
from drake_cath.planning.setup import make_setup
from drake_cath.planning.targets import reach_check, target_scenario
from drake_cath.systems.cli import diagram_runner
from drake_cath.viz.figures import plot_plan
from drake_cath.viz.forces_plot import plot_forces
from drake_cath.viz.replay import write_replay

EXIT_NOT_REACHED = 1
EXIT_INTERRUPTED = 130  # 128 + SIGINT, as a shell reports it


def register(subparsers):
    p = subparsers.add_parser("plan", help="plan a contact-aware path to the target",
                              description=__doc__)
    p.add_argument("--scenario", help="scenario YAML (models/scenarios/*.yaml)")
    p.add_argument("--anatomy", help="with --target, instead of --scenario: an anatomy YAML "
                                     "with branch labels (models/anatomy/*.yaml)")
    p.add_argument("--target", help="with --anatomy: the branch to cannulate (LCCA, RCCA, LSA, "
                                    "RSA, BCA), avoiding its siblings on the way")
    p.add_argument("--depth-mm", type=float,
                   help=f"with --target: how deep into the branch the tip must be (default "
                        f"{DEFAULT_DEPTH_MM:g})")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--mode", choices=PLANNER_MODES, help="planner (default: the scenario's)")
    p.add_argument("--seed", type=int, help="random seed (default: the scenario's)")
    p.add_argument("--solver", choices=SOLVERS, help="statics solver (default: the scenario's)")
    p.add_argument("--max-explored", type=int, help="budget of explored configurations")
    p.add_argument("--time-budget", type=float, metavar="S",
                   help="time budget of the run, planning and verification together (s); a run "
                        "that uses it up writes its tree and best plan so far, unverified")
    p.add_argument("--robot", metavar="YAML",
                   help="the robot that will run the plan (hardware/*.yaml); the planner moves "
                        "only its degrees of freedom (default: the scenario's robot:)")
    p.add_argument("--tools", choices=["auto"],
                   help="auto: plan with every wire-catheter pair of the tool shelf, each with "
                        "a share of the time budget, and keep the best plan (DIR/shelf.json)")
    p.add_argument("--shelf", metavar="YAML",
                   help="with --tools auto: the shelf (default: the scenario's shelf:, else "
                        "models/tools/shelves/default.yaml)")
    p.add_argument("--no-viz", action="store_true", help="write plan.json and tree.json only")
    p.add_argument("--check-with", choices=REFERENCE_SOLVERS,
                   help="replay the plan with this reference solver and record how far its "
                        "tips land from the plan's (plan.json: check)")
    p.add_argument("--verify-with", choices=REFERENCE_SOLVERS + ("none",),
                   help="a reference solver that must reproduce every step; a move it lands "
                        "elsewhere on is discarded and the search goes on (default: the "
                        "scenario's planner.verify_with)")
    p.add_argument("--execute", action="store_true",
                   help="then run the plan's diagram (PlanSource -> StepperDriver) on the "
                        "robot's boards (--port) or simulated boards (--simulator), with "
                        "`drake-cath execute`'s checks, confirmations and log")
    actuation_cli.add_run_arguments(p.add_argument_group("with --execute, as for execute"))
    p.add_argument("--verbose", action="store_true",
                   help="print every explored configuration and the libraries' log lines (to "
                        "stderr)")
    p.set_defaults(func=run)


def _progress():
    """A progress bar on a terminal's stderr; None (plain lines instead) on any other."""
    console = Console(stderr=True)
    if not console.is_terminal:
        return contextlib.nullcontext()
    return Progress(TextColumn("[bold]planning"), BarColumn(), MofNCompleteColumn(),
                    TextColumn("explored  best tip distance {task.fields[best]}"),
                    TimeElapsedColumn(), console=console, transient=False)


@contextlib.contextmanager
def _stop_on_sigint(control: RunControl):
    """The first Ctrl-C asks the run to stop at its next solve (it then writes what it has);
    a second one ends the process at once, writing nothing. (An exception raised inside a
    SNOPT callback would come out as a RuntimeError with a traceback.)"""
    def say(line: str):  # not print: the handler may run inside a print to stderr
        os.write(2, f"drake-cath plan: {line}\n".encode())

    def handler(signum, frame):
        if control.interrupted:
            say("interrupted again: stopped without writing")
            os._exit(EXIT_INTERRUPTED)
        say("interrupted: stopping at the next solve to write the tree and the best plan "
            "(Ctrl-C again to stop at once)")
        control.interrupt()

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _write_stopped(outcome, out: Path, control: RunControl) -> int:
    """A run cut short by its time budget or Ctrl-C: its tree and best plan so far, marked,
    and one line saying so."""
    out.mkdir(parents=True, exist_ok=True)
    outcome.plan.write(out / "plan.json")
    planning_run.write_tree(outcome.result, outcome.plan, out / "tree.json")
    r, verification = outcome.result, outcome.plan.extra.get("verification")
    if r.reached and verification is not None and not verification["agreed"]:
        state = (f"a plan that reaches with the planning solver, verified: false "
                 f"({verification['solver']} reproduced {verification.get('steps_checked', 0)}"
                 f" of its {len(outcome.plan.steps)} steps)")
    elif r.reached:
        state = "a plan that reaches"
    else:
        state = (f"the path to the best node, reached: false (best tip "
                 f"{r.best.distance_m / MM:.2f} mm from the goal)")
    print(f"drake-cath plan: {outcome.stopped} after {r.explored} explored configurations; "
          f"wrote the tree and {state} to {out / 'plan.json'}.", file=sys.stderr)
    return EXIT_INTERRUPTED if control.interrupted else EXIT_NOT_REACHED


def _scenario(args: argparse.Namespace) -> Scenario:
    if args.scenario and (args.anatomy or args.target):
        raise ConfigError("give either --scenario, or --anatomy with --target, not both.")
    if args.scenario:
        return load_scenario(args.scenario)
    if not (args.anatomy and args.target):
        raise ConfigError("give --scenario S, or --anatomy A.yaml with --target BRANCH "
                          "(e.g. --target LCCA).")
    scenario = target_scenario(args.anatomy, args.target, args.depth_mm)
    beyond = reach_check(args.anatomy, args.target, args.depth_mm, scenario)
    if beyond:
        print(f"drake-cath plan: warning: {beyond}", file=sys.stderr)
    return scenario


def run(args: argparse.Namespace) -> int:
    scenario = with_overrides(
        _scenario(args), mode=args.mode, seed=args.seed, solver=args.solver,
        max_explored=args.max_explored, time_budget_s=args.time_budget,
        verify_with=args.verify_with, robot=args.robot)
    if args.execute != bool(args.port or args.simulator):
        raise ConfigError("--execute runs the plan on --port PORT (one BOARD=PORT per board) "
                          "or on --simulator: give both, or neither.")
    out = Path(args.out)
    control = RunControl(scenario.planner.time_budget_s)
    if args.tools == "auto" or args.shelf or (scenario.shelf and not scenario.tools):
        outcome = _plan_from_shelf(args, scenario, out)
    else:
        outcome = _plan(args, scenario, control)
    if outcome.stopped is not None:
        return _write_stopped(outcome, out, control)
    notes = []
    if args.check_with:
        check = planning_run.cross_check(outcome, args.check_with)
        outcome.plan.extra["check"] = check
        notes.append(f"{check['solver']} replay: {check['steps_solved']}/{check['steps']} steps, "
                     f"tips within {check['max_tip_deviation_mm']:.2g} mm of the plan's, "
                     f"tip error {check['tip_error_mm']:.2f} mm")
    out.mkdir(parents=True, exist_ok=True)
    written = [outcome.plan.write(out / "plan.json"),
               planning_run.write_tree(outcome.result, outcome.plan, out / "tree.json")]
    if not args.no_viz:
        written += [p for p in _write_views(outcome, out) if p is not None]
    verification = outcome.plan.extra.get("verification")
    if verification is not None:
        notes.append(_verification_note(verification))
    _summary(outcome, written, notes)
    if outcome.result.reached and (verification is None or verification["agreed"]):
        return _execute(outcome, out, args) if args.execute else 0
    if outcome.result.reached:
        print(f"drake-cath plan: the plan reaches the target with the planning solver, but "
              f"{verification['solver']} does not reproduce it "
              f"({_verification_note(verification)}); it relies on multi-stable moves. Raise "
              f"planner.max_verify_rounds or the budgets, or run with --verify-with none to "
              f"accept it unverified. Plan and tree are saved in {out}"
              f"{' (not executed)' if args.execute else ''}.", file=sys.stderr)
        return EXIT_NOT_REACHED
    _explain_failure(outcome, out)
    if args.execute:  # refused unless --allow-unreached, as execute refuses it
        return _execute(outcome, out, args) or EXIT_NOT_REACHED
    return EXIT_NOT_REACHED


def _execute(outcome, out: Path, args) -> int:
    runner = diagram_runner(outcome.statics, outcome.anatomy)
    return actuation_cli.run(actuation_cli.execute_arguments(out / "plan.json", args), runner)


def _plan(args, scenario: Scenario, control: RunControl):
    # The world is built before the progress bar: a bad target is refused here.
    setup = make_setup(scenario)
    with _progress() as progress, _stop_on_sigint(control):
        planners = []
        if progress is None:  # stderr is not a terminal: plain lines
            write = stream_writer(sys.stderr)
            lines = PlanningLines(write)

            def report(explored, total, best_m):
                lines(explored, total, best_m)
                if args.verbose and planners:
                    write(_attempt_line(planners[0]))
        else:
            bar = progress.add_task("plan", total=scenario.planner.max_explored, best="-")

            def write(line):
                progress.console.print(line, highlight=False)

            def report(explored, total, best_m):
                progress.update(bar, completed=explored,
                                best=f"{best_m / MM:.2f} mm" if math.isfinite(best_m) else "-")
                if args.verbose and planners:
                    write(_attempt_line(planners[0]))

        def report_step(round_index, step, steps, gap_m):
            write(verification_line(scenario.planner.verify_with, round_index, step, steps,
                                    gap_m, planning_run.AGREEMENT_M))

        return planning_run.plan(setup, progress=report, on_ready=planners.append,
                                 control=control, verify_progress=report_step)


def _plan_from_shelf(args, scenario: Scenario, out: Path):
    """Every pair of the shelf, each pair's plan and tree in DIR/pairs/PAIR/, the table on
    stdout and in DIR/shelf.json; returns the best pair's outcome."""
    shelf = load_shelf(args.shelf) if args.shelf else planning_shelf.scenario_shelf(scenario)

    def on_pair(k, n, run):
        print(f"shelf {k + 1}/{n} {run.pair}: {'reached' if run.reached else 'not reached'}, "
              f"{run.explored} explored, {run.seconds:.1f} s", file=sys.stderr, flush=True)

    runs = planning_shelf.plan_shelf(scenario, shelf, on_pair)
    files = []
    for run in runs:
        folder = out / "pairs" / run.pair
        run.outcome.plan.write(folder / "plan.json")
        planning_run.write_tree(run.outcome.result, run.outcome.plan, folder / "tree.json")
        files.append(f"pairs/{run.pair}/plan.json")
    record = planning_shelf.shelf_record(scenario, shelf, runs, files)
    (out / "shelf.json").write_text(json.dumps(record, indent=1))
    print(f"drake-cath plan --tools auto: the {shelf.name} shelf, "
          f"{record['time_budget_s_per_pair']:g} s a pair; best: {record['rule']}")
    print(planning_shelf.format_table(record))
    best = runs[planning_shelf.choose(record["pairs"])].outcome
    best.plan.extra["shelf"] = {"file": shelf.path, "chosen": record["chosen"],
                                "pairs": len(runs), "table": "shelf.json"}
    return best


def _verification_note(v: dict) -> str:
    if v["plans_replayed"] == 0:
        return f"{v['solver']} verification: not run, no plan reached the goal"
    state = "every step reproduced" if v["agreed"] else "NOT reproduced"
    return (f"{v['solver']} verification: {state} within {v['tolerance_mm']:g} mm; "
            f"{len(v['discarded_moves'])} multi-stable move(s) discarded, {v['seconds']:.1f} s")


def _attempt_line(planner) -> str:
    a = planner.attempts[-1]
    rotation = ", ".join(f"{math.degrees(t):.1f}" for t in a.rotations_rad)
    if a.accepted:
        what = f"tip {planner.nodes[a.node].distance_m / MM:.2f} mm from the target"
    else:
        what = f"rejected: {a.reason}"
    return (f"{len(planner.attempts):4d}  from {a.parent:4d}  M={list(a.segments)}  "
            f"θ=[{rotation}] deg  {what}  ({planner.elapsed_s():.1f} s)")


def _write_views(outcome, out: Path) -> list:
    last = outcome.result.path()[-1]
    shape_W = last.result.p_W[: max(last.segments) + 1]
    return [write_replay(outcome.plan, outcome.anatomy, outcome.statics, out / "replay.html"),
            plot_plan(outcome.plan, outcome.anatomy, planning_run.explored_tips_mm(outcome.result),
                      out / "plan.png", final_shape_W_m=shape_W),
            plot_forces(outcome.plan, out / "forces.png")]


def _summary(outcome, written, notes):
    r, plan = outcome.result, outcome.plan
    table = Table(title=f"drake-cath plan: {outcome.scenario.name}", show_header=False)
    rows = [("anatomy", outcome.anatomy.spec.name),
            ("mode / solver / seed", f"{outcome.mode} / {outcome.statics.solver_name} / "
                                     f"{outcome.seed}"),
            ("reached", "yes" if r.reached else "NO"),
            _goal_row(plan),
            ("explored configurations", f"{r.explored} ({len(r.nodes) - len(r.discarded)} "
                                        f"kept in the tree)"),
            ("planning time", f"{r.planning_s:.1f} s"),
            ("plan steps", f"{len(plan.steps)}"
                           + (f", {count_regrips(plan)} re-grips" if count_regrips(plan) else "")),
            ("max exact-mesh penetration", f"{plan.extra['max_penetration_mm']:.4f} mm"),
            ("stopped because", r.stop_reason)]
    rows += [("wrote", str(p)) for p in written]
    rows += [("note", n) for n in notes]
    for k, v in rows:
        table.add_row(k, v)
    Console().print(table)


def _goal_row(plan) -> tuple[str, str]:
    if plan.goal_form == "branch":
        goal, tip = plan.goal["branch"], plan.result["tip_branch"]
        lo, hi = goal["depth_mm"]
        depth = f">= {lo:g} mm" if hi is None else f"{lo:g}-{hi:g} mm"
        return ("tip in branch", f"{tip['branch']} at {tip['depth_mm']:.1f} mm (goal "
                                 f"{goal['branch']} at {depth})")
    return ("tip error", f"{plan.result['tip_error_mm']:.2f} mm (tolerance "
                         f"{plan.goal['tolerance_mm']:.2f} mm)")


def _explain_failure(outcome, out: Path):
    r, space, statics = outcome.result, outcome.space, outcome.statics
    reach_mm = space.segments_max[0] * statics.l / MM
    straight_mm = float(np.linalg.norm(outcome.task.p_W_target - statics.p_WB)) / MM
    hint = (f" The target is {straight_mm:.1f} mm from the introducer in a straight line but "
            f"'{statics.tools[0].name}' can be inserted at most {reach_mm:.1f} mm: give it more "
            f"travel (scenario 'travel_mm') or start it deeper ('initial_insertion_mm')."
            if straight_mm > reach_mm else
            " Raise planner.max_explored / time_budget_s"
            + (", try --mode guided" if outcome.mode == "paper" else "")
            + ", or check that the tools can enter the target vessel.")
    print(f"drake-cath plan: target not reached: best tip distance {r.best.distance_m / MM:.2f} mm"
          f" (tolerance {outcome.task.tolerance_m / MM:.2f} mm) after {r.explored} explored "
          f"configurations ({r.stop_reason}); the explored tree is saved in {out / 'tree.json'} "
          f"and the path to the best node in {out / 'plan.json'} (result.reached = false)."
          + _beside_the_target(outcome.plan.extra.get("miss"), outcome.task.tolerance_m / MM)
          + _tip_branch_note(outcome.plan.extra.get("miss")) + hint, file=sys.stderr)


def _tip_branch_note(miss: Optional[dict]) -> str:
    if miss is None or "tip_branch" not in miss:
        return ""
    tip = miss["tip_branch"]
    return f" The best tip is in the {tip['branch']} at {tip['depth_mm']:.1f} mm."


def _beside_the_target(miss: Optional[dict], tolerance_mm: float) -> str:
    if miss is None or not miss.get("beside_target"):
        return ""
    d_tip, (low, high) = miss["tip_wall_distance_mm"], miss["goal_wall_distance_mm"]
    held = "nearer the wall" if d_tip < low else "farther from the wall"
    return (f" The best tip's centreline is {d_tip:.2f} mm from the vessel wall, while every "
            f"point within {tolerance_mm:.2f} mm of the target is {low:.2f}-{high:.2f} mm from "
            f"it: the tools held the tip {held} than any point of the goal, beside the target "
            f"rather than short of it. Tools with another tip shape or stiffness may reach it.")
