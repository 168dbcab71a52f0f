"""The `drake-cath` command. Each subcommand lives beside the code it drives and exposes
`register(subparsers)`; user errors print as one line and exit 2, never as a traceback."""

import argparse
import importlib
import logging
import sys
import warnings

from drake_cath.core.errors import DrakeCathError, DrakeCathWarning

# Each subcommand and the module that registers it. Only the chosen command's module is
# imported (the others cost seconds of start-up); `--help` and unknown commands import all.
COMMAND_MODULES = {
    "validate": "drake_cath.statics.validation",
    "anatomy": "drake_cath.anatomy.cli",
    "plan": "drake_cath.planning.cli",
    "forces": "drake_cath.planning.friction_replay",
    "execute": "drake_cath.actuation.cli",
    "study": "drake_cath.study.cli",
    "run": "drake_cath.loop.cli",
    "bench": "drake_cath.bench",
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="drake-cath", description=__doc__.split(".")[0])
    subparsers = parser.add_subparsers(dest="command", required=True)
    names = [command] if command in COMMAND_MODULES else list(COMMAND_MODULES)
    for module in dict.fromkeys(COMMAND_MODULES[name] for name in names):
        importlib.import_module(module).register(subparsers)
    return parser


def quiet_libraries(verbose: bool):
    """Drake logs at INFO by default, e.g. "Meshcat listening for connections at http://..."
    for the Meshcat that only records replay.html: a command prints its own progress and
    summary, and Drake's lines only with a subcommand's --verbose. (pydrake routes its C++
    log through Python's `drake` logger.)"""
    logging.getLogger("drake").setLevel(logging.INFO if verbose else logging.WARNING)


def warnings_as_lines(command: str):
    """The project's own warnings as one line each ("drake-cath plan: warning: ..."), not
    Python's file:line form; other libraries' warnings print as Python prints them."""
    python_form = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, DrakeCathWarning):
            print(f"drake-cath {command}: warning: {message}", file=file or sys.stderr)
        else:
            python_form(message, category, filename, lineno, file, line)
    warnings.showwarning = show


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser(argv[0] if argv else None).parse_args(argv)
    quiet_libraries(getattr(args, "verbose", False))
    warnings_as_lines(args.command)
    try:
        return int(args.func(args) or 0)
    except DrakeCathError as e:
        print(f"drake-cath {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"drake-cath {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
