"""`drake-cath bench [SUITE ...] [--json]`: the benchmark suite (a command, not a test).

Each suite runs its baseline in the same process and reports medians with their `ratio`
to that baseline. Suites live beside the code they measure and expose `run(args) -> dict`.
"""

import argparse
import importlib
import json
import os
import platform
import sys
from importlib.metadata import version

import numpy as np
from threadpoolctl import threadpool_info

import drake_cath

SUITES = {
    "statics": "drake_cath.statics.bench",
    "sdf": "drake_cath.anatomy.bench",
    "plan": "drake_cath.planning.bench",
    "study": "drake_cath.study.bench",
}


def machine_info() -> dict:

    try:
        drake_version = version("drake")
    except Exception:  # noqa: BLE001 - informational only
        drake_version = "unknown"
    return {
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "numpy": np.__version__,
        "drake": drake_version,
        "drake_cath": drake_cath.__version__,
        "blas": [{k: i.get(k) for k in ("internal_api", "version", "num_threads",
                                         "threading_layer", "architecture")}
                 for i in threadpool_info()],
    }


def register(subparsers):
    p = subparsers.add_parser("bench", help="run the benchmark suite (medians and ratios)")
    p.add_argument("suites", nargs="*", choices=[*SUITES, []], metavar="SUITE",
                   help=f"which suites (default: all): {', '.join(SUITES)}")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--repeats", type=int, default=5, help="runs per median")
    p.set_defaults(func=run)


def _print_table(name: str, results: dict):
    print(f"\n== {name} ==")
    for case, row in results.items():
        cells = "  ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                          for k, v in row.items()) if isinstance(row, dict) else row
        print(f"  {case:32s} {cells}")


def run(args: argparse.Namespace) -> int:
    chosen = args.suites or list(SUITES)
    report = {"machine": machine_info()}
    for name in chosen:
        try:
            module = importlib.import_module(SUITES[name])
        except ModuleNotFoundError as e:
            if e.name != SUITES[name]:
                raise
            report[name] = {"skipped": "not built yet"}
            continue
        if not args.json:
            print(f"running {name} ...", file=sys.stderr)
        report[name] = module.run(args)
    if args.json:
        print(json.dumps(report, indent=1))
    else:
        print(json.dumps(report["machine"]))
        for name in chosen:
            _print_table(name, report[name])
    return 0
