"""`drake-cath anatomy prepare` (drake_cath.anatomy.prepare, skeleton, tree_labels, intake):
automatic labels and landmarks against known answers.

- The generated arches (types I, II, III, bovine) carry their true labels, centrelines and
  ostia (drake_cath.anatomy.arch): the automatic labels must equal them, the ostia fall within
  2 mm, the start within 2 mm of the generator's.
- The stEVE tree's reference landmarks (../shared/anatomy/README.md, VMTK 1.5.2 on a 0.6 mm
  remesh, matched to its Slicer curves): within 3 mm, each label right. Skipped when ../shared
  is absent (DRAKE_CATH_SHARED_DIR names another folder holding `anatomy/`).

VMTK takes seconds per mesh: each mesh is prepared once per module.
"""

import dataclasses
import json
import os
from pathlib import Path

import numpy as np
import pytest
import trimesh

from drake_cath import cli
from drake_cath.anatomy import (
    arch,
    centerlines,
    intake,
    mesh_io,
    prepare,
    skeleton,
    tree_labels,
)
from drake_cath.anatomy.anatomy import load_anatomy
from drake_cath.anatomy.branches import branch_map
from drake_cath.anatomy.cli import relabel_by_branch_map
from drake_cath.anatomy.spec import load_anatomy_spec
from drake_cath.core.errors import AnatomyError
from drake_cath.planning.targets import reach_check, target_scenario

REPO = Path(__file__).resolve().parents[1]
MODELS = REPO / "models" / "anatomy"
SHARED = Path(os.environ.get("DRAKE_CATH_SHARED_DIR") or REPO.parent / "shared")
STEVE_OBJ = SHARED / "anatomy" / "stEVE_dualdevicenav" / "vessel_architecture_collision.obj"
UP = np.array([0.0, 0.0, 1.0])  # the generated arches' frame: x left, y posterior, z superior
NAMES = {"aorta", "BCA", "RCCA", "RSA", "LCCA", "LSA"}


@pytest.fixture(scope="module", autouse=True)
def module_cache(tmp_path_factory):
    """VMTK's lines are cached for this module only (one mesh prepared twice reuses them)."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("DRAKE_CATH_CACHE", str(tmp_path_factory.mktemp("cache")))
        yield


@pytest.fixture(scope="module")
def prepared():
    """{arch type: (generator geometry, Prepared)}, each computed on first use."""
    cache = {}

    def get(arch_type):
        if arch_type not in cache:
            g = arch.build_geometry(arch.params_for_type(arch_type))
            mesh, _ = mesh_io.load_mesh(MODELS / f"{arch.FILE_STEMS[arch_type]}.obj")
            cache[arch_type] = (g, prepare.prepare(mesh, UP, digest=mesh_io.mesh_digest(mesh)))
        return cache[arch_type]
    return get


@pytest.mark.parametrize("arch_type", arch.ARCH_TYPES)
def test_generated_arch_labels_ostia_and_start(prepared, arch_type):
    g, prep = prepared(arch_type)
    assert set(prep.branches) == NAMES
    assert prep.labels.bovine == (arch_type == "bovine")
    for name in NAMES - {"aorta"}:
        b = prep.branches[name]
        assert b.parent == arch.branch_parent(g.params, name), name
        truth = g.branches[name].points_mm[g.ostium_index[name]]
        assert np.linalg.norm(b.centerline_mm[0] - truth) < 2.0, name
        assert b.radius_mm == pytest.approx(g.branches[name].radii_mm[0], abs=0.5), name
    # The paper's start: on the descending aorta's centreline 45 mm below the LSA's ostium,
    # along its tangent toward the arch, bending toward the ascending side.
    lsa_ostium = g.branches["LSA"].points_mm[g.ostium_index["LSA"]]
    assert prep.start_mm[2] == pytest.approx(lsa_ostium[2] - 45.0, abs=1.0)
    k = int(np.argmin(np.linalg.norm(g.aorta.points_mm - prep.start_mm, axis=1)))
    assert k > (g.arch_range[0] + g.arch_range[1]) // 2  # past the apex: descending
    assert np.linalg.norm(g.aorta.points_mm[k] - prep.start_mm) < 2.0
    tangent = g.aorta.points_mm[k - 8] - g.aorta.points_mm[k + 8]
    tangent /= np.linalg.norm(tangent)
    assert np.degrees(np.arccos(np.clip(prep.direction @ tangent, -1, 1))) < 5.0
    if arch_type in ("I", "bovine"):  # below the arch's foot: the generator's start itself
        assert np.linalg.norm(prep.start_mm - g.landmarks["start"]["point"]) < 2.0
    assert prep.bend_reference @ -g.u_A > np.cos(np.radians(20.0))


def test_usable_lengths_stop_short_of_the_caps(prepared):
    g, prep = prepared("I")
    for name in ("LCCA", "LSA", "RCCA", "RSA"):
        tube = g.branches[name]
        past_ostium = np.linalg.norm(np.diff(tube.points_mm[g.ostium_index[name]:], axis=0),
                                     axis=1).sum()
        # The generator's centreline ends at its cap's centre, one radius inside the cap.
        assert prep.branches[name].length_mm == pytest.approx(past_ostium, abs=3.0), name


def test_nearest_centreline_labels_are_right_on_the_generated_arch(tmp_path, prepared):
    """Points on the generator's centrelines (a few mm past each ostium, and the descending
    aorta) get the generator's label from the prepared YAML's branch map."""
    g, prep = prepared("I")
    data = prepare.anatomy_dict(prep, MODELS / "arch_type1.obj", tmp_path / "p.yaml", "mm")
    (tmp_path / "p.yaml").write_text(prepare.yaml_text(data, prep, []))
    branches = branch_map(load_anatomy_spec(tmp_path / "p.yaml"))
    for name in NAMES - {"aorta"}:
        tube = g.branches[name]
        points = tube.points_mm[g.ostium_index[name] + 12::20]  # from 3 mm past the ostium
        k, _ = branches.label(points)
        assert {branches.names[i] for i in k} == {name}, name
    k, _ = branches.label(g.aorta.points_mm[g.arch_range[1] + 40::40])
    assert {branches.names[i] for i in k} == {"aorta"}


def test_slicer_ras_stl_and_vtp_then_plan_target(tmp_path, capsys):
    """3D Slicer writes models in RAS (x toward the patient's right, y anterior): the
    generated arch with x and y negated, as STL and as VTP. `prepare --frame RAS` reads both
    alike and writes a YAML that `plan --anatomy ... --target LCCA` takes, a review figure
    and each branch's distance against the tools' reach."""
    import vtk  # optional heavy dependency, as in the package

    mesh, _ = mesh_io.load_mesh(MODELS / "arch_type1.obj")
    ras = mesh.copy()
    ras.apply_transform(np.diag([-1.0, -1.0, 1.0, 1.0]))
    stl = tmp_path / "Segment_1.stl"
    ras.export(stl)
    vtp = tmp_path / "Segment_1.vtp"
    writer = vtk.vtkXMLPolyDataWriter()
    writer.SetInputData(centerlines._to_polydata(ras))
    writer.SetFileName(str(vtp))
    writer.Write()
    g = arch.build_geometry(arch.params_for_type("I"))
    truth = g.branches["LCCA"].points_mm[g.ostium_index["LCCA"]] * [-1, -1, 1]
    for path in (stl, vtp):
        out = tmp_path / f"patient_{path.suffix[1:]}.yaml"
        assert cli.main(["anatomy", "prepare", str(path), "--frame", "RAS", "--out", str(out),
                         "--json"]) == 0
        summary = json.loads(capsys.readouterr().out)
        assert summary["units"] == "mm" and summary["warnings"] == [], path.suffix
        rows = {r["branch"]: r for r in summary["branches"]}
        assert set(rows) == NAMES - {"aorta"}
        ostium = np.array(rows["LCCA"]["ostium_mm"])
        assert np.linalg.norm(ostium - truth) < 2.0, path.suffix
        assert rows["LCCA"]["within_reach"] and not rows["RCCA"]["within_reach"]
        assert out.with_suffix(".png").stat().st_size > 10_000
        scenario = target_scenario(out, "LCCA")
        assert scenario.goal.branch == "LCCA"
        assert {a.branch for a in scenario.avoid} == {"BCA", "LSA"}
        assert reach_check(out, "LCCA") == ""


def test_goal_beyond_the_tools_reach_is_reported():
    """With the paper's 100 mm stroke and no re-grip, the type III LCCA goal is beyond the
    wire's reach; the re-gripping robot `--target` uses reaches it."""
    anatomy = MODELS / "arch_type3.yaml"
    stroke_only = dataclasses.replace(target_scenario(anatomy, "LCCA"), travel_mm=[100.0, 100.0])
    message = reach_check(anatomy, "LCCA", scenario=stroke_only)
    assert "114.2 mm along the centrelines" in message and "reach of 112.5 mm" in message
    assert reach_check(anatomy, "LCCA") == ""


# -- robust intake: the same tree in other units, frames, windings and orientations ----------

def _junctions(mesh, superior):
    sk = skeleton.skeleton_of(mesh)
    labels = tree_labels.label_tree(sk, superior)
    return {n: sk.points_mm[b.nodes[min(3, len(b.nodes) - 1)]]
            for n, b in labels.branches.items()}, labels


def test_metres_inward_normals_and_a_90_degree_turn_give_the_same_labels(tmp_path):
    mesh, _ = mesh_io.load_mesh(MODELS / "arch_type1.obj")
    ref, _ = _junctions(mesh, UP)
    # Metres: decided from the size, and the same mesh in mm comes out.
    metres = tmp_path / "arch_m.stl"
    scaled = mesh.copy()
    scaled.apply_scale(1e-3)
    scaled.invert()  # and wound inward
    scaled.export(metres)
    got = intake.read_patient_mesh(metres, "auto")
    assert got.units == "m" and "units: m (auto" in got.notes[0]
    assert got.mesh_mm.volume > 0  # flipped outward
    # Turned 90 degrees about x, with no frame: superior is inferred from the branches.
    R = trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0])
    turned = got.mesh_mm.copy()
    turned.apply_transform(R)
    found, labels = _junctions(turned, None)
    assert set(found) == set(ref) == NAMES
    up_turned = R[:3, :3] @ UP
    assert labels.superior @ up_turned > 0.9
    back = R[:3, :3].T
    for name in ("BCA", "LCCA", "LSA"):
        assert np.linalg.norm(back @ found[name] - ref[name]) < 3.0, name


def test_lps_against_ras_says_which_is_left(prepared):
    _, prep = prepared("I")
    prep.warnings.clear()
    prepare.frame_notes(prep, "LPS")  # the generated arches' frame is LPS
    assert prep.warnings == []
    prepare.frame_notes(prep, "RAS")  # read as RAS the LSA would lie right of the BCA
    assert any("mirrored (RAS vs LPS)" in w for w in prep.warnings)
    prepare.frame_notes(prep, "mesh")
    assert any("left and right are unknown" in w for w in prep.warnings)


# -- bad input: one line naming the problem and the fix --------------------------------------

def one_line(args, tmp_path, capsys):
    assert cli.main(["anatomy", "prepare", *args, "--out", str(tmp_path / "x.yaml")]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1, lines
    return lines[0]


def tube(length=120.0, radius=8.0):
    return trimesh.creation.cylinder(radius=radius, height=length, sections=48)


def test_metres_declared_on_a_mm_mesh_is_one_line(tmp_path, capsys):
    path = tmp_path / "arch.stl"
    tube().export(path)
    line = one_line([str(path), "--units", "m"], tmp_path, capsys)
    assert "not in m; use --units mm" in line


@pytest.mark.parametrize("shape", ["sphere", "tube"])
def test_not_an_aortic_tree(shape, tmp_path):
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=30.0) if shape == "sphere" \
        else tube()
    with pytest.raises(AnatomyError, match="not an aortic tree"):
        tree_labels.label_tree(skeleton.skeleton_of(mesh), None)


def test_no_branch_can_be_the_lsa():
    p = arch.params_for_type("I")
    g = arch.build_geometry(p)
    tubes = [g.aorta] + [t for n, t in g.branches.items() if n not in ("LSA", "LCCA")]
    mesh = arch.mesh_tubes(tubes, 1.6, p.blend_mm)
    with pytest.raises(AnatomyError, match="no branch can be the LSA"):
        tree_labels.label_tree(skeleton.skeleton_of(mesh), UP)


def test_too_coarse_even_after_remeshing():
    mesh, _ = mesh_io.load_mesh(MODELS / "arch_type1.obj")
    small = mesh.copy()
    small.apply_scale(0.15)  # 51 mm across: plausible, but its LCCA is 0.56 mm in radius
    with pytest.raises(AnatomyError, match="too coarse for centrelines even after remeshing"):
        prepare.vmtk_lines(prepare.decimate(small, 2000), np.zeros(3), {"a": np.ones(3)},
                           r_min=0.56, use_cache=False)


def test_non_manifold_edges_are_repaired_and_reported(tmp_path):
    mesh = tube()
    faces = np.vstack([mesh.faces, mesh.faces[:6, ::-1][:, [0, 2, 1]]])  # 6 doubled faces
    path = tmp_path / "nm.stl"
    trimesh.Trimesh(mesh.vertices, faces, process=False).export(path)
    with pytest.raises(AnatomyError, match="non-manifold"):
        mesh_io.load_mesh(path)
    got = intake.read_patient_mesh(path, "auto")
    assert got.repaired
    text = " ".join(got.notes)
    assert "MeshFix" in text and "volume" in text and "no component or branch dropped" in text
    assert got.mesh_mm.volume == pytest.approx(mesh.volume, rel=0.02)


def test_a_repair_that_drops_a_vessel_is_refused(tmp_path):
    second = tube(100.0, 5.0)
    second.apply_translation([40.0, 0.0, 0.0])
    path = tmp_path / "two.stl"
    trimesh.util.concatenate([tube(), second]).export(path)
    with pytest.raises(AnatomyError, match=r"drop a part .* \(a vessel or a component"):
        intake.read_patient_mesh(path, "auto")


def test_config_errors_name_the_section_and_the_file(tmp_path):
    text = (MODELS / "arch_type1.yaml").read_text().replace("tolerance_mm: 2.0",
                                                            "tolerance: 2.0")
    text = text.replace("mesh: arch_type1.obj", f"mesh: {MODELS / 'arch_type1.obj'}")
    bad = tmp_path / "patient.yaml"
    bad.write_text(text)
    with pytest.raises(Exception, match=r"patient\.yaml: unknown key 'target\.tolerance'"):
        load_anatomy_spec(bad)


# -- the stEVE tree ---------------------------------------------------------------------------

# shared/anatomy/README.md, mesh frame, mm.
STEVE_REF = dict(
    LCCA_target=(-418.55, 41.65, -20.71), LSA_avoid=(-409.72, 49.77, -38.74),
    BCA_avoid=(-405.89, 18.09, -16.98), LCCA_ostium=(-400.53, 36.73, -22.93),
    LSA_ostium=(-400.55, 48.38, -38.26), BCA_ostium=(-396.73, 21.11, -15.77))
STEVE_START = (-325.01, 63.95, -79.36)  # 75 mm along the aorta below the LSA's origin
STEVE_LSA_ORIGIN = (-386.60, 53.28, -48.29)


@pytest.mark.skipif(not STEVE_OBJ.is_file(), reason="../shared/anatomy is absent")
def test_steve_labels_and_landmarks_match_the_reference():
    got = intake.read_patient_mesh(STEVE_OBJ, "auto")
    assert got.units == "mm"
    prep = prepare.prepare(got.mesh_mm, None, digest=mesh_io.mesh_digest(got.mesh_mm))
    b = prep.branches
    assert {"BCA", "LCCA", "LSA", "RCCA", "RSA"} <= set(b) and not prep.labels.bovine
    found = dict(LCCA_target=b["LCCA"].at_depth(20.0), LSA_avoid=b["LSA"].at_depth(10.0),
                 BCA_avoid=b["BCA"].at_depth(10.0), LCCA_ostium=b["LCCA"].centerline_mm[0],
                 LSA_ostium=b["LSA"].centerline_mm[0], BCA_ostium=b["BCA"].centerline_mm[0])
    for name, ref in STEVE_REF.items():
        assert np.linalg.norm(found[name] - ref) < 3.0, name
    # The reference start and LSA origin lie on the prepared aorta, 75 mm apart along it.
    aorta = b["aorta"]
    s = prepare._arclength(aorta.centerline_mm)
    k_origin, d_origin = prepare._nearest(aorta.centerline_mm, np.array(STEVE_LSA_ORIGIN))
    k_start, d_start = prepare._nearest(aorta.centerline_mm, np.array(STEVE_START))
    assert d_origin < 3.0 and d_start < 3.0
    assert s[k_start] - s[k_origin] == pytest.approx(75.0, abs=3.0)
    # The LSA runs on toward the arm; the vertebral it gives off is an extra.
    lsa_end = b["LSA"].centerline_mm[-1]
    assert lsa_end[1] > 100.0  # the left arm: y = 138 at the mesh's end (README's frame)
    # Each landmark is labelled with its own branch by the nearest centreline.
    lines = {n: x.centerline_mm for n, x in b.items()}
    for name, ref in STEVE_REF.items():
        nearest = min(lines, key=lambda n: np.min(np.linalg.norm(lines[n] - ref, axis=1)))
        assert nearest == name.split("_")[0], name


def test_inspect_names_a_descending_aorta_point_aorta_not_lcca():
    """`anatomy inspect --json` named the descending-aorta landmark's centreline "LCCA": every
    VMTK line runs from the start up that trunk. The YAML's labels name it."""
    anatomy = load_anatomy(MODELS / "arch_type1.yaml")
    rows = [dict(name=b.name, point_mm=list(b.point), centerline="LCCA")
            for b in anatomy.spec.branches]
    named = {r["name"]: r["centerline"] for r in relabel_by_branch_map(anatomy, rows)}
    assert named["descending_aorta"] == named["ascending_aorta"] == "aorta"
    for name in ("BCA", "LCCA", "LSA", "RCCA", "RSA"):
        assert named[name] == name


def test_open_ends_are_found_as_boundary_loops_and_capped(tmp_path):
    mesh = tube()
    top = mesh.triangles_center[:, 2] > 59.9
    path = tmp_path / "open.stl"
    trimesh.Trimesh(mesh.vertices, mesh.faces[~top]).export(path)  # one end cut open
    with pytest.raises(AnatomyError, match="open"):
        mesh_io.load_mesh(path)
    got = intake.read_patient_mesh(path, "auto")
    text = " ".join(got.notes)
    assert "1 open end(s)" in text and "[0.0, 0.0, 60.0]" in text
    assert got.mesh_mm.is_watertight
    assert got.mesh_mm.volume == pytest.approx(mesh.volume, rel=0.02)
