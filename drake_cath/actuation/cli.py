"""`drake-cath execute`: run a plan on the GRBL robot (or on the simulated controller)."""

import datetime
import sys
import time
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from drake_cath.actuation.executor import PlanRun
from drake_cath.actuation.gcode import build_program
from drake_cath.actuation.grbl_codes import ExecutionInterrupted, PlanRefused
from drake_cath.actuation.mechanism import (DEFAULT_MECHANISM, format_setting, load_mechanism,
                                            read_settings_comments, settings_mismatches)
from drake_cath.actuation.run_log import file_sha256, read_log, resume_state
from drake_cath.actuation.session import open_session
from drake_cath.core.errors import ActuationError, DrakeCathError
from drake_cath.core.plan_file import read_plan

EXIT_INTERRUPTED = 130


def register(subparsers):
    p = subparsers.add_parser(
        "execute", help="execute a plan on the GRBL robot over serial (or the simulator)",
        description="Execute plan.json on the GRBL 1.1 guidewire robot. Shows the G-code and "
                    "the stage travel, asks for confirmation, streams one plan step at a time "
                    "and logs every line to JSONL. Ctrl-C stops the robot (feed hold, then "
                    "soft reset). --simulator runs a simulated GRBL controller on a pty for "
                    "users without hardware.")
    p.add_argument("plan", nargs="?", type=Path, help="plan.json (drake_cath.plan/1)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--port", help="serial port or pyserial URL, e.g. /dev/ttyACM0")
    where.add_argument("--simulator", action="store_true",
                       help="run against a SimulatedGrblController (a simulator, not the "
                            "robot) loaded with the mechanism's settings")
    p.add_argument("--baud", type=int, default=115200)
    p.add_argument("--mechanism", default=DEFAULT_MECHANISM, help="mechanism YAML")
    p.add_argument("--yes", action="store_true",
                   help="answer yes to every confirmation (read the G-code first)")
    p.add_argument("--dry-run", action="store_true", help="print the G-code only; no port")
    p.add_argument("--log", type=Path, help="JSONL run log (default: beside the plan)")
    p.add_argument("--resume", type=Path, metavar="LOG",
                   help="continue an interrupted run from the last acknowledged step in LOG")
    p.add_argument("--rezeroed", action="store_true",
                   help="with --resume: the robot was put back at V(0); restart from there")
    p.add_argument("--check-settings", action="store_true",
                   help="compare the controller's $$ with the settings file, then stop")
    p.add_argument("--apply-settings", action="store_true",
                   help="write the settings that differ from the settings file")
    p.add_argument("--insertion-feed", type=float, metavar="MM_PER_MIN",
                   help="insertion speed (default and limit in the mechanism YAML)")
    p.add_argument("--rotation-feed", type=float, metavar="DEG_PER_MIN",
                   help="rotation speed (default and limit in the mechanism YAML)")
    p.add_argument("--character-counting", action="store_true",
                   help="stream by character counting instead of send-response")
    p.add_argument("--banner-timeout", type=float, metavar="S",
                   help="wait this long for the GRBL banner before a soft reset (default 2.5 s,"
                        " an Uno's boot after the port opens; 0.3 s with --simulator)")
    p.add_argument("--simulator-time-scale", type=float, default=0.1, metavar="F",
                   help="simulator wall seconds per simulated second (0.1: ten times faster)")
    p.set_defaults(func=run)


def run(args) -> int:
    mechanism = load_mechanism(args.mechanism)
    settings_only = args.check_settings or (args.apply_settings and args.plan is None)
    if args.plan is None and not settings_only:
        raise DrakeCathError("give a plan.json to execute, or --check-settings / "
                             "--apply-settings with --port.")
    if args.resume is not None and (args.plan is None or args.check_settings):
        raise DrakeCathError("--resume LOG needs the plan.json of that run (and no "
                             "--check-settings).")
    program = None
    if args.plan is not None and not args.check_settings:
        plan = read_plan(args.plan)
        program = build_program(plan, mechanism, insertion_feed_mm_min=args.insertion_feed,
                                rotation_feed_deg_min=args.rotation_feed)
        if args.dry_run:
            sys.stdout.write(program.text(f"{args.plan} (dry run)"))
            return 0
    if not (args.port or args.simulator):
        raise DrakeCathError("give --port PORT (e.g. /dev/ttyACM0) or --simulator.")
    resume = None
    if args.resume is not None:
        resume = resume_state(read_log(args.resume))
        if resume.plan_sha256 not in (None, file_sha256(args.plan)):
            raise PlanRefused(f"{args.resume} logs a different plan than {args.plan}; resume "
                              "with the plan file of that run.")
        logged = resume.stage_position_at_start_mm
        if logged is not None and logged != mechanism.insertion.stage_position_at_start_mm:
            raise PlanRefused(f"{args.resume} ran with the carriage at {logged} mm at V(0), "
                              f"{args.mechanism} says "
                              f"{mechanism.insertion.stage_position_at_start_mm} mm.")
    if program is not None:
        _show_program(program, args)
    confirm = _confirmer(args.yes)
    if program is not None and not confirm(f"Execute {program.num_steps} plan steps on "
                                           f"{'the SIMULATOR' if args.simulator else args.port}?"):
        raise PlanRefused("not confirmed; nothing was sent.")
    log_path = args.log or args.resume or _default_log(args.plan)
    with open_session(mechanism, log_path, port=None if args.simulator else args.port,
                      baud=args.baud, banner_timeout_s=args.banner_timeout or None,
                      simulator_time_scale=args.simulator_time_scale,
                      plan=str(args.plan) if args.plan else None,
                      plan_sha256=file_sha256(args.plan) if args.plan else None,
                      stage_position_at_start_mm=mechanism.insertion.stage_position_at_start_mm,
                      resume_of=str(args.resume) if args.resume else None,
                      argv=sys.argv[1:]) as session:
        if args.check_settings or args.apply_settings:
            status = _settings(session.client, mechanism, args.apply_settings, confirm)
            if program is None:
                return status
        return _execute(program, session.client, session.log, resume, args, confirm, log_path)


def _execute(program, client, log, resume, args, confirm, log_path) -> int:
    console = Console(stderr=True)
    hint = (f"Resume: drake-cath execute {args.plan} "
            f"{'--simulator' if args.simulator else '--port ' + args.port} --resume {log_path}")
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TextColumn("{task.fields[where]}"), TimeElapsedColumn(), console=console,
                  transient=False) as progress:
        task = progress.add_task("plan steps", total=program.num_steps, where="")

        def on_status(status):
            progress.update(task, where=f"{status.state} MPos X={status.mpos[0]:.3f} "
                                        f"Y={status.mpos[1]:.2f}")

        def on_step(move, status):
            progress.update(task, completed=move.step, where=f"step {move.step} done X="
                                                             f"{move.x_mm:.3f} Y={move.y_deg:.2f}")

        plan_run = PlanRun(program, client, log, character_counting=args.character_counting,
                           on_step=on_step, on_status=on_status)
        plan_run.require_settings()
        first = plan_run.prepare(resume, args.rezeroed, confirm)
        progress.update(task, completed=first - 1)
        started = time.monotonic()
        try:
            status = plan_run.run(first)
        except ExecutionInterrupted as e:
            progress.stop()
            print(f"drake-cath execute: {e} {_resume_hint(hint, log_path)}", file=sys.stderr)
            return EXIT_INTERRUPTED
        except ActuationError as e:
            e.args = (f"{e} {_resume_hint(hint, log_path)}",)
            raise
    wpos = client.work_position(status)
    x, y = program.target(program.num_steps)
    print(f"done: plan steps {first}..{program.num_steps} in {time.monotonic() - started:.1f} s; "
          f"final X={wpos[0]:.4f} mm (plan {x:.4f}), Y={wpos[1]:.3f} deg (plan {y:.3f}); "
          f"tool insertion {program.start_insertion_mm + wpos[0]:.3f} mm; log {log_path}")
    return 0


def _resume_hint(hint: str, log_path) -> str:
    state = resume_state(read_log(log_path))
    return f"{hint}{'' if state.position_known else ' --rezeroed'}" + (
        "" if state.position_known else " (after putting the robot back at V(0))")


def _settings(client, mechanism, apply: bool, confirm) -> int:
    wanted = mechanism.grbl_settings()
    comments = read_settings_comments(mechanism.settings_path())
    actual = client.read_settings()
    mismatches = settings_mismatches(wanted, actual)
    if not mismatches:
        print(f"settings match {mechanism.settings_path()} ({len(wanted)} checked)")
        return 0
    print(f"{len(mismatches)} setting(s) differ from {mechanism.settings_path()}:")
    for n, w, a in mismatches:
        print(f"  ${n}: controller {'absent' if a is None else a}, file {format_setting(w)}"
              f"  ({comments.get(n, '')})")
    if not apply:
        print("write them with: drake-cath execute --apply-settings --port PORT")
        return 1
    if not confirm(f"Write {len(mismatches)} setting(s) to the controller's EEPROM?"):
        raise PlanRefused("settings not written (not confirmed).")
    for n, w, _ in mismatches:
        client.write_setting(n, format_setting(w))
    left = settings_mismatches(wanted, client.read_settings())
    if left:
        raise ActuationError(f"the controller did not take settings {[n for n, _, _ in left]}: "
                             "check that it is Idle and runs GRBL 1.1.")
    print(f"wrote {len(mismatches)} setting(s); the controller now matches the file")
    return 0


def _show_program(program, args):
    sys.stdout.write(program.text(str(args.plan)))
    lo, hi = program.stage_range_mm()
    rlo, rhi = program.rotation_range_deg()
    travel = program.mechanism.insertion.stage_travel_mm
    print(f"stage travel used: {lo:.3f}..{hi:.3f} mm of 0..{travel:.0f} mm; rotation "
          f"{rlo:.2f}..{rhi:.2f} deg; about {program.duration_s():.0f} s of motion")


def _confirmer(yes: bool):
    def confirm(question: str) -> bool:
        if yes:
            print(f"{question} yes (--yes)")
            return True
        if not sys.stdin.isatty():
            raise PlanRefused("no terminal to confirm on (stdin is not a tty): read the above, "
                              "then rerun with --yes.")
        return input(f"{question} Type 'yes' to continue: ").strip().lower() == "yes"
    return confirm


def _default_log(plan_path: Path | None) -> Path:
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y%m%dT%H%M%SZ")
    base = plan_path.parent if plan_path else Path("out")
    stem = plan_path.stem if plan_path else "settings"
    return base / f"{stem}-run-{stamp}.jsonl"
