"""`drake-cath execute`: run a plan on a GRBL robot's boards (or on simulated boards)."""

import argparse
import datetime
import os
import sys
import time
from pathlib import Path
from typing import Callable

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from drake_cath.actuation.executor import PlanRun
from drake_cath.actuation.gcode import build_program
from drake_cath.actuation.grbl_codes import ExecutionInterrupted, PlanRefused
from drake_cath.actuation.grbl_settings import (controller_settings, format_setting,
                                                load_checked_robot, read_settings_comments,
                                                settings_mismatches)
from drake_cath.actuation.run_log import file_sha256, read_log, resume_state
from drake_cath.actuation.session import DEFAULT_ACK_MARGIN_S, open_session
from drake_cath.core.errors import ActuationError, DrakeCathError
from drake_cath.core.plan_file import read_plan
from drake_cath.core.robot import DEFAULT_ROBOT, resolve_robot_path

EXIT_INTERRUPTED = 130


def register(subparsers):
    p = subparsers.add_parser(
        "execute", help="execute a plan on the GRBL robot over serial (or the simulator)",
        description="Execute plan.json on a robot of GRBL 1.1 boards (hardware/*.yaml). Shows "
                    "the G-code and the travel, asks for confirmation, runs the plan's "
                    "quasi-static sub-steps one at a time on every board and logs every line "
                    "to one JSONL file. Ctrl-C stops every board (feed hold, then soft reset). "
                    "--simulator runs simulated GRBL boards on ptys for users without hardware.")
    p.add_argument("plan", nargs="?", type=Path, help="plan.json (drake_cath.plan/1)")
    add_run_arguments(p)
    _add_execute_arguments(p)
    p.set_defaults(func=run)


def add_run_arguments(p) -> list[str]:
    """The options of a run on the boards, shared by `execute` and `plan --execute`; returns
    their names (argparse dests)."""
    where = p.add_mutually_exclusive_group()
    actions = [
        where.add_argument("--port", action="append", metavar="[BOARD=]PORT",
                           help="serial port or pyserial URL, e.g. /dev/ttyACM0; a robot of "
                                "several boards takes one per board: --port wire=/dev/ttyACM0 "
                                "--port catheter=/dev/ttyACM1"),
        where.add_argument("--simulator", action="store_true",
                           help="run against one SimulatedGrblController per board (a "
                                "simulator, not the robot) loaded with its settings file"),
        p.add_argument("--baud", type=int, default=115200),
        p.add_argument("--yes", action="store_true",
                       help="answer yes to every confirmation (read the G-code first)"),
        p.add_argument("--allow-unreached", action="store_true",
                       help="execute a plan whose result.reached is false (it ends beside the "
                            "goal)"),
        p.add_argument("--allow-unverified", action="store_true",
                       help="execute a plan whose SNOPT/IPOPT verification failed "
                            "(verification.verified false: it relies on a multi-stable move)"),
        p.add_argument("--log", type=Path, help="JSONL run log (default: beside the plan)"),
        p.add_argument("--insertion-feed", type=float, metavar="MM_PER_MIN",
                       help="insertion speed (default and limit in the robot YAML)"),
        p.add_argument("--rotation-feed", type=float, metavar="DEG_PER_MIN",
                       help="rotation speed (default and limit in the robot YAML)"),
        p.add_argument("--character-counting", action="store_true",
                       help="send each sub-step's two lines at once instead of send-response"),
        p.add_argument("--banner-timeout", type=float, metavar="S",
                       help="wait this long for the GRBL banner before a soft reset (default "
                            "2.5 s, an Uno's boot after the port opens; 0.3 s with "
                            "--simulator)"),
        p.add_argument("--ack-margin", type=float, default=DEFAULT_ACK_MARGIN_S, metavar="S",
                       help="seconds added to every acknowledgement wait: a line's ok within "
                            "S + 5 s, a sub-step's G4 P0 within twice its estimated time + S "
                            f"(default {DEFAULT_ACK_MARGIN_S:g}; raise it for a slow "
                            "controller)"),
        p.add_argument("--simulator-time-scale", type=float, default=0.1, metavar="F",
                       help="simulator wall seconds per simulated second (0.1: ten times "
                            "faster)")]
    return [a.dest for a in actions]


def _add_execute_arguments(p):
    p.add_argument("--robot", help="robot YAML (default: the robot the plan was planned for, "
                                   f"else {DEFAULT_ROBOT})")
    p.add_argument("--dry-run", action="store_true", help="print the G-code only; no port")
    p.add_argument("--resume", type=Path, metavar="LOG",
                   help="continue an interrupted run from the last finished sub-step in LOG")
    p.add_argument("--rezeroed", action="store_true",
                   help="with --resume: the robot was put back at V(0); restart from there")
    p.add_argument("--check-settings", action="store_true",
                   help="compare every board's $$ with its settings file, then stop")
    p.add_argument("--apply-settings", action="store_true",
                   help="write the settings that differ from the settings files")


def feeds(args) -> dict[str, float | None]:
    """The feed overrides of the run options (build_program's `feeds`)."""
    return {"insertion": args.insertion_feed, "rotation": args.rotation_feed}


def execute_arguments(plan_path: Path, run_args) -> argparse.Namespace:
    """`drake-cath execute PLAN` with the run options of `run_args` (add_run_arguments), for
    a command that runs the plan it made (`plan --execute`)."""
    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("plan", type=Path)
    names = add_run_arguments(parser)
    _add_execute_arguments(parser)
    args = parser.parse_args([str(plan_path)])
    for name in names:
        setattr(args, name, getattr(run_args, name))
    args.command = getattr(run_args, "command", "execute")
    return args


# A runner drives the boards of an open session through the checked program: (program,
# session, resume, args, confirm) -> (first sub-step run, every board's final work position).
# An error it raises after a stop carries the executor's StopReport as `stop`.
Runner = Callable[..., tuple[int, dict[str, list[float]]]]


def run(args, runner: Runner | None = None) -> int:
    """`drake-cath execute`; `runner` drives the boards once every check has passed and the
    session is open (default: the executor, PlanRun)."""
    settings_only = args.check_settings or (args.apply_settings and args.plan is None)
    if args.plan is None and not settings_only:
        raise DrakeCathError("give a plan.json to execute, or --check-settings / "
                             "--apply-settings with --port.")
    if args.resume is not None and (args.plan is None or args.check_settings):
        raise DrakeCathError("--resume LOG needs the plan.json of that run (and no "
                             "--check-settings).")
    plan = read_plan(args.plan) if args.plan is not None else None
    robot = load_checked_robot(args.robot or _planned_robot_path(plan) or DEFAULT_ROBOT)
    program = None
    if plan is not None and not args.check_settings:
        check_plan_for_robot(plan, robot, args.plan)
        program = build_program(plan, robot, feeds=feeds(args))
        if args.dry_run:
            sys.stdout.write(program.text(f"{args.plan} (dry run)"))
            return 0
        if not plan.result.get("reached", False) and not args.allow_unreached:
            raise PlanRefused(f"{args.plan} did not reach its goal ({_miss(plan)}); executing "
                              "it drives the tools to where the planner stopped, not to the "
                              "target. Replan, or pass --allow-unreached to run it anyway.")
        verification = plan.extra.get("verification")
        if (verification is not None and plan.result.get("reached", False)
                and not verification.get("verified", verification.get("agreed", True))
                and not args.allow_unverified):
            raise PlanRefused(f"{args.plan}: its {verification.get('solver', 'reference')} "
                              "verification failed (verification.verified is false): the plan "
                              "relies on a move a real tool could snap either way. Replan with "
                              "verification, or pass --allow-unverified to run it anyway.")
    if not (args.port or args.simulator):
        raise DrakeCathError("give --port PORT (e.g. /dev/ttyACM0; one BOARD=PORT per board "
                             "for a robot of several boards) or --simulator.")
    ports = None if args.simulator else parse_ports(args.port, robot)
    resume = None
    if args.resume is not None:
        resume = resume_state(read_log(args.resume))
        if resume.plan_sha256 not in (None, file_sha256(args.plan)):
            raise PlanRefused(f"{args.resume} logs a different plan than {args.plan}; resume "
                              "with the plan file of that run.")
        if resume.robot_sha256 not in (None, robot.sha256()):
            raise PlanRefused(f"{args.resume} ran with another version of {robot.path} (its "
                              "sha256 differs); resume with the robot file of that run.")
    if program is not None:
        _show_program(program, args)
    confirm = confirmer(args.yes)
    target = "the SIMULATED boards" if args.simulator else ", ".join(
        f"{n}={p}" for n, p in ports.items())
    regrips = f", {program.num_regrips} re-grips" if program and program.num_regrips else ""
    if program is not None and not confirm(f"Execute {program.num_steps} plan steps "
                                           f"({program.num_moves} sub-steps{regrips}) on "
                                           f"{target}?"):
        raise PlanRefused("not confirmed; nothing was sent.")
    log_path = args.log or args.resume or default_log(args.plan)
    with open_session(robot, log_path, ports=ports, baud=args.baud,
                      banner_timeout_s=args.banner_timeout or None,
                      simulator_time_scale=args.simulator_time_scale,
                      ack_margin_s=args.ack_margin,
                      plan=str(args.plan) if args.plan else None,
                      plan_sha256=file_sha256(args.plan) if args.plan else None,
                      resume_of=str(args.resume) if args.resume else None,
                      argv=sys.argv[1:]) as session:
        if args.check_settings or args.apply_settings:
            status = _settings(session, args.apply_settings, confirm)
            if program is None:
                return status
        return _execute(program, session, resume, args, confirm, log_path,
                        runner or run_plan)


def _planned_robot_path(plan):
    record = (plan.extra.get("robot") if plan is not None else None) or {}
    return resolve_robot_path(record["file"]) if record.get("file") else None


def check_plan_for_robot(plan, robot, plan_path):
    """A plan that records its robot runs only on that robot (by name and degrees of
    freedom); a plan without a record runs if it moves only the robot's degrees of freedom
    (build_program checks)."""
    record = plan.extra.get("robot")
    if not record:
        return
    planned = [tuple(d) for d in record.get("dofs", [])]
    if record.get("name") == robot.name and planned == robot.dofs():
        if record.get("sha256") not in (None, robot.sha256()):
            print(f"note: {robot.path} changed since {plan_path} was planned (sha256 differs); "
                  "its degrees of freedom are the same.", file=sys.stderr)
        return
    dofs = ", ".join(f"{t} {d}" for t, d in planned)
    raise PlanRefused(
        f"{plan_path} was planned for the robot '{record.get('name')}' ({dofs}), not "
        f"'{robot.name}' ({robot.path}). Plan for this robot: set `robot: {robot.path}` in "
        f"the scenario (paths are relative to the scenario file), or run `drake-cath plan "
        f"--scenario SCENARIO --robot {robot.path} --out DIR`; or execute with --robot "
        f"{record.get('file')}.")


def parse_ports(values: list[str], robot) -> dict[str, str]:
    names = [c.name for c in robot.controllers]
    if len(values) == 1 and "=" not in values[0] and len(names) == 1:
        return {names[0]: values[0]}
    ports = {}
    for value in values:
        name, sep, port = value.partition("=")
        if not sep or name not in names:
            raise DrakeCathError(f"--port {value}: the robot {robot.name} has boards {names}; "
                                 "give --port BOARD=PORT for each.")
        ports[name] = port
    if sorted(ports) != sorted(names):
        raise DrakeCathError(f"the robot {robot.name} has boards {names}; give --port "
                             f"BOARD=PORT for each (got {sorted(ports)}).")
    return ports


def _miss(plan) -> str:
    result = plan.result
    text = f"result.reached is false; the tip ends {result.get('tip_error_mm')} mm from the " \
           f"target"
    tolerance = (plan.goal or {}).get("tolerance_mm")
    if tolerance is not None:
        text += f", outside the {tolerance} mm goal"
    if result.get("stop_reason"):
        text += f" ({result['stop_reason']})"
    return text


def run_plan(program, session, resume, args, confirm) -> tuple[int, dict[str, list[float]]]:
    """The executor (PlanRun) with a progress bar: settings check, V(0) or resume, the run."""
    console = Console(stderr=True)
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TextColumn("{task.fields[where]}"), TimeElapsedColumn(), console=console,
                  transient=False) as progress:
        task = progress.add_task("sub-steps", total=program.num_moves, where="")

        def on_status(board, status):
            progress.update(task, where=f"[{board}] {status.state}")

        def on_move(move, statuses):
            progress.update(task, completed=move.index, where=f"{move.label} done")

        plan_run = PlanRun(program, session.clients, session.log,
                           character_counting=args.character_counting,
                           ack_margin_s=args.ack_margin, on_move=on_move, on_status=on_status)
        plan_run.require_settings()
        first = plan_run.prepare(resume, args.rezeroed, confirm)
        progress.update(task, completed=first - 1)
        plan_run.run(first)
    return first, plan_run.final_wpos


def _execute(program, session, resume, args, confirm, log_path, runner: Runner) -> int:
    where = "--simulator" if args.simulator else " ".join(f"--port {n}={p}" for n, p in
                                                         session.ports.items())
    hint = f"Resume: drake-cath execute {args.plan} {where} --resume {log_path}"
    if args.robot:
        hint += f" --robot {args.robot}"
    started = time.monotonic()
    try:
        first, final_wpos = runner(program, session, resume, args, confirm)
    except ExecutionInterrupted as e:
        print(f"drake-cath {getattr(args, 'command', 'execute')}: {e} "
              f"{_resume_hint(hint, log_path)}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except ActuationError as e:
        if getattr(e, "stop", None) is not None:  # stopped in motion: say how to go on
            e.args = (f"{e} {_resume_hint(hint, log_path)}",)
        raise
    final = program.target(program.num_moves)
    reached = []
    for c in program.robot.controllers:
        here = final_wpos[c.name]
        reached.append(f"[{c.name}] " + " ".join(
            f"{a.grbl_axis}={v:.4f} (plan {t:.4f})" for a, v, t in
            zip(c.axes, here, final[c.name])))
    print(f"done: sub-steps {first}..{program.num_moves} in {time.monotonic() - started:.1f} s; "
          f"final {', '.join(reached)}; log {log_path}")
    return 0


def _resume_hint(hint: str, log_path) -> str:
    state = resume_state(read_log(log_path))
    return f"{hint}{'' if state.position_known else ' --rezeroed'}" + (
        "" if state.position_known else " (after putting the robot back at V(0))")


def _settings(session, apply: bool, confirm) -> int:
    robot, status = session.robot, 0
    for c in robot.controllers:
        client = session.clients[c.name]
        path = robot.settings_path(c)
        wanted = controller_settings(robot, c)
        comments = read_settings_comments(path)
        mismatches = settings_mismatches(wanted, client.read_settings())
        if not mismatches:
            print(f"board '{c.name}': settings match {path} ({len(wanted)} checked)")
            continue
        print(f"board '{c.name}': {len(mismatches)} setting(s) differ from {path}:")
        for n, w, a in mismatches:
            print(f"  ${n}: controller {'absent' if a is None else a}, file {format_setting(w)}"
                  f"  ({comments.get(n, '')})")
        if not apply:
            print("write them with: drake-cath execute --apply-settings --port ...")
            status = 1
            continue
        if not confirm(f"Write {len(mismatches)} setting(s) to board '{c.name}''s EEPROM?"):
            raise PlanRefused("settings not written (not confirmed).")
        for n, w, _ in mismatches:
            client.write_setting(n, format_setting(w))
        left = settings_mismatches(wanted, client.read_settings())
        if left:
            raise ActuationError(f"board '{c.name}' did not take settings "
                                 f"{[n for n, _, _ in left]}: check that it is Idle and runs "
                                 "GRBL 1.1.")
        print(f"board '{c.name}': wrote {len(mismatches)} setting(s); it now matches the file")
    return status


def _show_program(program, args):
    sys.stdout.write(program.text(str(args.plan)))
    print(f"{program.num_steps} plan steps, {program.num_moves} sub-steps, about "
          f"{program.duration_s():.0f} s of motion")


def confirmer(yes: bool):
    """Asks on the terminal, or answers yes with `yes` (--yes); no terminal: refused."""
    def confirm(question: str) -> bool:
        if yes:
            print(f"{question} yes (--yes)")
            return True
        if not sys.stdin.isatty():
            raise PlanRefused("no terminal to confirm on (stdin is not a tty): read the above, "
                              "then rerun with --yes.")
        return input(f"{question} Type 'yes' to continue: ").strip().lower() == "yes"
    return confirm


def user_log_dir() -> Path:
    """Where logs of runs without a plan go: $XDG_DATA_HOME/drake_cath/logs."""
    base = os.environ.get("XDG_DATA_HOME") or Path.home() / ".local" / "share"
    return Path(base) / "drake_cath" / "logs"


def default_log(plan_path: Path | None) -> Path:
    """Beside the plan; without a plan (settings only) in the user's data folder, never in
    the current directory."""
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y%m%dT%H%M%SZ")
    base = plan_path.parent if plan_path else user_log_dir()
    stem = plan_path.stem if plan_path else "settings"
    return base / f"{stem}-run-{stamp}.jsonl"
