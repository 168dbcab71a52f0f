"""The `drake-cath` command. Each subcommand lives beside the code it drives and exposes
`register(subparsers)`; user errors print as one line and exit 2, never as a traceback."""

import argparse
import importlib
import sys

from drake_cath.core.errors import DrakeCathError

COMMAND_MODULES = (
    "drake_cath.statics.validation",
    "drake_cath.anatomy.cli",
    "drake_cath.planning.cli",
    "drake_cath.actuation.cli",
    "drake_cath.study.cli",
    "drake_cath.bench",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="drake-cath", description=__doc__.split(".")[0])
    subparsers = parser.add_subparsers(dest="command", required=True)
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name == name:  # not built yet
                continue
            raise
        module.register(subparsers)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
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
