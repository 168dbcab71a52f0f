"""The one-axis grid with tool-parameter error, open loop against closed loop (docs/results.md):

    python -m drake_cath.loop.tool_grid --scenario S --plan P --out DIR \\
        [--tools bend_deg=-10,10 ei_scale=0.7,1.3] [--step-mm 5 --step-deg 5] [--workers 2]

Each tool error (loop.truth.TruthSpec's ei_scale / bend_deg / hub_loss, one at a time) is
combined with every point of the one-axis grid (a, b to ±15 mm, α to ±15°), and each point is
run open loop (the plan replayed, the truth tools) and closed loop (loop.study_point), in the
study's worker pool. Rows go to DIR/rows.jsonl as they come (a stopped run keeps them);
`--table` prints the ranges from that file: the contiguous successes around 0 on each axis,
beside the paper's.
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np

from drake_cath.study.execution import WorldSource, run_pool, run_serial
from drake_cath.study.grid import AXES, PAPER_RANGES, PerturbationFrame, ToolPoint, \
    parse_truth_tools


def points_for(tool: str, value: float, step_mm: float, step_deg: float, span: float = 15.0):
    out = {(0.0, 0.0, 0.0)}
    for axis, step in zip(AXES, (step_mm, step_mm, step_deg)):
        for v in np.arange(-span, span + 1e-9, step):
            p = [0.0, 0.0, 0.0]
            p[AXES.index(axis)] = round(float(v), 6)
            out.add(tuple(p))
    # Nearest the nominal first: the ranges are read outward from 0.
    return [ToolPoint(a, b, al, tool, value) for a, b, al in
            sorted(out, key=lambda p: (abs(p[0]) + abs(p[1]) + abs(p[2]), p))]


def ranges(rows, tool: str, value: float, mode: str) -> dict:
    chosen = [r for r in rows if r["tool"] == tool and abs(r["value"] - value) < 1e-9
              and r["mode"] == mode]
    out = {}
    for axis in AXES:
        others = [a for a in AXES if a != axis]
        line = sorted((r for r in chosen if all(abs(r[o]) < 1e-9 for o in others)),
                      key=lambda r: r[axis])
        values = [r[axis] for r in line]
        zero = next((i for i, v in enumerate(values) if abs(v) < 1e-9), None)
        if zero is None:
            out[axis] = "not run"
            continue
        if not line[zero]["success"]:
            out[axis] = None
            continue
        lo = hi = zero
        while hi + 1 < len(line) and line[hi + 1]["success"]:
            hi += 1
        while lo - 1 >= 0 and line[lo - 1]["success"]:
            lo -= 1
        out[axis] = (values[lo], values[hi], lo == 0, hi == len(line) - 1)
    return out


def _text(r) -> str:
    if r is None:
        return "none"
    if isinstance(r, str):
        return r
    lo, hi, open_lo, open_hi = r
    return f"[{'≤' if open_lo else ''}{lo:+g}, {'≥' if open_hi else ''}{hi:+g}]"


def table(rows) -> str:
    lines = ["| tool error | axis | paper | open loop | closed loop |", "|---|---|---|---|---|"]
    for tool, value in sorted({(r["tool"], r["value"]) for r in rows}):
        o, c = ranges(rows, tool, value, "open"), ranges(rows, tool, value, "closed")
        for axis in AXES:
            paper = PAPER_RANGES.get(axis)
            lines.append(f"| {tool} = {value:g} | {axis} | "
                         f"{_text((*paper, False, False)) if paper else ''} | "
                         f"{_text(o[axis])} | {_text(c[axis])} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--scenario", required=True)
    p.add_argument("--plan", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--tools", nargs="*", default=["bend_deg=-10,10", "ei_scale=0.7,1.3"])
    p.add_argument("--step-mm", type=float, default=5.0)
    p.add_argument("--step-deg", type=float, default=5.0)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--modes", nargs="*", default=["open", "closed"])
    p.add_argument("--table", action="store_true", help="print the table of DIR/rows.jsonl")
    args = p.parse_args(argv)
    out = Path(args.out)
    rows_path = out / "rows.jsonl"
    if args.table:
        rows = [json.loads(line) for line in rows_path.read_text().splitlines() if line]
        print(table(rows))
        return 0
    out.mkdir(parents=True, exist_ok=True)
    tool_points = parse_truth_tools(args.tools)
    started = time.perf_counter()
    for mode in args.modes:
        source = WorldSource(str(args.scenario), str(args.plan), PerturbationFrame(),
                             closed_loop=mode == "closed")
        points = [q for t in tool_points
                  for q in points_for(t.group, t.value, args.step_mm, args.step_deg)]

        def on_row(point, row, mode=mode):
            row = {**row, "mode": mode, "tool": point.group, "value": point.value}
            with rows_path.open("a") as f:
                f.write(json.dumps(row, default=float) + "\n")
            print(f"{mode} {point.group}={point.value:g} ({point.a_mm:g}, {point.b_mm:g}, "
                  f"{point.alpha_deg:g}): {'ok' if row['success'] else row['failure'][:100]} "
                  f"[{row.get('seconds', 0):.0f} s, {time.perf_counter() - started:.0f} s]",
                  flush=True)

        if args.workers > 1:
            run_pool(source, points, args.workers, on_row)
        else:
            run_serial(source, points, on_row)
    rows = [json.loads(line) for line in rows_path.read_text().splitlines() if line]
    print(table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
