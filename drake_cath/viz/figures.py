"""plan.png in the spirit of the paper's Fig. 4: two orthogonal projections of the anatomy
(coronal and sagittal for an anatomical frame), the explored configurations' tip positions,
the planned path with its steps numbered, the start, the target and the avoid regions.

The vessels are drawn as a shaded projection of the mesh (painter's algorithm: triangles sorted
far to near, Lambert-shaded by how squarely they face the viewer), so branches in front and
behind read as in a radiograph's road map. Coordinates are the anatomy's frame A (mm).

View axes (drake_cath.viz.views): coronal and sagittal when frame A is anatomical (the
bundled arches), otherwise "up" toward the target from the introducer.
"""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib import patheffects  # noqa: E402
from matplotlib.collections import PolyCollection  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

from drake_cath.core.plan_file import Plan  # noqa: E402
from drake_cath.core.units import MM  # noqa: E402
from drake_cath.viz.views import View, anatomy_views  # noqa: E402

VESSEL_RGB = np.array([0.90, 0.55, 0.52])
PATH_COLOUR = "#1f3a93"
EXPLORED_COLOUR = "#555555"
TARGET_COLOUR = "#1a9641"
AVOID_COLOUR = "#e66101"
START_COLOUR = "#000000"
# Number at most this many steps; longer paths number every k-th step and the last.
MAX_NUMBERED_STEPS = 24
ROI_MARGIN_MM = 12.0


def world_to_anatomy_mm(anatomy, p_W_mm) -> np.ndarray:
    p = np.atleast_2d(np.asarray(p_W_mm, float)) * MM
    return anatomy.X_WAp.inverse().multiply(p.T).T / MM


def _roi(points_A_mm: np.ndarray, mesh_A_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lo = np.maximum(points_A_mm.min(axis=0) - ROI_MARGIN_MM, mesh_A_mm.min(axis=0))
    hi = np.minimum(points_A_mm.max(axis=0) + ROI_MARGIN_MM, mesh_A_mm.max(axis=0))
    return lo, hi


def draw_vessels(ax, view: View, vertices_A_mm, faces, lo, hi):
    """Shaded projection of the triangles with a vertex in the region of interest."""
    in_box = np.all((vertices_A_mm >= lo - 5.0) & (vertices_A_mm <= hi + 5.0), axis=1)
    faces = faces[np.any(in_box[faces], axis=1)]
    tri = vertices_A_mm[faces]  # (F, 3, 3)
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    away = view.depth_sign()
    facing = np.abs(normals[:, view.depth])
    depth = away * tri[:, :, view.depth].mean(axis=1)
    order = np.argsort(-depth)  # far first
    shade = 0.45 + 0.55 * facing[order]
    colours = np.clip(VESSEL_RGB[None, :] * shade[:, None] + 0.25 * (1 - shade[:, None]), 0, 1)
    polygons = np.stack([view.project(t) for t in tri[order].reshape(-1, 3)]).reshape(-1, 3, 2)
    ax.add_collection(PolyCollection(polygons, facecolors=colours, edgecolors=colours,
                                     linewidths=0.15, zorder=1, rasterized=True))


def _number_steps(tips_2d: np.ndarray, min_separation: float) -> list[int]:
    """Steps to label: the last and the first, then every step whose label would not crowd an
    earlier one (at most MAX_NUMBERED_STEPS)."""
    count = len(tips_2d)
    chosen = [count - 1] + ([0] if count > 1 else [])
    for k in range(1, count - 1):
        if len(chosen) >= MAX_NUMBERED_STEPS:
            break
        if np.min(np.linalg.norm(tips_2d[chosen] - tips_2d[k], axis=1)) >= min_separation:
            chosen.append(k)
    return sorted(chosen)


def draw_plan(ax, view: View, plan_A: dict, explored_A_mm: np.ndarray, final_shape_A_mm=None,
              label_separation: float = 3.0):
    """label_separation: the closest two step numbers may sit (mm in the view)."""
    outline = [patheffects.withStroke(linewidth=2.2, foreground="white")]
    if len(explored_A_mm):
        e = view.project(explored_A_mm)
        ax.scatter(e[:, 0], e[:, 1], s=5, c=EXPLORED_COLOUR, alpha=0.55, linewidths=0,
                   zorder=3)
    if final_shape_A_mm is not None:
        s = view.project(final_shape_A_mm)
        ax.plot(s[:, 0], s[:, 1], color="#222222", lw=1.6, zorder=4, path_effects=outline)
    for region in plan_A["avoid"]:
        c = view.project(region["center"])[0]
        ax.add_patch(Circle(c, region["radius_mm"], facecolor=AVOID_COLOUR, alpha=0.25,
                            edgecolor=AVOID_COLOUR, lw=1.2, zorder=2.5))
        ax.add_patch(Circle(c, region["radius_mm"], fill=False, edgecolor=AVOID_COLOUR,
                            lw=1.2, ls="--", zorder=5))
        ax.annotate(region["name"], c, xytext=(region["radius_mm"] + 1.0, 0),
                    textcoords="offset points", fontsize=8, color=AVOID_COLOUR,
                    fontweight="bold", zorder=7, path_effects=outline,
                    xycoords="data", ha="left", va="center")
    target = view.project(plan_A["target"])[0]
    ax.add_patch(Circle(target, plan_A["tolerance_mm"], facecolor=TARGET_COLOUR, alpha=0.25,
                        edgecolor=TARGET_COLOUR, lw=1.2, zorder=2.5))
    ax.plot(*target, marker="*", ms=13, color=TARGET_COLOUR, mec="white", mew=0.8, zorder=8)
    tips = view.project(plan_A["tips"])
    ax.plot(tips[:, 0], tips[:, 1], "-", color=PATH_COLOUR, lw=1.8, zorder=6,
            path_effects=outline)
    ax.plot(tips[:, 0], tips[:, 1], "o", color=PATH_COLOUR, ms=3.5, mec="white", mew=0.6,
            zorder=6.5)
    for k in _number_steps(tips, label_separation):
        ax.annotate(str(k + 1), tips[k], xytext=(7, 5), textcoords="offset points", fontsize=7,
                    color=PATH_COLOUR, ha="center", va="center", zorder=9,
                    bbox=dict(boxstyle="circle,pad=0.15", fc="white", ec=PATH_COLOUR, lw=0.7))
    start = view.project(plan_A["start"])[0]
    ax.plot(*start, marker="^", ms=9, color=START_COLOUR, mec="white", mew=0.8, zorder=8)


def legend_handles(num_explored: int, tolerance_mm: float, has_shape: bool) -> list:
    handles = [
        Line2D([], [], ls="", marker="o", ms=4, color=EXPLORED_COLOUR, alpha=0.7,
               label=f"explored configurations' tips ({num_explored})"),
        Line2D([], [], color=PATH_COLOUR, lw=1.8, marker="o", ms=4,
               label="planned path (tip per step, numbered)"),
        Line2D([], [], ls="", marker="^", ms=8, color=START_COLOUR, label="start (introducer)"),
        Line2D([], [], ls="", marker="*", ms=12, color=TARGET_COLOUR,
               label=f"target, ε = {tolerance_mm:g} mm"),
        Line2D([], [], ls="--", color=AVOID_COLOUR, lw=1.2, label="avoid regions"),
    ]
    if has_shape:
        handles.insert(2, Line2D([], [], color="#222222", lw=1.6, label="final tool shape"))
    return handles


def plot_plan(plan: Plan, anatomy, explored_tips_mm: np.ndarray, path, *,
              final_shape_W_m: np.ndarray | None = None, title: str | None = None) -> Path:
    """Writes the figure to `path` (PNG); explored tips and the plan are in world mm."""
    path = Path(path)
    vertices = anatomy.mesh_A.vertices / MM
    faces = np.asarray(anatomy.mesh_A.faces)
    to_A = lambda p: world_to_anatomy_mm(anatomy, p)  # noqa: E731
    plan_A = {
        "tips": to_A([s.tip_mm for s in plan.steps]),
        "start": to_A(plan.start["point_mm"]),
        "target": to_A(plan.goal["target_mm"]),
        "tolerance_mm": float(plan.goal["tolerance_mm"]),
        "avoid": [{"name": a["name"], "center": to_A(a["center_mm"]),
                   "radius_mm": float(a["radius_mm"])} for a in plan.goal.get("avoid", [])],
    }
    explored = np.asarray(explored_tips_mm, float).reshape(-1, 3)
    explored_A = to_A(explored) if len(explored) else np.zeros((0, 3))
    shape_A = to_A(np.asarray(final_shape_W_m) / MM) if final_shape_W_m is not None else None
    key_points = np.vstack([plan_A["tips"], plan_A["start"], plan_A["target"], explored_A]
                           + [a["center"] + s * a["radius_mm"]
                              for a in plan_A["avoid"] for s in (-1, 1)])
    lo, hi = _roi(key_points, vertices)
    views = anatomy_views(anatomy, np.asarray(plan.start["point_mm"]) * MM,
                          np.asarray(plan.goal["target_mm"]) * MM)

    spans = [(hi - lo)[v.horizontal] for v in views]
    width_in = 11.5
    # Equal aspect: panel height follows the vertical span; title and legend need ~1.6 in.
    height_in = float(np.clip(0.92 * width_in * (hi - lo)[views[0].vertical] / sum(spans) + 1.6,
                              4.5, 12.0))
    fig, axes = plt.subplots(1, 2, figsize=(width_in, height_in), width_ratios=spans,
                             layout="constrained")
    for ax, view in zip(axes, views):
        draw_vessels(ax, view, vertices, faces, lo, hi)
        box = view.project(np.array([lo, hi]))
        draw_plan(ax, view, plan_A, explored_A, shape_A,
                  label_separation=0.024 * np.max(np.abs(box[1] - box[0])))
        ax.set_xlim(np.sort(box[:, 0]))
        ax.set_ylim(np.sort(box[:, 1]))
        ax.set_aspect("equal")
        ax.set_title(view.title, fontsize=11)
        ax.set_xlabel(view.axis_label(view.horizontal, view.horizontal_sign))
        ax.set_ylabel(view.axis_label(view.vertical, view.vertical_sign))
        ax.grid(True, lw=0.3, alpha=0.4, zorder=0)
        ax.tick_params(labelsize=8)
    result = plan.result or {}
    name = plan.anatomy.get("name") or getattr(anatomy.spec, "name", "")
    status = "reached" if result.get("reached") else "NOT reached"
    tip_error_mm = result.get("tip_error_mm", float("nan"))
    summary = (f"{name}: target {status}, tip error {tip_error_mm:.2f} mm, "
               f"{len(plan.steps)} steps, {result.get('explored', len(explored))} explored "
               f"configurations, {result.get('planning_s', float('nan')):.1f} s planning")
    fig.suptitle(title or summary, fontsize=11)
    fig.legend(handles=legend_handles(len(explored), plan_A["tolerance_mm"],
                                      shape_A is not None),
               loc="outside lower center", ncol=3, fontsize=8.5, frameon=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=200)
    plt.close(fig)
    return path
