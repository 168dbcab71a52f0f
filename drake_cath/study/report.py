"""The study's results: tolerance ranges, study.json / study.csv, figures and the summary table.

A tolerance range is the contiguous interval of successful one-axis grid points around the
nominal point (the paper's reading of its table): walk from 0 outward on each side and stop
at the first failure. The range is null when the nominal point itself fails. `open_lo` /
`open_hi` say the range reaches the end of the grid (the true limit lies beyond it).
"""

import csv
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from rich.table import Table  # noqa: E402

from drake_cath.study.grid import (  # noqa: E402
    AXES,
    AXIS_LABELS,
    FRICTION_AXIS,
    PAPER_RANGES,
    STUDY_AXES,
    TOOL_AXES,
)

CSV_COLUMNS = ("a_mm", "b_mm", "alpha_deg", "mu", "group", "success", "failure", "tip_error_mm",
               "steps_run", "steps", "max_penetration_mm", "seconds")
UNITS = {"a_mm": "mm", "b_mm": "mm", "alpha_deg": "°", "mu": ""}


def axis_rows(rows, axis: str) -> list[dict]:
    """The one-axis sweep of `axis` (the others at 0), sorted by its value."""
    others = [a for a in STUDY_AXES if a != axis]
    chosen = [r for r in rows if all(abs(r.get(o, 0.0)) < 1e-9 for o in others)
              and not r.get("truth_tools")]
    return sorted(chosen, key=lambda r: r[axis])


def tolerance_range(rows, axis: str, key: str = "success"):
    """(lo, hi, open_lo, open_hi) of the contiguous success interval around 0, or None;
    `key`: the row's success criterion (point_success: the paper's, beside a branch goal)."""
    line = axis_rows(rows, axis)
    values = [r[axis] for r in line]
    zero = next((i for i, v in enumerate(values) if abs(v) < 1e-9), None)
    if zero is None or not line[zero].get(key):
        return None
    hi = zero
    while hi + 1 < len(line) and line[hi + 1].get(key):
        hi += 1
    lo = zero
    while lo - 1 >= 0 and line[lo - 1].get(key):
        lo -= 1
    return values[lo], values[hi], lo == 0, hi == len(line) - 1


def tolerance_ranges(rows, key: str = "success") -> dict:
    """Per axis; μ only when it was swept."""
    out = {}
    for axis in _axes_of(rows):
        r = tolerance_range(rows, axis, key)
        out[axis] = None if r is None else [r[0], r[1]]
    return out


def tool_outcomes(rows) -> dict:
    """A tool-parameter axis's points (study.grid.ToolPoint): value -> success, in order."""
    out = {}
    for r in rows:
        if r.get("truth_tools"):
            out.setdefault(r["group"], {})[r[r["group"]]] = bool(r["success"])
    return {k: dict(sorted(v.items())) for k, v in out.items()}


def _axes_of(rows) -> tuple:
    return STUDY_AXES if len(axis_rows(rows, FRICTION_AXIS)) > 1 else AXES


def range_details(rows) -> dict:
    out = {}
    for axis in _axes_of(rows):
        r = tolerance_range(rows, axis)
        swept = len(axis_rows(rows, axis)) > 1
        out[axis] = {"swept": swept, "range": None if r is None else [r[0], r[1]],
                     "open_lo": bool(r and r[2]), "open_hi": bool(r and r[3])}
    return out


def failure_counts(rows) -> dict:
    counts = {}
    for r in rows:
        kind = "success" if r["success"] else _failure_kind(r["failure"])
        counts[kind] = counts.get(kind, 0) + 1
    return counts


def _failure_kind(text: str) -> str:
    if text.startswith("entered "):
        return "entered " + text.split()[1]
    for kind in ("stalled", "solver failed", "start outside lumen", "worker crashed",
                 "worker error", "replan found no plan"):
        if text.startswith(kind):
            return kind
    return text


def format_range(r, axis: str, details: dict | None = None) -> str:
    if r is None:
        return "none (fails at 0)"
    unit = UNITS[axis]
    lo = f"{r[0]:+g}" if r[0] else "0"
    hi = f"{r[1]:+g}" if r[1] else "0"
    if details and details.get("open_lo"):
        lo = f"≤{lo}"
    if details and details.get("open_hi"):
        hi = f"≥{hi}"
    return f"[{lo}, {hi}] {unit}"


def write_results(out: Path, header: dict, rows: list[dict]) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    document = {"format": "drake_cath.study.cli/1", "units": {"length": "mm", "angle": "deg"},
                **header, "tolerance_ranges": tolerance_ranges(rows),
                "range_details": range_details(rows), "paper_ranges": PAPER_RANGES,
                "outcomes": failure_counts(rows), "rows": rows}
    if any(r.get("truth_tools") for r in rows):
        document["truth_tools"] = tool_outcomes(rows)
    if any("point_success" in r for r in rows):  # a branch goal: the point criterion beside
        document["point_tolerance_ranges"] = tolerance_ranges(rows, "point_success")
    (out / "study.json").write_text(json.dumps(document, indent=1))
    with open(out / "study.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, CSV_COLUMNS, extrasaction="ignore")
        writer.writeheader()
        for r in rows:
            writer.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in CSV_COLUMNS})
    return document


def plot_axes(rows, out_path: Path, title: str, tolerance_mm: float):
    """Success against each parameter: the final tip error per one-axis point."""
    swept = [a for a in STUDY_AXES if len(axis_rows(rows, a)) > 1]
    fig, axes = plt.subplots(1, max(1, len(swept)), figsize=(4.2 * max(1, len(swept)), 3.6),
                             squeeze=False)
    for ax, axis in zip(axes[0], swept):
        line = axis_rows(rows, axis)
        r = tolerance_range(rows, axis)
        if r is not None:
            ax.axvspan(r[0], r[1], color="tab:green", alpha=0.12, label="tolerance range")
        for kind, color, marker in (("success", "tab:green", "o"), ("stalled", "tab:orange", "v"),
                                    ("entered", "tab:red", "x"), ("other", "tab:gray", "s")):
            pts = [(x[axis], _error(x)) for x in line if _plot_kind(x) == kind]
            if pts:
                ax.plot(*zip(*pts), marker, color=color, ls="none",
                        label={"entered": "entered an avoid region",
                               "other": "no final tip (start outside, solver, crash)"}
                        .get(kind, kind))
        ax.axhline(tolerance_mm, color="k", lw=0.8, ls="--", label="target tolerance")
        if axis in PAPER_RANGES:
            lo, hi = PAPER_RANGES[axis]
            ax.axvline(lo, color="tab:blue", lw=0.8, ls=":")
            ax.axvline(hi, color="tab:blue", lw=0.8, ls=":", label="paper's range")
        ax.set_xlabel(AXIS_LABELS[axis])
        ax.set_ylabel("final tip error (mm)")
        ax.set_yscale("log")
        ax.set_ylim(0.05, 500.0)
    axes[0][0].legend(fontsize=6, loc="lower left")
    fig.suptitle(title + ": final tip error per one-axis grid point", fontsize=9)
    fig.tight_layout()
    fig.savefig(out_path, dpi=120)
    plt.close(fig)
    return out_path


def _plot_kind(row) -> str:
    if row["success"]:
        return "success"
    if row["tip_error_mm"] is None:
        return "other"
    return "entered" if row["failure"].startswith("entered") else "stalled" \
        if row["failure"].startswith("stalled") else "other"


def _error(row) -> float:
    # Points without a final tip are drawn at the top of the plot.
    return max(0.06, row["tip_error_mm"]) if row["tip_error_mm"] is not None else 300.0


def plot_heatmaps(rows, out_path: Path, title: str):
    """One heat map per joint pair: success (green) / failure (red), tip error written in."""
    pairs = sorted({r["group"] for r in rows if "+" in r["group"]})
    if not pairs:
        return None
    fig, axes = plt.subplots(1, len(pairs), figsize=(4.6 * len(pairs), 4.2), squeeze=False)
    for ax, group in zip(axes[0], pairs):
        first, second = group.split("+")
        rest = [a for a in STUDY_AXES if a not in (first, second)]
        cells = [r for r in rows if all(abs(r.get(a, 0.0)) < 1e-9 for a in rest)
                 and not r.get("truth_tools")]
        # The lattice: the pair's own points, plus the 0 lines its one-axis sweeps supplied.
        xs = sorted({r[first] for r in rows if r["group"] == group} | {0.0})
        ys = sorted({r[second] for r in rows if r["group"] == group} | {0.0})
        grid = np.full((len(ys), len(xs)), np.nan)
        for r in cells:
            if r[first] in xs and r[second] in ys:
                i, j = ys.index(r[second]), xs.index(r[first])
                grid[i, j] = 1.0 if r["success"] else 0.0
                e = r["tip_error_mm"]
                ax.text(j, i, "-" if e is None else f"{e:.0f}", ha="center", va="center",
                        fontsize=6)
        ax.imshow(grid, origin="lower", cmap="RdYlGn", vmin=0, vmax=1, aspect="auto")
        ax.set_xticks(range(len(xs)), [f"{v:g}" for v in xs], fontsize=7)
        ax.set_yticks(range(len(ys)), [f"{v:g}" for v in ys], fontsize=7)
        ax.set_xlabel(AXIS_LABELS[first])
        ax.set_ylabel(AXIS_LABELS[second])
        ax.set_title(f"{', '.join(a for a in rest if a != FRICTION_AXIS)} = 0 (numbers: final "
                     "tip error, mm)", fontsize=8)
    fig.suptitle(title + ": success (green) / failure (red)", fontsize=9)
    fig.tight_layout()
    fig.savefig(out_path, dpi=120)
    plt.close(fig)
    return out_path


def summary_table(columns: dict[str, dict], title: str):
    """The paper's form, e.g. 'a ∈ [-5, +10] mm', for each study beside the paper's."""
    table = Table(title=title)
    table.add_column("parameter")
    table.add_column("paper (phantom)")
    for name in columns:
        table.add_column(name)
    symbols = {"a_mm": "a (lateral)", "b_mm": "b (axial)", "alpha_deg": "α (rotation)"}
    for axis in AXES:
        cells = [format_range(list(PAPER_RANGES[axis]), axis)]
        for document in columns.values():
            details = document["range_details"][axis]
            cells.append(format_range(details["range"], axis, details) if details["swept"]
                         else "not swept")
        table.add_row(symbols[axis], *cells)
    for axis in AXES:  # a branch goal's study: the paper's point criterion beside it
        if all("point_tolerance_ranges" not in d for d in columns.values()):
            break
        cells = [format_range(d["point_tolerance_ranges"][axis], axis)
                 if d.get("point_tolerance_ranges") else "" for d in columns.values()]
        table.add_row(f"{symbols[axis]}, point goal", "", *cells)
    for key in TOOL_AXES:  # tool-parameter truth axes: which values succeed
        if all(key not in d.get("truth_tools", {}) for d in columns.values()):
            continue
        cells = [", ".join(f"{v:g} {'ok' if ok else 'fail'}" for v, ok in
                           d.get("truth_tools", {}).get(key, {}).items())
                 for d in columns.values()]
        table.add_row(f"tools: {key}", "", *cells)
    for key, label in (("points", "grid points"), ("successes", "successes")):
        table.add_row(label, "", *[str(_count(d, key)) for d in columns.values()])
    return table


def _count(document, key):
    rows = document["rows"]
    return len(rows) if key == "points" else sum(r["success"] for r in rows)
