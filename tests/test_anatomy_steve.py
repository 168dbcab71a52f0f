"""The real case: the stEVE vessel tree from ../shared (skipped when it is absent)."""

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from drake_cath import cli
from drake_cath.anatomy import sdf
from drake_cath.anatomy.anatomy import BAND_M, load_anatomy
from drake_cath.anatomy.spec import load_anatomy_spec
from drake_cath.core.units import MM

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(__file__).resolve().parents[2] / "shared" / "anatomy" / "stEVE_dualdevicenav"
YAML = ROOT / "tests" / "data" / "stEVE_dualdevicenav.yaml"
pytestmark = pytest.mark.skipif(not SHARED.is_dir(), reason="../shared/anatomy is absent")

# shared/anatomy/README.md: VMTK centerline points (mesh frame, mm) and lumen radii.
REFERENCE = {
    "start": ((-325.01, 63.95, -79.36), 14.0),
    "target": ((-418.55, 41.65, -20.71), 4.1),
    "avoid:LSA": ((-409.72, 49.77, -38.74), 4.0),
    "avoid:BCA": ((-405.89, 18.09, -16.98), 5.0),
    "branch:LCCA": ((-400.53, 36.73, -22.93), 4.9),
    "branch:LSA": ((-400.55, 48.38, -38.26), 5.3),
    "branch:BCA": ((-396.73, 21.11, -15.77), 7.3),
    "branch:aortic_arch": ((-389.63, 43.21, -32.52), 11.3),
}


@pytest.fixture(scope="module")
def steve():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        anatomy = load_anatomy(YAML)
    anatomy.caught = [str(w.message) for w in caught]
    return anatomy


def test_yaml_points_to_shared_by_relative_path():
    spec = load_anatomy_spec(YAML)
    assert not Path(spec.mesh).is_absolute()
    assert spec.mesh_path() == (SHARED / "vessel_architecture_collision.obj").resolve()
    assert spec.sha1 and spec.sha256 and spec.units == "mm"


def test_inward_winding_is_detected_and_fixed(steve):
    r = steve.report
    assert r.winding == "inward (fixed)"
    assert any("wind inward" in m for m in steve.caught)
    assert not any("units" in m for m in steve.caught)  # mm, as declared
    assert (r.triangles, r.watertight) == (3584, True)
    assert len(steve.mesh_A.vertices) == 1786  # after merging the OBJ's split vertices
    assert r.volume_mm3 == pytest.approx(316_627.6, abs=0.5)
    assert steve.mesh_A.volume > 0
    assert np.allclose(r.bbox_mm, [[-608.44, -82.93, -95.79], [-17.22, 142.54, 34.36]],
                       atol=0.01)


def test_landmarks_match_the_reference_radii(steve):
    distances = steve.landmark_distances_m()
    points = steve.landmarks_A()
    for name, (point, radius) in REFERENCE.items():
        assert np.allclose(points[name] / MM, point)
        # The reference radii come from a 0.6 mm voxel remesh; this is the raw mesh.
        assert distances[name] / MM == pytest.approx(radius, abs=0.3), name


def test_task_geometry(steve):
    target = steve.target_A / MM
    ostium = np.array(REFERENCE["branch:LCCA"][0])
    assert 15.0 <= np.linalg.norm(target - ostium) <= 25.0
    lcca = json.loads((SHARED / "centerlines" / "Centerline curve - LCCA.mrk.json").read_text())
    curve = np.array([p["position"] for p in lcca["markups"][0]["controlPoints"]])
    assert np.min(np.linalg.norm(curve - target, axis=1)) < 2.0  # on the Slicer LCCA too
    assert steve.target_tolerance_m == pytest.approx(2 * MM)
    for region in steve.avoid:
        gap = np.linalg.norm(region.center_W - steve.p_W_target)
        assert gap > region.radius_m + steve.target_tolerance_m + 5 * MM, region.name
    assert {a.name for a in steve.avoid} == {"LSA", "BCA"}
    # The start looks up the descending aorta toward the arch.
    z = steve.R_WB[:, 2]
    apex = np.array(REFERENCE["branch:aortic_arch"][0]) * MM
    assert z @ (apex - steve.p_WB) / np.linalg.norm(apex - steve.p_WB) > 0.5
    # It is the aorta's tangent there: straight ahead the lumen stays wide for 20 mm (the
    # aorta bows backwards beyond, so a straight wire meets the wall after ~30 mm).
    ahead = steve.p_WB + np.outer([10, 20], z) * MM
    assert np.all(steve.exact_signed_distance(ahead) > 7 * MM)


def test_inspect_json(capsys):
    assert cli.main(["anatomy", "inspect", str(YAML), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["winding"] == "inward (fixed)" and out["units"] == "mm"
    assert out["triangles"] == 3584 and out["watertight"] is True
    assert out["volume_mm3"] == pytest.approx(316_627.6, abs=0.5)
    assert {"start", "target", "avoid:LSA", "avoid:BCA"} <= set(out["landmarks"])
    assert all(v["signed_distance_mm"] > 0 for v in out["landmarks"].values())
    assert {b["name"] for b in out["branches"]} >= {"LCCA", "LSA", "BCA"}


def test_smooth_distance_at_the_arch(steve):
    """The field at the anatomy's own spacing, on a box around the arch and its ostia (the
    sharpest facets in reach). This coarse mesh (~7 mm edges, median 28° and up to 115°
    between facets) makes the coarse spline miss by up to ~0.1 mm at its sharpest creases,
    so the kink model of sdf_fine.py refines the tiles there."""
    centre = np.array(REFERENCE["branch:aortic_arch"][0]) * MM
    field = sdf.SmoothSignedDistance.build(steve._exact_A, centre - 0.022, centre + 0.022,
                                           steve.field_spacing_m(), BAND_M)
    assert field.h == pytest.approx(0.3 * MM)
    # The model predicts more than the target for the coarse spline, and meets it refined.
    assert sdf.KINK_ERROR_PER_JUMP * 2 * np.sin(np.radians(60) / 2) * field.h > 0.05 * MM
    assert field.fine.ratio >= 2 and field.stats.fine_tiles > 0
    rng = np.random.default_rng(0)
    p = centre + rng.uniform(-0.018, 0.018, (60000, 3))
    exact = steve._exact_A(p)
    p, exact = p[np.abs(exact) <= 3 * MM], exact[np.abs(exact) <= 3 * MM]
    assert len(p) > 5000 and field.covers(p).all()
    d, grad = field(p)
    error = d - exact
    assert np.max(np.abs(error)) <= 0.05 * MM
    # The refined tiles are the few near sharp creases, not the whole wall.
    assert 0.01 < field.refined(p).mean() < 0.5
    step = 1e-7
    fd = np.stack([(field(p[:500] + step * e)[0] - field(p[:500] - step * e)[0]) / (2 * step)
                   for e in np.eye(3)], axis=1)
    assert np.max(np.abs(fd - grad[:500])) <= 1e-6
