"""`drake-cath CMD` imports only the module that registers CMD (drake_cath.cli)."""

import argparse
import importlib

from drake_cath.cli import COMMAND_MODULES, build_parser


def test_each_command_is_registered_by_the_module_the_cli_imports_for_it():
    """`drake-cath CMD` imports only COMMAND_MODULES[CMD]: that module must register CMD."""
    for command, module in COMMAND_MODULES.items():
        subparsers = argparse.ArgumentParser().add_subparsers(dest="command")
        importlib.import_module(module).register(subparsers)
        assert command in subparsers.choices, (command, module)
    everything = build_parser()._subparsers._group_actions[0].choices
    assert set(everything) == set(COMMAND_MODULES)
