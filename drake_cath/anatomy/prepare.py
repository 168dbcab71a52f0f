"""A patient's vessel surface to an anatomy YAML with no clicking: end points, VMTK
centrelines and radii, branch labels and the task's landmarks (`drake-cath anatomy prepare`).

1. The voxel skeleton (drake_cath.anatomy.skeleton) finds the ends and the tree;
   drake_cath.anatomy.tree_labels names the branches.
2. VMTK (`vmtkcenterlines`) runs from a seed on the descending aorta to the heart end and to
   each named arch branch, on the mesh itself when it is fine enough, else on a 0.6 mm voxel
   remesh of the arch region (centerlines.extract_centerlines). Beyond VMTK's reach (distal
   branches, the rest of the aorta) the skeleton's path continues each centreline.
3. Each branch's origin is where its line leaves its parent's line; its ostium is its line's
   first point outside the parent's lumen (the parent's maximum inscribed sphere), the
   generated arches' definition. Depths are measured from the ostium.
4. Landmarks: the introducer on the aorta's centreline START_BELOW_LSA_MM below the LSA's
   origin, along the tangent toward the arch, bending toward the arch apex; a default
   target per branch DEFAULT_DEPTH_MM past its ostium; avoid spheres AVOID_DEPTH_MM past the
   default target's siblings' ostia. Each branch's usable length is its centreline's, which
   ends about one lumen radius short of the branch's cap (or open end).

All lengths here are mm in the mesh's own frame (the anatomy frame A).
"""

import dataclasses
import os
from pathlib import Path
from typing import Optional

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
import trimesh
import yaml
from scipy.spatial import cKDTree

from drake_cath.anatomy import centerlines as cl
from drake_cath.anatomy import skeleton as skel
from drake_cath.anatomy import tree_labels
from drake_cath.anatomy.arch import AVOID_MARGIN_MM
from drake_cath.anatomy.arch_mesh import decimate, resample_polyline
from drake_cath.anatomy.mesh_io import MM_PER_UNIT, file_digest
from drake_cath.core.errors import AnatomyError
from drake_cath.core.goal_defaults import DEFAULT_DEPTH_MM

# The paper's start (sec. IV), as the generated arches place it (arch.ArchParams): on the
# descending aorta's centreline this far below the LSA's ostium along the superior axis.
START_BELOW_LSA_MM = 45.0
# Avoid spheres are centred this far past each ostium.
AVOID_DEPTH_MM = 10.0
# VMTK runs this far into each branch past its origin, and this far below the start.
VMTK_DEPTH_MM = 60.0
VMTK_BELOW_START_MM = 60.0
# VMTK snaps each seed to the nearest wall point, so a line's last ~radius near a seed bends
# to the wall and its inscribed radius is wrong there: the aorta's line loses this much at
# the source (the skeleton's path replaces it), a branch's line twice its end radius.
SEED_TRIM_MM = 40.0
# A mesh whose median edge is longer than this fraction of its narrowest named branch's
# radius is too coarse for VMTK's Voronoi diagram (the stEVE tree's 6 mm facets fail).
COARSE_EDGE_FRACTION = 0.5
# VMTK's Voronoi diagram costs ~0.5 ms a triangle here: finer surfaces are decimated first.
VMTK_MAX_FACES = 16_000
# The remesh must resolve the narrowest branch's radius by this many voxels.
MIN_RADIUS_VOXELS = 3
# VMTK's lines from one source along a shared path agree to a few hundredths of a mm (one
# backtrace, resampled every 0.5 mm); they part at the first point farther apart than this.
SHARED_MM = 0.05
ARCH_BRANCHES = ("BCA", "RCCA", "RSA", "LCCA", "LSA")
FRAMES = ("RAS", "LPS", "mesh")


@dataclasses.dataclass
class PreparedBranch:
    name: str
    parent: Optional[str]
    centerline_mm: np.ndarray  # ostium first (the aorta: heart end first)
    radii_mm: np.ndarray
    origin_mm: Optional[np.ndarray] = None  # where it leaves the parent's centreline
    radius_mm: float = 0.0  # median over the first 20 mm past the ostium
    source: str = "vmtk"  # "vmtk" or "skeleton"

    @property
    def length_mm(self) -> float:
        return float(_arclength(self.centerline_mm)[-1])

    def at_depth(self, depth_mm: float) -> np.ndarray:
        s = _arclength(self.centerline_mm)
        return np.array([np.interp(min(depth_mm, s[-1]), s, self.centerline_mm[:, k])
                         for k in range(3)])


@dataclasses.dataclass
class Prepared:
    branches: dict  # name -> PreparedBranch, the aorta first
    start_mm: np.ndarray
    direction: np.ndarray
    bend_reference: np.ndarray
    apex_mm: np.ndarray
    superior: np.ndarray
    labels: tree_labels.TreeLabels
    remeshed: bool
    straight_mm: float  # straight insertion from the start that keeps 2 mm off the wall
    evidence: list
    warnings: list


def _arclength(points):
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])


def _unit(v):
    return v / max(np.linalg.norm(v), 1e-12)


def _nearest(points, q):
    d = np.linalg.norm(points - q, axis=1)
    k = int(np.argmin(d))
    return k, float(d[k])


def _distance_to(line, points):
    dense, _ = resample_polyline(line, 0.2)
    d, k = cKDTree(dense).query(points)
    return d, k, dense


def _split(child_line, parent_line, parent_radii):
    """(origin index, ostium index) of `child_line` leaving `parent_line`: its first point
    outside the parent's lumen (the ostium), and the last point before it still on the
    parent's line (the origin)."""
    d, k, dense = _distance_to(parent_line, child_line)
    r = np.interp(_arclength(dense)[k], _arclength(parent_line), parent_radii)
    outside = np.flatnonzero(d > r)
    if not len(outside):
        raise AnatomyError("a branch's centreline never leaves its parent's lumen; the mesh "
                           "may be too coarse for VMTK: lower the remesh voxel.")
    ostium = int(outside[0])
    shared = np.flatnonzero(d[:ostium] < SHARED_MM)
    return (int(shared[-1]) if len(shared) else 0), ostium


def _skeleton_tail(sk, nodes, from_point):
    """The skeleton's path `nodes` beyond the point nearest `from_point`."""
    p = sk.points_mm[nodes]
    k, _ = _nearest(p, from_point)
    return p[k + 1:], sk.radii_mm[nodes][k + 1:]


def straight_clearance_mm(mesh_mm, start, direction, wall_mm: float = 2.0,
                          limit_mm: float = 150.0) -> float:
    """How far a straight tool can go from `start` along `direction` keeping `wall_mm` from
    the wall."""
    t = np.arange(0.0, limit_mm, 1.0)
    # From inside, the first approach to the wall comes before any crossing: the unsigned
    # distance suffices.
    d = trimesh.proximity.closest_point(mesh_mm, start + np.outer(t, direction))[1]
    bad = np.flatnonzero(d < wall_mm)
    return float(t[bad[0] - 1]) if len(bad) and bad[0] > 0 else (0.0 if len(bad) else limit_mm)


def prepare(mesh_mm: trimesh.Trimesh, superior=None, digest: str = "",
            use_cache: bool = True, start_below_lsa_mm: float = START_BELOW_LSA_MM) -> Prepared:
    sk = skel.skeleton_of(mesh_mm)
    labels = tree_labels.label_tree(sk, superior)
    evidence = [f"skeleton: {len(sk.ends)} ends at a {sk.voxel_mm:.2f} mm voxel"]
    evidence += labels.evidence
    warnings = list(labels.warnings)
    named = labels.branches
    aorta_nodes = named["aorta"].nodes
    a_pts = sk.points_mm[aorta_nodes]
    a_s = _arclength(a_pts)
    lsa_k = aorta_nodes.index(named["LSA"].nodes[0])
    # Along the aorta the drop below the LSA is at most its length: seed VMTK below that.
    s_source = min(a_s[lsa_k] + 1.5 * start_below_lsa_mm + VMTK_BELOW_START_MM,
                   a_s[-1] - 5.0)
    source = a_pts[int(np.searchsorted(a_s, s_source))]
    targets = {"aorta": a_pts[min(2, len(a_pts) - 1)]}
    leaves = {n for n in ARCH_BRANCHES if n in named and n != "BCA"}
    if "RCCA" not in named:
        leaves.add("BCA")
    for name in leaves:
        nodes = named[name].nodes
        p = sk.points_mm[nodes]
        s = _arclength(p)
        targets[name] = p[int(np.searchsorted(s, min(VMTK_DEPTH_MM, s[-1] - 2.0)))]
    r_min = min(float(np.median(sk.radii_mm[named[n].nodes[1:]])) for n in leaves)
    lines, remesh, how = vmtk_lines(mesh_mm, source, targets, r_min, digest, use_cache)
    evidence.append(how)
    vmtk = {c.name: c for c in lines}
    result = _branches_from_lines(sk, named, vmtk, warnings)
    _stop_short_of_caps(mesh_mm, result)
    aorta = result["aorta"]
    lsa = result["LSA"]
    s_aorta = _arclength(aorta.centerline_mm)
    k_lsa, _ = _nearest(aorta.centerline_mm, lsa.origin_mm)
    height = aorta.centerline_mm @ labels.superior
    below = np.flatnonzero((np.arange(len(height)) > k_lsa) &
                           (height <= lsa.centerline_mm[0] @ labels.superior
                            - start_below_lsa_mm))
    if not len(below) or s_aorta[below[0]] > s_aorta[-1] - 5.0:
        raise AnatomyError(f"the descending aorta does not reach {start_below_lsa_mm:.0f} mm "
                           f"below the LSA's ostium, where the introducer goes: segment more "
                           f"of the descending aorta.")
    s_start = float(s_aorta[below[0]])
    start = aorta.at_depth(s_start)
    # The tangent toward the arch: the principal axis of the centreline within ±10 mm (a
    # two-point difference follows VMTK's sub-mm wiggles).
    near = aorta.centerline_mm[np.abs(s_aorta - s_start) <= 10.0]
    axis = np.linalg.svd(near - near.mean(axis=0), full_matrices=False)[2][0]
    toward_arch = aorta.at_depth(s_start - 10.0) - aorta.at_depth(s_start + 10.0)
    direction = _unit(axis if axis @ toward_arch > 0 else -axis)
    k_bca, _ = _nearest(aorta.centerline_mm, result["BCA"].origin_mm)
    arch = aorta.centerline_mm[min(k_bca, k_lsa):max(k_bca, k_lsa) + 1]
    apex = arch[int(np.argmax(arch @ labels.superior))]
    toward = apex - start
    bend = _unit(toward - (toward @ direction) * direction)
    straight = straight_clearance_mm(mesh_mm, start, direction)
    evidence.append(f"start: the aorta's centreline {start_below_lsa_mm:.0f} mm below the LSA "
                    f"ostium ({s_start - s_aorta[k_lsa]:.0f} mm along it from the LSA's "
                    f"origin), lumen radius {np.interp(s_start, s_aorta, aorta.radii_mm):.1f} "
                    f"mm, straight clearance {straight:.0f} mm ahead; bend reference toward "
                    f"the arch apex")
    for name, b in result.items():
        if name in ARCH_BRANCHES and b.length_mm < DEFAULT_DEPTH_MM:
            warnings.append(f"{name} is usable for only {b.length_mm:.0f} mm past its ostium "
                            f"(< the default target depth {DEFAULT_DEPTH_MM:.0f} mm)")
    return Prepared(result, start, direction, bend, apex, labels.superior, labels, remesh,
                    straight, evidence, warnings)


def vmtk_lines(mesh_mm, source, targets, r_min, digest="", use_cache=True):
    """VMTK centrelines from `source` to each named target on a surface fine enough for
    them, cached on disk by the mesh digest and the seeds. Returns (lines, remeshed, why)."""
    seeds = np.vstack([source, *targets.values()])
    key = None
    if use_cache and digest:
        key = cl.lines_cache_path(digest, seeds, [list(targets), VMTK_MAX_FACES,
                                                  COARSE_EDGE_FRACTION, cl.DEFAULT_VOXEL_MM,
                                                  cl.REGION_MARGIN_MM], prefix="prepare-")
        cached = cl.load_cached_lines(key)
        if cached is not None:
            lines, extra = cached
            return lines, bool(extra["remeshed"]), str(extra["how"])
    cl._require_vmtk()
    surface = mesh_mm if len(mesh_mm.faces) <= VMTK_MAX_FACES else \
        decimate(mesh_mm, VMTK_MAX_FACES)
    edge = float(np.median(surface.edges_unique_length))
    remesh = edge > COARSE_EDGE_FRACTION * r_min
    how = (f"mesh median edge {edge:.2f} mm (at <= {VMTK_MAX_FACES} triangles) against the "
           f"narrowest arch branch's radius {r_min:.1f} mm: ")
    if remesh:
        if r_min < MIN_RADIUS_VOXELS * cl.DEFAULT_VOXEL_MM:
            raise AnatomyError(f"the narrowest arch branch's radius ({r_min:.2f} mm) is under "
                               f"{MIN_RADIUS_VOXELS} voxels of the {cl.DEFAULT_VOXEL_MM} mm "
                               f"remesh: too coarse for centrelines even after remeshing; "
                               f"check the units (--units) or segment at a finer resolution.")
        box = (seeds.min(axis=0) - cl.REGION_MARGIN_MM, seeds.max(axis=0) + cl.REGION_MARGIN_MM)
        surface = cl.voxel_remesh(mesh_mm, cl.DEFAULT_VOXEL_MM, box, keep_near=seeds,
                                  max_faces=VMTK_MAX_FACES)
        how += (f"too coarse; VMTK ran on a {cl.DEFAULT_VOXEL_MM} mm voxel remesh of the arch "
                f"region ({len(surface.faces)} triangles, median edge "
                f"{np.median(surface.edges_unique_length):.2f} mm)")
    else:
        how += f"fine enough; VMTK ran on it ({len(surface.faces)} triangles)"
    with cl.stdout_to_stderr():
        lines = cl.vmtk_centerlines(surface, source, targets)
    if key is not None:
        cl.save_cached_lines(key, lines, remeshed=remesh, how=np.array(how))
    return lines, remesh, how


def _stop_short_of_caps(mesh_mm, branches: dict) -> None:
    """Each branch's centreline ends one lumen radius short of the wall ahead of its end (its
    cap, or an open end's repair cap): a tip sphere of the lumen's size still fits there. Its
    length is then the branch's usable length, and a deeper goal is refused."""
    names = [n for n, b in branches.items() if b.parent is not None and len(b.centerline_mm) > 2]
    ends = np.array([branches[n].centerline_mm[-1] for n in names])
    ahead = np.array([_unit(branches[n].centerline_mm[-1] - branches[n].at_depth(
        branches[n].length_mm - 3.0)) for n in names])
    hits, ray, _ = mesh_mm.ray.intersects_location(ends, ahead, multiple_hits=False)
    wall = np.full(len(names), np.inf)
    wall[ray] = np.linalg.norm(hits - ends[ray], axis=1)
    for n, d in zip(names, wall):
        b = branches[n]
        r_end = float(np.median(b.radii_mm[-5:]))
        usable = b.length_mm + min(d, r_end) - r_end
        s = _arclength(b.centerline_mm)
        keep = s <= usable
        if keep.sum() >= 2 and not keep.all():
            end = b.at_depth(usable)
            b.centerline_mm = np.vstack([b.centerline_mm[keep], end])
            b.radii_mm = np.concatenate([b.radii_mm[keep], [b.radii_mm[~keep][0]]])


def _branches_from_lines(sk, named, vmtk, warnings) -> dict:
    a = vmtk["aorta"]
    # The aorta: VMTK's line from the source to the heart end, heart first, then the
    # skeleton's path on from the source to the descending end.
    keep = _arclength(a.points_mm) >= SEED_TRIM_MM
    pts, radii = a.points_mm[keep][::-1], a.radii_mm[keep][::-1]
    tail, tail_r = _skeleton_tail(sk, named["aorta"].nodes, pts[-1])
    out = {"aorta": PreparedBranch("aorta", None, np.vstack([pts, tail]),
                                   np.concatenate([radii, tail_r]))}
    out["aorta"].radius_mm = float(np.median(radii))
    # The BCA is the RCCA's line (or its own) up to where the RCCA and RSA part.
    trunk = vmtk.get("RCCA") or vmtk.get("RSA") or vmtk.get("BCA")
    fork = {}
    if "RCCA" in vmtk and "RSA" in vmtk:
        fork["RCCA"], _ = _split(vmtk["RCCA"].points_mm, vmtk["RSA"].points_mm,
                                 vmtk["RSA"].radii_mm)
        fork["RSA"], _ = _nearest(vmtk["RSA"].points_mm, vmtk["RCCA"].points_mm[fork["RCCA"]])
    for name, branch in named.items():
        if name == "aorta":
            continue
        line = vmtk.get(name) or (trunk if name == "BCA" else None)
        if line is None:
            p = sk.points_mm[branch.nodes]
            b = PreparedBranch(name, branch.parent, p, sk.radii_mm[branch.nodes], p[0],
                               source="skeleton")
        else:
            if branch.parent == "aorta":
                parent_pts, parent_r = a.points_mm, a.radii_mm
            else:  # off the BCA: its sibling's line runs through the BCA
                other = vmtk["RSA" if name == "RCCA" else "RCCA"] if name in fork else trunk
                parent_pts, parent_r = other.points_mm, other.radii_mm
            origin, ostium = _split(line.points_mm, parent_pts, parent_r)
            if name == "BCA" and line.name in fork:
                pts = line.points_mm[ostium:max(fork[line.name], ostium + 1) + 1]
                radii = line.radii_mm[ostium:max(fork[line.name], ostium + 1) + 1]
                tail, tail_r = np.empty((0, 3)), np.empty(0)
            else:
                s_line = _arclength(line.points_mm)
                keep = s_line <= s_line[-1] - 2.0 * line.radii_mm[-1]
                keep[:ostium + 2] = True
                keep[:ostium] = False
                pts, radii = line.points_mm[keep], line.radii_mm[keep]
                tail, tail_r = _skeleton_tail(sk, branch.nodes, pts[-1])
            b = PreparedBranch(name, branch.parent, np.vstack([pts, tail]),
                               np.concatenate([radii, tail_r]), line.points_mm[origin])
        s = _arclength(b.centerline_mm)
        b.radius_mm = float(np.median(b.radii_mm[s <= max(DEFAULT_DEPTH_MM, s[1])]))
        out[name] = b
    return out


def anatomy_dict(prep: Prepared, mesh_path: Path, out_yaml: Path, units: str,
                 target: str = "LCCA", name: Optional[str] = None) -> dict:
    """The anatomy YAML (drake_cath.anatomy.spec.AnatomySpec), landmarks in `units`."""
    scale = 1.0 / MM_PER_UNIT[units]

    def r(v, digits=3):
        return [round(float(x) * scale, digits) + 0.0 for x in v]

    def line(points):
        resampled, _ = resample_polyline(points, 1.0)
        return [r(q, 2) for q in resampled]

    b = prep.branches
    if target not in b or b[target].parent is None:
        raise AnatomyError(f"--target {target}: no such branch found; the branches are "
                           f"{', '.join(n for n in b if n != 'aorta')}.")
    siblings = [n for n, x in b.items() if x.parent == b[target].parent and n != target
                and n in ARCH_BRANCHES]
    mesh_rel = Path(_relative(mesh_path, out_yaml.parent))
    branches = []
    for n, x in b.items():
        entry = dict(name=n, point=r(x.at_depth(DEFAULT_DEPTH_MM) if x.parent else
                                     prep.apex_mm),
                     radius_mm=round(x.radius_mm, 2), parent=x.parent,
                     centerline=line(x.centerline_mm))
        if x.source == "skeleton":  # a voxel path of a thin extra may graze the wall
            entry["point"] = []
        branches.append(entry)
    return dict(
        name=name or out_yaml.stem,
        mesh=str(mesh_rel),
        units=units,
        sha256=file_digest(mesh_path, "sha256"),
        start=dict(point=r(prep.start_mm), direction=[round(float(v), 4) for v in
                                                      prep.direction],
                   bend_reference=[round(float(v), 4) for v in prep.bend_reference]),
        target=dict(point=r(b[target].at_depth(DEFAULT_DEPTH_MM)), tolerance_mm=2.0,
                    branch=target),
        avoid=[dict(name=n, center=r(b[n].at_depth(AVOID_DEPTH_MM)),
                    radius_mm=round(b[n].radius_mm + AVOID_MARGIN_MM, 2)) for n in siblings],
        branches=branches,
        description=("Prepared by `drake-cath anatomy prepare` from "
                     f"{mesh_path.name}: " + "; ".join(prep.evidence)),
    )


def _relative(path: Path, base: Path) -> str:
    return os.path.relpath(Path(path).resolve(), Path(base).resolve())


def rename(prep: Prepared, mapping: dict) -> None:
    """`--labels old=new,...`: the user's names replace the automatic ones."""
    unknown = [old for old in mapping if old not in prep.branches]
    if unknown:
        raise AnatomyError(f"--labels: no branch {unknown} was found; the branches are "
                           f"{', '.join(prep.branches)}.")
    renamed = {}
    for name, b in prep.branches.items():
        b.name = mapping.get(name, name)
        b.parent = mapping.get(b.parent, b.parent) if b.parent else None
        renamed[b.name] = b
    if len(renamed) != len(prep.branches):
        raise AnatomyError(f"--labels {mapping}: two branches would share a name.")
    prep.branches = renamed
    prep.evidence.append(f"renamed by --labels: {mapping}")


def frame_notes(prep: Prepared, frame: str) -> None:
    """Left and right from the frame: RAS's +x is the patient's right, LPS's left."""
    if frame == "mesh":
        prep.warnings.append("left and right are unknown (--frame mesh): the arch branches are "
                             "named in order from the ascending side, which a mirrored "
                             "(right-sided) arch would swap; give --frame RAS or LPS to check")
        return
    left = np.array([-1.0, 0.0, 0.0]) if frame == "RAS" else np.array([1.0, 0.0, 0.0])
    b = prep.branches
    if "BCA" in b and "LSA" in b:
        lateral = (b["LSA"].centerline_mm[0] - b["BCA"].centerline_mm[0]) @ left
        prep.evidence.append(f"frame {frame}: the LSA's ostium lies {lateral:.0f} mm to the "
                             f"patient's left of the BCA's")
        if lateral < 0:
            prep.warnings.append(f"in the {frame} frame the LSA lies to the right of the BCA: "
                                 f"a right-sided arch, or the export is mirrored (RAS vs LPS); "
                                 f"check --frame")


def yaml_text(data: dict, prep: Prepared, notes: list) -> str:
    lines = ["# Written by `drake-cath anatomy prepare`; frame A is the mesh's own.",
             "# Evidence:"]
    lines += [f"#   {n}" for n in notes + prep.evidence]
    lines += [f"# Low confidence: {w}" for w in prep.warnings]
    return "\n".join(lines) + "\n" + yaml.safe_dump(data, sort_keys=False,
                                                    default_flow_style=None, width=100)


def summary_rows(prep: Prepared, path_mm: dict, reach_mm: float) -> list[dict]:
    rows = []
    for name, b in prep.branches.items():
        if b.parent is None:
            continue
        row = dict(branch=name, parent=b.parent, ostium_mm=[round(float(x), 2) for x in
                                                          b.centerline_mm[0]],
                   radius_mm=round(b.radius_mm, 2), usable_length_mm=round(b.length_mm, 1),
                   centreline=b.source)
        if name in path_mm:
            row["path_to_target_mm"] = round(path_mm[name], 1)
            row["within_reach"] = bool(path_mm[name] <= reach_mm)
        rows.append(row)
    return rows


def review_png(prep: Prepared, mesh_mm: trimesh.Trimesh, path, title: str) -> None:
    """Coronal and sagittal views: centrelines coloured by label, ostia, start, targets."""
    matplotlib.use("Agg")
    up = _unit(prep.superior)
    b = prep.branches
    lr = (b["LSA"].centerline_mm[0] - b["BCA"].centerline_mm[0]) if "BCA" in b else \
        np.cross(up, prep.direction)
    lr = _unit(lr - (lr @ up) * up)
    axes = np.array([lr, np.cross(up, lr), up])
    focus = np.vstack([b[n].centerline_mm[:1] for n in ARCH_BRANCHES if n in b]
                      + [prep.start_mm[None]])
    lo, hi = focus.min(axis=0) - 60.0, focus.max(axis=0) + 60.0
    v = mesh_mm.vertices
    near = np.all((v > lo) & (v < hi), axis=1)
    fig, views = plt.subplots(1, 2, figsize=(12, 7))
    colours = plt.get_cmap("tab10")
    for ax, (title_v, h) in zip(views, [("coronal", 0), ("sagittal", 1)]):
        proj = v[near] @ axes[[h, 2]].T
        ax.plot(proj[:, 0], proj[:, 1], ",", color="0.8")
        for k, (name, x) in enumerate(b.items()):
            inside = np.all((x.centerline_mm > lo) & (x.centerline_mm < hi), axis=1)
            if inside.sum() < 2:
                continue
            c = x.centerline_mm[inside] @ axes[[h, 2]].T
            ax.plot(c[:, 0], c[:, 1], "-", color=colours(k % 10), label=name, linewidth=1.5)
            if x.parent:
                o = x.centerline_mm[0] @ axes[[h, 2]].T
                ax.plot(*o, "o", color=colours(k % 10), markersize=5)
                t = x.at_depth(DEFAULT_DEPTH_MM) @ axes[[h, 2]].T
                ax.plot(*t, "x", color=colours(k % 10), markersize=6)
        s = prep.start_mm @ axes[[h, 2]].T
        d = prep.direction @ axes[[h, 2]].T
        ax.annotate("start", s, xytext=(5, -10), textcoords="offset points", fontsize=8)
        ax.annotate("", s + 20 * d, s, arrowprops=dict(arrowstyle="->", color="tab:green"))
        ax.set_aspect("equal")
        ax.set_title(f"{title}: {title_v} (o ostium, x target {DEFAULT_DEPTH_MM:.0f} mm)")
        ax.set_xlabel({0: "patient right -> left (mm)", 1: "anterior -> posterior (mm)"}[h])
        ax.set_ylabel("superior (mm)")
    views[0].legend(fontsize=7, loc="best")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
