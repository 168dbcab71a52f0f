"""`drake-cath run --scenario S --truth a_mm=5,...,ei_scale=0.8,bend_deg=-5 [--closed-loop]
--out DIR`: a plan run in a truth world the controller does not know, seen through a
simulated C-arm; closed loop, registered and replanned from the images."""

import argparse
from pathlib import Path

from drake_cath.core.errors import DrakeCathError
from drake_cath.core.plan_file import read_plan
from drake_cath.loop import outputs
from drake_cath.loop.closed_loop import RunOptions, run
from drake_cath.loop.truth import TruthSpec, make_truth_world
from drake_cath.planning.run import plan
from drake_cath.planning.scenario import load_scenario, with_overrides
from drake_cath.planning.setup import make_setup
from drake_cath.study.replay import check_plan_matches


def register(subparsers):
    p = subparsers.add_parser("run", help="run a plan in a truth world, open or closed loop")
    p.add_argument("--scenario", required=True)
    p.add_argument("--plan", help="plan.json made for the scenario (default: plan it now)")
    p.add_argument("--truth", default="", help="a_mm=,b_mm=,alpha_deg=,ei_scale=,bend_deg=,"
                   "hub_loss= (unknown to the controller)")
    p.add_argument("--closed-loop", action="store_true",
                   help="register, estimate and replan from the fluoroscopy")
    p.add_argument("--threshold-mm", type=float, default=2.0,
                   help="replan when the estimated tip is this far from the planned one")
    p.add_argument("--lao-deg", type=float, default=0.0)
    p.add_argument("--cranial-deg", type=float, default=0.0)
    p.add_argument("--seed", type=int, default=0, help="the detector noise's seed")
    p.add_argument("--refit-every", type=int, default=0, metavar="N",
                   help="also fit the tools' parameters every N frames and replan with them")
    p.add_argument("--no-viz", action="store_true", help="skip replay.html and the gif")
    p.add_argument("--out", required=True)
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    truth_spec = TruthSpec.parse(args.truth)
    scenario = with_overrides(load_scenario(args.scenario), verify_with="none")
    nominal = make_setup(scenario)
    if args.plan:
        nominal_plan = read_plan(args.plan)
        check_plan_matches(nominal_plan, args.plan, nominal.anatomy, nominal.statics, scenario)
    else:
        outcome = plan(nominal)
        if not outcome.result.reached:
            raise DrakeCathError(f"the scenario's nominal plan does not reach "
                                 f"({outcome.result.stop_reason}); nothing to run.")
        nominal_plan = outcome.plan
    truth = make_truth_world(nominal, truth_spec)
    options = RunOptions(closed_loop=args.closed_loop, replan_threshold_mm=args.threshold_mm,
                         seed=args.seed, refit_every=args.refit_every)
    options.carm.lao_deg, options.carm.cranial_deg = args.lao_deg, args.cranial_deg
    record = run(nominal, nominal_plan, truth, options)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    written = [outputs.write_json(record, out / "run.json", {"scenario": str(args.scenario)}),
               outputs.write_filmstrip(record, out / "fluoro.png")]
    if not args.no_viz and record.executed_segments:
        written += [outputs.write_gif(record, out / "fluoro.gif"),
                    outputs.write_truth_replay(record, truth, out / "replay.html")]
    summary = record.summary()
    fl = summary["fluoroscopy"]
    print(f"{'closed' if record.closed_loop else 'open'} loop: "
          f"{'reached' if record.reached else 'not reached'} ({record.stop})")
    if record.registration:
        r = record.registration
        print(f"registration: a {r['a_mm']} b {r['b_mm']} mm α {r['alpha_deg']} deg "
              f"(error {r['error']}), NCC {r['similarity']}, {r['seconds']} s")
    print(f"steps {summary['steps_executed']}, replans {summary['replans']}, holds "
          f"{summary['holds']}; fluoroscopy {fl['frames']} frames = {fl['seconds']} s at "
          f"{fl['pulse_rate_hz']} pulses/s, {fl['contrast_frames']} contrast frame(s); "
          f"run {summary['seconds']} s")
    for path in written:
        print(f"wrote {path}")
    return 0 if record.reached else 1
