"""Parametric adult aortic arches (types I, II, III and the bovine variant) with landmarks
known by construction.

Frame A of every generated arch (mm): x = patient left, y = posterior, z = superior (the
DICOM LPS axes); the origin is the midpoint between the ascending and descending aortic
centrelines at the foot of the arch. The arch centreline lies in a vertical plane rotated
`plane_angle_deg` from the coronal plane (the arch runs from right-anterior to
left-posterior), the plane an LAO 30-45° angiogram shows face on.

Arch type (Casserly's classification, as used by Madhwal et al. 2008, J Invasive Cardiol
20:200-204): the vertical distance from the top of the arch's outer curvature down to the
origin of the brachiocephalic artery (BCA), in left common carotid (LCCA) diameters:
type I < 1, type II 1-2, type III > 2. Bovine: BCA and LCCA share one origin (Layton et al.
2006, AJNR 27:1541), here with the LCCA leaving the common trunk. The BCA bifurcates at its
end into the right common carotid (RCCA) and the right subclavian (RSA).

Dimensions (lumen diameters):
- Aorta, Hager et al. 2002 (J Thorac Cardiovasc Surg 123:1060, helical CT, 70 adults):
  ascending 30.9 ± 4.1 mm, proximal to the BCA 29.4, proximal transverse arch 27.7, distal
  transverse arch 26.1, isthmus 24.7, at the diaphragm 24.3 mm.
- BCA 12.1 ± 1.6 mm, 4-5 cm long (Radiopaedia, "Brachiocephalic trunk").
- LCCA and LSA: inner diameters 6.0 and 8.4 mm, outer 8.1 and 10.0 mm at their origins
  (cadaveric morphometry of 35 arches, Int J Med Res Rev, "normal and variant branching
  pattern of the aortic arch"); we take 7.5 and 9.5 mm, the middle of the CT ranges.
- Take-off: the three branches leave the outer curvature in succession from right to left
  and run superiorly; the BCA inclines to the right, the LCCA nearly vertically, the LSA
  turns laterally toward the arm. The inclinations below (BCA ~20° right of vertical,
  LCCA ~7°, LSA ~25° then lateral) are our choice within that description.

Run `python -m drake_cath.anatomy.arch --type I --out models/anatomy/arch_type1`.
"""

import argparse
import dataclasses
import hashlib
import sys
from pathlib import Path

import numpy as np
import trimesh
import yaml
from scipy.optimize import brentq

from drake_cath.anatomy.arch_mesh import (
    SAMPLE_SPACING_MM,
    Tube,
    mesh_tubes,
    resample_polyline,
)
from drake_cath.core.errors import DrakeCathError
from drake_cath.core.kinematics import unit

ARCH_TYPES = ("I", "II", "III", "bovine")
FILE_STEMS = {"I": "arch_type1", "II": "arch_type2", "III": "arch_type3", "bovine": "arch_bovine"}

# Hager et al. 2002 diameters / 2, at fractions of the aortic path (see `aorta_radius`).
R_ASCENDING_MM = 30.9 / 2
R_PROXIMAL_TO_BCA_MM = 29.4 / 2
R_PROXIMAL_ARCH_MM = 27.7 / 2
R_DISTAL_ARCH_MM = 26.1 / 2
R_ISTHMUS_MM = 24.7 / 2
R_DIAPHRAGM_MM = 24.3 / 2
# Avoid spheres sit on a branch's axis with radius = lumen radius + this, so they span the
# branch's whole cross-section (the stEVE anatomy YAML uses the same rule).
AVOID_MARGIN_MM = 1.0
# The branch labels' centrelines are written at this spacing (drake_cath.anatomy.branches).
CENTERLINE_SPACING_MM = 1.0
# The RCCA's and RSA's landmark points (the YAML's branches[].point): this far past the ostium.
RIGHT_BRANCH_POINT_MM = 10.0


@dataclasses.dataclass
class BranchParams:
    name: str
    radius_mm: float
    length_mm: float  # along the centreline beyond the ostium
    # Take-off: inclination from vertical within the arch plane, toward the descending
    # aorta positive (so each mouth is centred on the plane an LAO view shows).
    takeoff_inclination_deg: float
    direction_distal: tuple  # direction in A after `turn_mm` past the ostium
    turn_mm: float = 25.0


@dataclasses.dataclass
class ArchParams:
    arch_type: str = "I"
    # Apex-to-BCA-origin height / LCCA diameter: the middle of each type's band.
    bca_height_in_lcca_diameters: float = 0.5
    half_width_mm: float = 35.0  # half the distance between ascending and descending axes
    arch_height_mm: float = 32.0  # centreline rise of the arch above its foot
    ascending_length_mm: float = 50.0
    descending_length_mm: float = 180.0
    plane_angle_deg: float = 40.0
    # Arc lengths along the aortic centreline from the BCA origin to the LCCA and LSA.
    lcca_spacing_mm: float = 14.0
    lsa_spacing_mm: float = 28.0
    # The introducer at the base of the descending aorta (the paper's start, sec. IV): close
    # enough that 12.5 mm + the robot's 100 mm stroke reach 20 mm into the LCCA.
    start_below_lsa_mm: float = 45.0
    target_depth_mm: float = 20.0  # target: this far into the LCCA past its ostium
    target_tolerance_mm: float = 2.0
    avoid_depth_mm: float = 10.0  # avoid spheres: this far into the LSA and the BCA
    bca: BranchParams = dataclasses.field(default_factory=lambda: BranchParams(
        "BCA", 12.1 / 2, 40.0, -20.0, (-0.5, 0.15, 1.0)))
    lcca: BranchParams = dataclasses.field(default_factory=lambda: BranchParams(
        "LCCA", 7.5 / 2, 60.0, 5.0, (0.15, 0.1, 1.0)))
    lsa: BranchParams = dataclasses.field(default_factory=lambda: BranchParams(
        "LSA", 9.5 / 2, 40.0, 20.0, (1.0, 0.2, 0.35), turn_mm=30.0))
    # The BCA bifurcates at its end into the right common carotid (on up, beside the trachea)
    # and the right subclavian (toward the right arm), mirroring the LCCA and the LSA.
    rcca: BranchParams = dataclasses.field(default_factory=lambda: BranchParams(
        "RCCA", 7.5 / 2, 60.0, -5.0, (-0.15, 0.1, 1.0)))
    rsa: BranchParams = dataclasses.field(default_factory=lambda: BranchParams(
        "RSA", 9.5 / 2, 40.0, -60.0, (-1.0, 0.2, 0.35), turn_mm=20.0))
    # Bovine only: the LCCA leaves the common trunk this far past the trunk's ostium.
    bovine_lcca_offset_mm: float = 7.0
    voxel_mm: float = 0.7
    # 54,000: the facet density of the 50,000 the arches had before the RCCA and RSA grew.
    max_triangles: int = 54_000
    blend_mm: float = 2.5


def params_for_type(arch_type: str) -> ArchParams:
    if arch_type not in ARCH_TYPES:
        raise DrakeCathError(f"unknown arch type '{arch_type}'; use one of {', '.join(ARCH_TYPES)}.")
    if arch_type == "I":
        return ArchParams("I", 0.5, arch_height_mm=32.0)
    if arch_type == "II":
        return ArchParams("II", 1.5, arch_height_mm=38.0)
    if arch_type == "III":
        return ArchParams("III", 2.75, arch_height_mm=46.0)
    bovine = ArchParams("bovine", 0.5, arch_height_mm=32.0, avoid_depth_mm=20.0)
    bovine.lcca = BranchParams("LCCA", 7.5 / 2, 60.0, 30.0, (0.15, 0.1, 1.0))
    return bovine


@dataclasses.dataclass
class ArchGeometry:
    """Centrelines, radii and landmarks of one arch, all in frame A, mm."""
    params: ArchParams
    u_A: np.ndarray  # horizontal in-plane axis, from the ascending toward the descending aorta
    aorta: Tube
    aorta_s_mm: np.ndarray  # arc length of each aortic sample from the aortic root
    arch_range: tuple  # (first, last) sample index of the curved arch
    branches: dict  # name -> Tube (samples from the parent's centreline outward)
    ostium_index: dict  # name -> index of the first sample outside the parent lumen
    bca_origin_height_mm: float  # apex of the outer curvature minus BCA ostium height
    landmarks: dict


def aortic_centreline(p: ArchParams, u_A: np.ndarray):
    """Aortic root -> ascending -> arch (half ellipse) -> descending, sampled by arc length."""
    a, b = p.half_width_mm, p.arch_height_mm
    t_asc = np.linspace(-p.ascending_length_mm, 0.0, 200)
    theta = np.linspace(0.0, np.pi, 2000)
    t_desc = np.linspace(0.0, -p.descending_length_mm, 400)
    s2 = np.concatenate([np.full_like(t_asc, -a), -a * np.cos(theta), np.full_like(t_desc, a)])
    t2 = np.concatenate([t_asc, b * np.sin(theta), t_desc])
    pts = np.outer(s2, u_A) + np.outer(t2, [0.0, 0.0, 1.0])
    _, keep = np.unique(np.round(pts, 9), axis=0, return_index=True)
    pts = pts[np.sort(keep)]
    points, s = resample_polyline(pts, SAMPLE_SPACING_MM)
    arch_len = _ellipse_arc_length(a, b)
    s_arch0 = p.ascending_length_mm
    s_arch1 = s_arch0 + arch_len
    radii = np.interp(
        s, [0.0, s_arch0, s_arch0 + 0.5 * arch_len, s_arch1, s_arch1 + 25.0, s[-1]],
        [R_ASCENDING_MM, R_PROXIMAL_TO_BCA_MM, R_PROXIMAL_ARCH_MM, R_DISTAL_ARCH_MM,
         R_ISTHMUS_MM, R_DIAPHRAGM_MM])
    arch_range = (int(np.searchsorted(s, s_arch0)), int(np.searchsorted(s, s_arch1)))
    return Tube("aorta", points, radii), s, arch_range


def _ellipse_arc_length(a, b, n=4001):
    th = np.linspace(0.0, np.pi, n)
    return float(np.sum(np.linalg.norm(np.diff(np.stack([a * np.cos(th), b * np.sin(th)], 1),
                                               axis=0), axis=1)))


def branch_tube(bp: BranchParams, start: np.ndarray, parent: Tube,
                u_A: np.ndarray) -> tuple[Tube, int]:
    """A branch leaving `start` (on the parent's centreline) straight along its take-off
    direction until it is through the parent's wall, then turning to its distal direction
    over `turn_mm`. Returns the tube and the index of its ostium (first sample outside)."""
    inclination = np.radians(bp.takeoff_inclination_deg)
    d0 = np.sin(inclination) * u_A + np.array([0.0, 0.0, np.cos(inclination)])
    d1 = unit(bp.direction_distal)
    straight = start + np.outer(np.arange(0.0, 60.0, SAMPLE_SPACING_MM), d0)
    inside = _inside_tube(parent, straight)
    if inside.all():
        raise DrakeCathError(f"{bp.name} does not leave its parent vessel; change its take-off.")
    ostium = int(np.argmin(inside))
    s = np.arange(1, int(round(bp.length_mm / SAMPLE_SPACING_MM)) + 1) * SAMPLE_SPACING_MM
    w = np.clip(s / bp.turn_mm, 0.0, 1.0)[:, None]
    directions = (1 - w) * d0 + w * d1
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    distal = straight[ostium] + np.cumsum(directions * SAMPLE_SPACING_MM, axis=0)
    points = np.concatenate([straight[:ostium + 1], distal])
    return Tube(bp.name, points, np.full(len(points), bp.radius_mm)), ostium


def _inside_tube(tube: Tube, points: np.ndarray) -> np.ndarray:
    d = np.linalg.norm(points[:, None, :] - tube.points_mm[None, ::4, :], axis=2)
    return (d - tube.radii_mm[None, ::4]).min(axis=1) < 0.0


def _outer_wall_top_z(aorta: Tube, arch_range) -> float:
    i0, i1 = arch_range
    return float(np.max(aorta.points_mm[i0:i1, 2] + aorta.radii_mm[i0:i1]))


def build_geometry(p: ArchParams) -> ArchGeometry:
    phi = np.radians(p.plane_angle_deg)
    u_A = np.array([np.cos(phi), np.sin(phi), 0.0])
    aorta, s_aorta, arch_range = aortic_centreline(p, u_A)
    top_z = _outer_wall_top_z(aorta, arch_range)
    target_height = p.bca_height_in_lcca_diameters * 2.0 * p.lcca.radius_mm

    def bca_at(s_origin):
        i = int(np.searchsorted(s_aorta, s_origin))
        return branch_tube(p.bca, aorta.points_mm[i], aorta, u_A)

    def height_error(s_origin):
        tube, ostium = bca_at(s_origin)
        return top_z - tube.points_mm[ostium, 2] - target_height

    # The BCA origin slides along the aorta from the foot of the arch to its apex.
    s_foot = s_aorta[arch_range[0]]
    s_apex = 0.5 * (s_aorta[arch_range[0]] + s_aorta[arch_range[1]])
    s_bca = brentq(height_error, s_foot, s_apex, xtol=0.05)
    bca, bca_ostium = bca_at(s_bca)
    branches = {"BCA": bca}
    ostia = {"BCA": bca_ostium}
    if p.arch_type == "bovine":
        j = bca_ostium + int(round(p.bovine_lcca_offset_mm / SAMPLE_SPACING_MM))
        lcca, lcca_ostium = branch_tube(p.lcca, bca.points_mm[j], bca, u_A)
    else:
        i = int(np.searchsorted(s_aorta, s_bca + p.lcca_spacing_mm))
        lcca, lcca_ostium = branch_tube(p.lcca, aorta.points_mm[i], aorta, u_A)
    branches["LCCA"], ostia["LCCA"] = lcca, lcca_ostium
    i = int(np.searchsorted(s_aorta, s_bca + p.lsa_spacing_mm))
    branches["LSA"], ostia["LSA"] = branch_tube(p.lsa, aorta.points_mm[i], aorta, u_A)
    for bp in (p.rcca, p.rsa):
        branches[bp.name], ostia[bp.name] = branch_tube(bp, bca.points_mm[-1], bca, u_A)
    geometry = ArchGeometry(p, u_A, aorta, s_aorta, arch_range, branches, ostia,
                            top_z - bca.points_mm[bca_ostium, 2], {})
    geometry.landmarks = _landmarks(geometry)
    return geometry


def _point_past_ostium(g: ArchGeometry, name: str, depth_mm: float) -> np.ndarray:
    tube = g.branches[name]
    i = g.ostium_index[name] + int(round(depth_mm / SAMPLE_SPACING_MM))
    if i >= len(tube.points_mm):
        raise DrakeCathError(f"{name} is shorter than {depth_mm} mm past its ostium; "
                             f"raise its length_mm.")
    return tube.points_mm[i]


def _landmarks(g: ArchGeometry) -> dict:
    p = g.params
    aorta = g.aorta
    lsa_ostium_z = g.branches["LSA"].points_mm[g.ostium_index["LSA"], 2]
    # On the straight descending aorta, at the arch's foot at the highest (types II/III).
    i_desc = g.arch_range[1] + 1 + int(np.argmin(np.abs(
        aorta.points_mm[g.arch_range[1] + 1:, 2] - (lsa_ostium_z - p.start_below_lsa_mm))))
    tangent = unit(aorta.points_mm[i_desc] - aorta.points_mm[i_desc + 4])  # toward the arch
    # Tips bend toward the ascending aorta at rotation 0 (perpendicular to the axis).
    bend = -g.u_A - np.dot(-g.u_A, tangent) * tangent
    i_apex = (g.arch_range[0] + g.arch_range[1]) // 2
    i_asc = g.arch_range[0] // 2
    landmarks = {
        "start": dict(point=aorta.points_mm[i_desc], direction=tangent, bend_reference=unit(bend),
                      radius=aorta.radii_mm[i_desc]),
        "target": dict(point=_point_past_ostium(g, "LCCA", p.target_depth_mm)),
        "avoid_LSA": dict(point=_point_past_ostium(g, "LSA", p.avoid_depth_mm)),
        "avoid_BCA": dict(point=_point_past_ostium(g, "BCA", p.avoid_depth_mm)),
        "RCCA": dict(point=_point_past_ostium(g, "RCCA", RIGHT_BRANCH_POINT_MM)),
        "RSA": dict(point=_point_past_ostium(g, "RSA", RIGHT_BRANCH_POINT_MM)),
        "ascending_aorta": dict(point=aorta.points_mm[i_asc], radius=aorta.radii_mm[i_asc]),
        "aortic_arch": dict(point=aorta.points_mm[i_apex], radius=aorta.radii_mm[i_apex]),
    }
    return landmarks


def branch_parent(p: ArchParams, name: str) -> str:
    if name in ("RCCA", "RSA") or (name == "LCCA" and p.arch_type == "bovine"):
        return "BCA"
    return "aorta"


def _centerline_mm(points: np.ndarray) -> list[list[float]]:
    """A centreline for the YAML's branch labels: every CENTERLINE_SPACING_MM, 0.01 mm."""
    resampled, _ = resample_polyline(points, CENTERLINE_SPACING_MM)
    return [[round(float(x), 2) + 0.0 for x in q] for q in resampled]


def anatomy_dict(g: ArchGeometry, mesh_file: str, sha256: str) -> dict:
    """The anatomy YAML (drake_cath.anatomy.spec.AnatomySpec) of a generated arch."""
    p, lm = g.params, g.landmarks

    def r(v):
        return [round(float(x), 3) + 0.0 for x in v]

    lcca_d = 2 * p.lcca.radius_mm
    description = (
        f"Generated type {p.arch_type} adult aortic arch (drake_cath.anatomy.arch). "
        f"Frame: x = patient left, y = posterior, z = superior, mm; origin between the "
        f"ascending and descending aortic axes at the foot of the arch. BCA ostium "
        f"{g.bca_origin_height_mm:.1f} mm below the top of the arch "
        f"({g.bca_origin_height_mm / lcca_d:.2f} LCCA diameters of {lcca_d:.1f} mm)."
        + (" Bovine: the LCCA leaves the BCA trunk." if p.arch_type == "bovine" else ""))
    branches = [
        dict(name="ascending_aorta", point=r(lm["ascending_aorta"]["point"]),
             radius_mm=round(float(lm["ascending_aorta"]["radius"]), 2)),
        dict(name="aortic_arch", point=r(lm["aortic_arch"]["point"]),
             radius_mm=round(float(lm["aortic_arch"]["radius"]), 2)),
        dict(name="descending_aorta", point=r(lm["start"]["point"]),
             radius_mm=round(float(lm["start"]["radius"]), 2)),
        dict(name="aorta", point=r(lm["aortic_arch"]["point"]),
             radius_mm=round(float(lm["aortic_arch"]["radius"]), 2), parent=None,
             centerline=_centerline_mm(g.aorta.points_mm)),
        *[dict(name=name, point=r(lm[landmark]["point"]), radius_mm=bp.radius_mm,
               parent=branch_parent(p, name),
               centerline=_centerline_mm(g.branches[name].points_mm[g.ostium_index[name]:]))
          for name, landmark, bp in (("BCA", "avoid_BCA", p.bca), ("LCCA", "target", p.lcca),
                                     ("LSA", "avoid_LSA", p.lsa), ("RCCA", "RCCA", p.rcca),
                                     ("RSA", "RSA", p.rsa))],
    ]
    return dict(
        name=FILE_STEMS[p.arch_type],
        mesh=mesh_file,
        units="mm",
        sha256=sha256,
        start=dict(point=r(lm["start"]["point"]), direction=r(lm["start"]["direction"]),
                   bend_reference=r(lm["start"]["bend_reference"])),
        target=dict(point=r(lm["target"]["point"]), tolerance_mm=p.target_tolerance_mm,
                    branch="LCCA"),
        avoid=[dict(name="LSA", center=r(lm["avoid_LSA"]["point"]),
                    radius_mm=p.lsa.radius_mm + AVOID_MARGIN_MM),
               dict(name="BCA", center=r(lm["avoid_BCA"]["point"]),
                    radius_mm=p.bca.radius_mm + AVOID_MARGIN_MM)],
        branches=branches,
        description=description,
    )


def generate(arch_type: str, out_stem, voxel_mm: float | None = None) -> dict:
    """Writes OUT.obj and OUT.yaml; returns a summary of what was measured."""
    p = params_for_type(arch_type)
    if voxel_mm is not None:
        p.voxel_mm = voxel_mm
    g = build_geometry(p)
    mesh = mesh_tubes([g.aorta, *g.branches.values()], p.voxel_mm, p.blend_mm,
                      p.max_triangles)
    check_landmarks_inside(g, mesh)
    out_stem = Path(out_stem)
    out_stem.parent.mkdir(parents=True, exist_ok=True)
    obj_path = out_stem.with_suffix(".obj")
    obj_path.write_text(trimesh.exchange.obj.export_obj(
        mesh, include_normals=False, include_texture=False, header=None, digits=4))
    sha256 = hashlib.sha256(obj_path.read_bytes()).hexdigest()
    data = anatomy_dict(g, obj_path.name, sha256)
    header = (f"# Generated by `python -m drake_cath.anatomy.arch --type {arch_type} --out "
              f"{out_stem}`; do not edit by hand.\n"
              "# Frame A: x = patient left, y = posterior, z = superior; units mm.\n")
    out_stem.with_suffix(".yaml").write_text(
        header + yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=100))
    return dict(type=arch_type, obj=str(obj_path), triangles=len(mesh.faces),
                volume_mm3=round(float(mesh.volume), 1),
                bca_origin_height_mm=round(g.bca_origin_height_mm, 2),
                bca_height_in_lcca_diameters=round(
                    g.bca_origin_height_mm / (2 * p.lcca.radius_mm), 3),
                bytes=obj_path.stat().st_size)


def check_landmarks_inside(g: ArchGeometry, mesh: trimesh.Trimesh) -> None:
    names = ["start", "target", "avoid_LSA", "avoid_BCA", "RCCA", "RSA"]
    points = np.array([g.landmarks[n]["point"] for n in names])
    depth = trimesh.proximity.signed_distance(mesh, points)  # positive inside
    for name, d in zip(names, depth):
        if not d > 1.0:
            raise DrakeCathError(f"generated arch: landmark '{name}' is {d:.2f} mm inside the "
                                 f"wall (needs > 1 mm); check the branch parameters.")


def classify_arch(bca_height_mm: float, lcca_diameter_mm: float) -> str:
    ratio = bca_height_mm / lcca_diameter_mm
    return "I" if ratio < 1.0 else ("II" if ratio <= 2.0 else "III")


def measure_on_mesh(mesh: trimesh.Trimesh, g: ArchGeometry) -> dict:
    """Measures the arch type on the mesh, as an LAO angiogram would: rays from the aortic
    centreline outward in the arch plane find the outer curvature (its top) and the first
    branch mouth (the BCA, or the bovine common trunk); the LCCA diameter is twice its
    centreline's distance to the mesh."""
    i0, i1 = g.arch_range
    idx = np.arange(i0, i1, 2)
    centre = g.aorta.points_mm[idx]
    tangent = np.gradient(g.aorta.points_mm, axis=0)[idx]
    plane_normal = np.cross(g.u_A, [0.0, 0.0, 1.0])
    outward = np.cross(tangent, plane_normal)
    outward /= np.linalg.norm(outward, axis=1, keepdims=True)
    outward *= np.sign(np.sum(outward * centre, axis=1))[:, None]  # away from the arch's centre
    locations, ray_index, _ = mesh.ray.intersects_location(centre, outward, multiple_hits=False)
    reach = np.full(len(idx), np.inf)
    hit_z = np.full(len(idx), np.nan)
    reach[ray_index] = np.linalg.norm(locations - centre[ray_index], axis=1)
    hit_z[ray_index] = locations[:, 2]
    # Plain wall within 0.5 mm of the aortic radius; a mouth reaches 2 mm past it (the
    # fillet of the smooth union lies in between).
    wall = reach < g.aorta.radii_mm[idx] + 0.5
    mouth = reach > g.aorta.radii_mm[idx] + 2.0
    top_z = float(np.max(hit_z[wall]))
    first = int(np.argmax(mouth))
    rim_before = np.flatnonzero(wall[:first])[-1]
    rim_after = first + np.flatnonzero(wall[first:])[0]
    origin_z = 0.5 * (hit_z[rim_before] + hit_z[rim_after])  # the mouth's two rims
    lcca = g.branches["LCCA"]
    j = g.ostium_index["LCCA"]
    samples = lcca.points_mm[j + 40:j + 160:8]  # 10-40 mm past the ostium
    lcca_diameter = 2.0 * float(np.mean(trimesh.proximity.closest_point(mesh, samples)[1]))
    height = top_z - origin_z
    return dict(arch_top_z_mm=top_z, bca_origin_z_mm=float(origin_z), bca_height_mm=height,
                lcca_diameter_mm=lcca_diameter, ratio=height / lcca_diameter,
                type=classify_arch(height, lcca_diameter))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m drake_cath.anatomy.arch",
        description="Generate a parametric adult aortic arch mesh (OBJ, mm) and its anatomy YAML.")
    parser.add_argument("--type", choices=ARCH_TYPES, help="arch type")
    parser.add_argument("--out", help="output path without suffix, e.g. models/anatomy/arch_type1")
    parser.add_argument("--all", metavar="DIR",
                        help="generate every type into DIR (arch_type1, 2, 3, arch_bovine)")
    parser.add_argument("--voxel-mm", type=float, default=None, help="marching-cubes voxel")
    args = parser.parse_args(argv)
    jobs = []
    if args.all:
        jobs = [(t, Path(args.all) / FILE_STEMS[t]) for t in ARCH_TYPES]
    elif args.type and args.out:
        jobs = [(args.type, Path(args.out))]
    else:
        parser.error("give --type and --out, or --all DIR")
    try:
        for arch_type, out in jobs:
            print(generate(arch_type, out, args.voxel_mm))
    except DrakeCathError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
