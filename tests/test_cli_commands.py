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



def test_the_projects_warnings_print_as_one_line(monkeypatch, capsys):
    """An AnatomyWarning (e.g. an inward-wound mesh flipped) prints as one line naming the
    command, without Python's file:line form; other warnings keep Python's form."""
    import warnings

    from drake_cath.anatomy.mesh_io import AnatomyWarning
    from drake_cath.cli import warnings_as_lines

    monkeypatch.setattr(warnings, "showwarning", warnings.showwarning)
    warnings_as_lines("plan")
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        warnings.warn(AnatomyWarning("triangles wind inward; flipped them to outward"))
        warnings.warn(UserWarning("a library's own"))
    err = capsys.readouterr().err.splitlines()
    assert err[0] == "drake-cath plan: warning: triangles wind inward; flipped them to outward"
    assert not any("a library's own" in line for line in err)  # left to Python (pytest here)
