"""`drake-cath anatomy inspect PATH.yaml [--json] [--png FILE]`: what the loader found and fixed.

Reports units, triangle count, watertightness, winding (found and fixed), volume, bounding
box, branches with radii and every landmark's exact signed distance to the wall (mm,
positive inside). The PNG shows coronal and sagittal projections of the vessels near the
landmarks, with centerlines and labelled landmarks.
"""

import json
import sys
import time
import warnings
from pathlib import Path

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import PolyCollection

from drake_cath.anatomy import intake, mesh_io, prepare
from drake_cath.anatomy.anatomy import Anatomy, load_anatomy
from drake_cath.anatomy.bench import wall_points
from drake_cath.anatomy.centerlines import (branch_radii, centerline_polylines,
                                            stdout_to_stderr)
from drake_cath.anatomy.branches import branch_map
from drake_cath.anatomy.spec import load_anatomy_spec
from drake_cath.core.errors import ConfigError, DrakeCathError
from drake_cath.core.goal_defaults import DEFAULT_DEPTH_MM
from drake_cath.core.units import MM
from drake_cath.planning.targets import (
    DEFAULT_INITIAL_INSERTION_MM,
    DEFAULT_TOOLS,
    tools_reach_mm,
)

# Planned insertions are whole segments of the default scenario's 1.25 mm.
SEGMENT_MM = 1.25
# The initial insertion leaves this much of the travel spare at the default target.
REACH_MARGIN_MM = 5.0


def register(subparsers):
    p = subparsers.add_parser("anatomy", help="inspect and check an anatomy YAML and its mesh")
    sub = p.add_subparsers(dest="anatomy_command", required=True)
    q = sub.add_parser("inspect", help="mesh checks, repairs, branches and landmark distances")
    q.add_argument("yaml", help="anatomy YAML (models/anatomy/*.yaml)")
    q.add_argument("--json", action="store_true", help="print one JSON object")
    q.add_argument("--png", metavar="FILE", help="write coronal and sagittal views here")
    q.add_argument("--sdf", action="store_true",
                   help="also build (or load from the cache) the smooth signed distance and "
                        "check it against the exact mesh distance near the wall")
    q.set_defaults(func=run)
    r = sub.add_parser("prepare", help="a patient's vessel surface to an anatomy YAML: end "
                                       "points, VMTK centrelines, labels and landmarks")
    r.add_argument("mesh", help="the vessel surface (STL, OBJ, PLY, VTP or VTK)")
    r.add_argument("--out", required=True, help="anatomy YAML to write")
    r.add_argument("--units", default="auto", choices=intake.UNITS,
                   help="the mesh's length unit (auto: from the anatomy's size)")
    r.add_argument("--frame", default="mesh", choices=prepare.FRAMES,
                   help="RAS or LPS (3D Slicer's conventions: superior is +z), or mesh "
                        "(unknown: superior is inferred from the arch)")
    r.add_argument("--labels", default="",
                   help="rename automatic labels, e.g. extra_3=LVA,RSA=RCCA")
    r.add_argument("--target", default="LCCA", help="the YAML's target branch (LCCA)")
    r.add_argument("--png", metavar="FILE", help="review figure (default: beside --out)")
    r.add_argument("--json", action="store_true", help="print the summary as JSON")
    r.set_defaults(func=run_prepare)


def branch_report(anatomy: Anatomy) -> tuple[list[dict], str]:
    """Branch radii from the centrelines (VMTK's, or the YAML's Slicer files) when they can
    be had, else from the YAML branch points (their inscribed radius measured on the mesh)."""
    try:
        with stdout_to_stderr():
            rows = branch_radii(anatomy)
        return relabel_by_branch_map(anatomy, [
            {k: (float(v) if k == "radius_mm" else v) for k, v in row.items()}
            for row in rows]), "drake_cath.anatomy.centerlines"
    except DrakeCathError as e:
        source = f"unavailable ({e})"
    rows = []
    for b in anatomy.spec.branches:
        row = {"name": b.name, "radius_mm": b.radius_mm}
        if b.point:
            inscribed = anatomy._exact_A(np.array([b.point], float) * MM)[0] / MM
            row["point_mm"] = [float(x) for x in b.point]
            row["inscribed_radius_mm"] = round(float(inscribed), 3)
            if row["radius_mm"] is None:
                row["radius_mm"] = row["inscribed_radius_mm"]
        rows.append(row)
    return rows, source


def relabel_by_branch_map(anatomy: Anatomy, rows: list[dict]) -> list[dict]:
    """Every VMTK line runs from the start, so a point on their shared trunk (the descending
    aorta) is as near to each: name each row's centreline by the YAML's branch labels (the
    nearest labelled centreline) when it has them."""
    branches = anatomy.branches
    if branches is None:
        return rows
    for row in rows:
        if row.get("point_mm"):
            k, _ = branches.label(np.asarray(row["point_mm"], float)[None])
            row["centerline"] = branches.names[int(k[0])]
    return rows


def inspect_report(anatomy: Anatomy) -> dict:
    r = anatomy.report
    branches, centerlines = branch_report(anatomy)
    points = anatomy.landmarks_A()
    distances = anatomy.landmark_distances_m()
    return {
        "name": anatomy.spec.name,
        "mesh": r.path,
        "sha256": anatomy.sha256,
        "units": r.units,
        "triangles": r.triangles,
        "watertight": r.watertight,
        "winding": r.winding,
        "volume_mm3": round(r.volume_mm3, 3),
        "bbox_mm": [[round(x, 3) for x in row] for row in r.bbox_mm],
        "repairs": r.repairs,
        "warnings": r.warnings,
        "centerlines": centerlines,
        "branches": branches,
        "landmarks": {name: {"point_mm": [round(float(x), 3) for x in points[name] / MM],
                             "signed_distance_mm": round(distances[name] / MM, 3)}
                      for name in points},
    }


def sdf_report(anatomy: Anatomy, points: int = 5000) -> dict:
    """The smooth field's resolution and its error against the exact distance at random
    points within 3 mm of the wall (both sides) in the region the tools can reach."""
    field = anatomy.field
    p = wall_points(anatomy, points)
    error = anatomy.lumen.signed_distance(p)[0] - anatomy.exact_signed_distance(p)
    return {"spacing_mm": round(field.h / MM, 4), "band_mm": round(field.band / MM, 3),
            "active_bricks": field.stats.active_bricks,
            "build_s": round(field.stats.build_s, 2), "from_cache": field.stats.from_cache,
            "points": len(p), "max_abs_error_mm": round(float(np.max(np.abs(error))) / MM, 4),
            "max_overestimate_mm": round(float(np.max(error)) / MM, 4)}


def _view_axes(anatomy: Anatomy) -> np.ndarray:
    """Rows: left-right, anterior-posterior, superior, estimated from the landmarks: superior
    is the insertion direction (up the descending aorta), left-right the main spread of the
    branch and target points across it."""
    up = np.asarray(anatomy.spec.start.direction, float)
    up /= np.linalg.norm(up)
    pts = np.array([p for n, p in anatomy.landmarks_A().items() if n != "start"])
    flat = pts - pts.mean(axis=0)
    flat -= np.outer(flat @ up, up)
    if len(pts) >= 2 and np.linalg.norm(flat) > 1e-9:
        lr = np.linalg.svd(flat, full_matrices=False)[2][0]
    else:
        lr = np.eye(3)[int(np.argmin(np.abs(up)))]
    lr -= (lr @ up) * up
    lr /= np.linalg.norm(lr)
    # Point it to the patient's left: the LSA arises left of the BCA, the descending aorta
    # lies left of the arch's branches.
    named = {b.name: np.asarray(b.point, float) for b in anatomy.spec.branches if b.point}
    if "LSA" in named and "BCA" in named:
        leftward = named["LSA"] - named["BCA"]
    else:
        leftward = np.asarray(anatomy.spec.start.point, float) - pts.mean(axis=0)
    if leftward @ lr < 0:
        lr = -lr
    return np.array([lr, np.cross(up, lr), up])  # (left, posterior, superior)


def _centerline_curves(anatomy: Anatomy) -> dict[str, np.ndarray]:
    try:
        with stdout_to_stderr():
            return centerline_polylines(anatomy)
    except DrakeCathError:
        return {}


def _grouped(points: dict[str, np.ndarray]) -> dict[tuple, np.ndarray]:
    """Landmarks at the same place (a branch point that is also the target) share a label."""
    groups: dict[tuple, np.ndarray] = {}
    for name, p in points.items():
        for names, q in list(groups.items()):
            if np.linalg.norm(p - q) < 0.5:
                groups[names + (name,)] = groups.pop(names)
                break
        else:
            groups[(name,)] = p
    return groups


def write_png(anatomy: Anatomy, report: dict, path):
    matplotlib.use("Agg")

    axes_A = _view_axes(anatomy)
    points = {n: np.array(v["point_mm"]) for n, v in report["landmarks"].items()}
    lo = np.min(list(points.values()), axis=0) - 35.0
    hi = np.max(list(points.values()), axis=0) + 35.0
    mesh = anatomy.mesh_A
    tri = mesh.vertices[mesh.faces] / MM
    centre = tri.mean(axis=1)
    keep = np.all((centre > lo) & (centre < hi), axis=1)
    curves = _centerline_curves(anatomy)
    fig, views = plt.subplots(1, 2, figsize=(12, 7))
    for ax, (title, (h, v)) in zip(views, [("coronal", (0, 2)), ("sagittal", (1, 2))]):
        proj = tri[keep] @ axes_A[[h, v]].T
        ax.add_collection(PolyCollection(proj, facecolor=(0.85, 0.3, 0.3, 0.04),
                                         edgecolor=(0.6, 0.2, 0.2, 0.05), linewidth=0.3))
        for name, curve in curves.items():
            inside = np.all((curve > lo) & (curve < hi), axis=1)
            if inside.sum() > 1:
                c = curve[inside] @ axes_A[[h, v]].T
                ax.plot(c[:, 0], c[:, 1], "-", color="0.25", linewidth=0.8)
        for names, p in _grouped(points).items():
            q = p @ axes_A[[h, v]].T
            first = names[0]
            colour = {"start": "tab:green", "target": "tab:blue"}.get(
                first, "tab:orange" if first.startswith("avoid") else "0.1")
            ax.plot(*q, "o", color=colour, markersize=5)
            distance = report["landmarks"][first]["signed_distance_mm"]
            ax.annotate(f"{' = '.join(names)} ({distance:.1f})", q, fontsize=7,
                        xytext=(4, 4), textcoords="offset points")
        d = np.asarray(anatomy.spec.start.direction, float) @ axes_A[[h, v]].T
        s = points["start"] @ axes_A[[h, v]].T
        ax.annotate("", s + 20 * d, s, arrowprops=dict(arrowstyle="->", color="tab:green"))
        ax.autoscale_view()
        ax.set_aspect("equal")
        ax.set_title(f"{report['name']}: {title} (labels: signed distance, mm)")
        ax.set_xlabel({0: "patient right → left (mm)", 1: "anterior → posterior (mm)"}[h])
        ax.set_ylabel("superior (mm, along the start direction)")
    fig.text(0.01, 0.01, f"centerlines: {report['centerlines'] if curves else 'unavailable'}; "
                         f"winding: {report['winding']}; {report['triangles']} triangles; "
                         f"view axes estimated from the landmarks", fontsize=8)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    plt.close(fig)


def run(args) -> int:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        anatomy = load_anatomy(args.yaml)
    for w in caught:
        print(f"drake-cath anatomy: warning: {w.message}", file=sys.stderr)
    report = inspect_report(anatomy)
    if getattr(args, "sdf", False):
        report["sdf"] = sdf_report(anatomy)
    if args.png:
        write_png(anatomy, report, args.png)
    if args.json:
        print(json.dumps(report, indent=1))
        return 0
    print(f"{report['name']}: {report['mesh']}")
    for key in ("units", "triangles", "watertight", "winding", "volume_mm3", "bbox_mm"):
        print(f"  {key:12s} {report[key]}")
    for text in report["repairs"]:
        print(f"  repaired     {text}")
    print(f"  centerlines  {report['centerlines']}")
    for b in report["branches"]:
        print(f"  branch       {b['name']:18s} radius {b['radius_mm']} mm")
    for name, v in report["landmarks"].items():
        print(f"  landmark     {name:24s} {v['signed_distance_mm']:8.3f} mm inside")
    for key, value in report.get("sdf", {}).items():
        print(f"  sdf          {key:22s} {value}")
    if args.png:
        print(f"  wrote        {args.png}")
    return 0


def _parse_labels(text: str) -> dict:
    mapping = {}
    for item in filter(None, (t.strip() for t in text.split(","))):
        old, sep, new = item.partition("=")
        if not sep or not old.strip() or not new.strip():
            raise ConfigError(f"--labels '{item}': give OLD=NEW pairs, e.g. extra_3=LVA.")
        mapping[old.strip()] = new.strip()
    return mapping


def _initial_insertion(distance_mm: float, straight_mm: float) -> tuple[float, str]:
    """The shortest V(0) insertion (whole segments, at least the default) that reaches the
    default target with REACH_MARGIN_MM of travel spare, within the straight clearance."""
    travel = tools_reach_mm(0.0)
    need = max(DEFAULT_INITIAL_INSERTION_MM, np.ceil(
        (distance_mm - travel + REACH_MARGIN_MM) / SEGMENT_MM) * SEGMENT_MM)
    cap = np.floor(straight_mm / SEGMENT_MM) * SEGMENT_MM
    if need <= cap:
        return float(need), ""
    return float(max(cap, 0.0)), (f"the default target is {distance_mm:.0f} mm from the start "
                                  f"but the straight tools fit only {straight_mm:.0f} mm in "
                                  f"before the wall: the tools reach "
                                  f"{cap + travel:.0f} mm; move the start nearer")


def run_prepare(args) -> int:
    started = time.perf_counter()
    out = Path(args.out)
    got = intake.read_patient_mesh(args.mesh, args.units)
    superior = np.array([0.0, 0.0, 1.0]) if args.frame in ("RAS", "LPS") else None
    with stdout_to_stderr():
        prep = prepare.prepare(got.mesh_mm, superior, digest=mesh_io.mesh_digest(got.mesh_mm))
    prepare.frame_notes(prep, args.frame)
    if args.labels:
        prepare.rename(prep, _parse_labels(args.labels))
    mesh_path = Path(args.mesh)
    out.parent.mkdir(parents=True, exist_ok=True)
    if got.repaired:
        mesh_path = out.with_name(out.stem + "_repaired.stl")
        got.mesh_mm.export(mesh_path)
        got.notes.append(f"the repaired surface is {mesh_path.name} (mm); the YAML uses it")
    data = prepare.anatomy_dict(prep, mesh_path, out, got.units, target=args.target)
    out.write_text(prepare.yaml_text(data, prep, got.notes))
    # Distances as `plan --target` measures them, on the labels just written.
    spec = load_anatomy_spec(out)
    branches = branch_map(spec)
    start = np.asarray(prep.start_mm)
    distances = {n: branches.path_length_mm(start, n, DEFAULT_DEPTH_MM)
                 for n in prepare.ARCH_BRANCHES if branches.has(n)}
    if args.target in branches.names and args.target not in distances:
        distances[args.target] = branches.path_length_mm(start, args.target,
                                                         DEFAULT_DEPTH_MM)
    initial, short = _initial_insertion(distances[args.target], prep.straight_mm)
    if short:
        prep.warnings.append(short)
    data["start"]["initial_insertion_mm"] = initial
    reach = tools_reach_mm(initial)
    prep.evidence.append(f"initial insertion {initial:g} mm (straight clearance "
                         f"{prep.straight_mm:.0f} mm): the tools ({', '.join(DEFAULT_TOOLS)}) "
                         f"reach {reach:.1f} mm along the lumen")
    out.write_text(prepare.yaml_text(data, prep, got.notes))
    png = Path(args.png) if args.png else out.with_suffix(".png")
    prepare.review_png(prep, got.mesh_mm, png, out.stem)
    rows = prepare.summary_rows(prep, distances, reach)
    summary = dict(yaml=str(out), mesh=str(mesh_path), units=got.units, frame=args.frame,
                   bovine=prep.labels.bovine, superior=[round(float(x), 4) for x in
                                                        prep.superior],
                   start_mm=[round(float(x), 2) for x in prep.start_mm],
                   initial_insertion_mm=initial, reach_mm=reach, branches=rows,
                   notes=got.notes, evidence=prep.evidence, warnings=prep.warnings,
                   png=str(png), seconds=round(time.perf_counter() - started, 1))
    if args.json:
        print(json.dumps(summary, indent=1))
        return 0
    for line in got.notes + prep.evidence:
        print(f"  {line}")
    print(f"  {'branch':9s} {'parent':8s} {'radius':>7s} {'usable':>7s} {'to target':>10s}  "
          f"reach {reach:.1f} mm")
    for row in rows:
        path = row.get("path_to_target_mm")
        print(f"  {row['branch']:9s} {row['parent']:8s} {row['radius_mm']:7.1f} "
              f"{row['usable_length_mm']:7.1f} "
              + (f"{path:10.1f}  {'ok' if row['within_reach'] else 'BEYOND REACH'}"
                 if path is not None else f"{'-':>10s}"))
    for w in prep.warnings:
        print(f"drake-cath anatomy: warning: {w}", file=sys.stderr)
    print(f"  wrote {out} and {png} ({summary['seconds']} s)")
    return 0
