"""`drake-cath anatomy inspect`: the JSON keys of docs/design.md and the PNG, on a tube whose
exact answers are known."""

import json
import math

import numpy as np
import pytest
import trimesh

from drake_cath import cli

RADIUS_MM, HEIGHT_MM, SECTIONS = 5.0, 60.0, 48
APOTHEM_MM = RADIUS_MM * math.cos(math.pi / SECTIONS)


@pytest.fixture(scope="module")
def inverted_tube_yaml(tmp_path_factory):
    tmp_path = tmp_path_factory.mktemp("inspect")
    with pytest.MonkeyPatch.context() as monkeypatch:
        # One cache for the module: the centerline extraction runs once.
        monkeypatch.setenv("DRAKE_CATH_CACHE", str(tmp_path / "cache"))
        yield write_tube_yaml(tmp_path)


def write_tube_yaml(tmp_path):
    mesh = trimesh.creation.cylinder(radius=RADIUS_MM, height=HEIGHT_MM, sections=SECTIONS)
    mesh.invert()
    mesh.export(tmp_path / "tube.ply")
    yaml = tmp_path / "tube.yaml"
    yaml.write_text("""name: tube
mesh: tube.ply
units: mm
start: {point: [0, 0, -20], direction: [0, 0, 1]}
target: {point: [0, 0, 20], tolerance_mm: 2.0}
avoid:
  - {name: side, center: [0, 3, 10], radius_mm: 1.0}
branches:
  - {name: tube, point: [0, 0, 0], radius_mm: 5.0}
""")
    return yaml


def test_inspect_json_reports_what_was_found_and_fixed(inverted_tube_yaml, tmp_path, capfd):
    png = tmp_path / "views" / "tube.png"
    assert cli.main(["anatomy", "inspect", str(inverted_tube_yaml), "--json",
                     "--png", str(png)]) == 0
    captured = capfd.readouterr()
    out = json.loads(captured.out)  # stdout holds only the JSON
    assert "wind inward" in captured.err
    assert out["units"] == "mm" and out["triangles"] == 4 * SECTIONS
    assert out["watertight"] is True and out["winding"] == "inward (fixed)"
    volume = 0.5 * SECTIONS * RADIUS_MM**2 * math.sin(2 * math.pi / SECTIONS) * HEIGHT_MM
    assert out["volume_mm3"] == pytest.approx(volume, abs=1e-3)
    assert np.allclose(out["bbox_mm"], [[-5, -5, -30], [5, 5, 30]], atol=1e-6)
    landmarks = out["landmarks"]
    assert set(landmarks) == {"start", "target", "avoid:side", "branch:tube"}
    for name in ("start", "target", "branch:tube"):
        assert landmarks[name]["signed_distance_mm"] == pytest.approx(APOTHEM_MM, abs=1e-3)
    # 3 mm off the axis toward a vertex of the 48-gon (at 90°): to the two facets beside it.
    assert landmarks["avoid:side"]["signed_distance_mm"] == pytest.approx(
        APOTHEM_MM - 3 * math.cos(math.pi / SECTIONS), abs=1e-3)
    assert landmarks["avoid:side"]["point_mm"] == [0, 3, 10]
    assert [b["name"] for b in out["branches"]] == ["tube"]
    assert 4.0 < out["branches"][0]["radius_mm"] <= 5.0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000


def test_inspect_text_output(inverted_tube_yaml, capfd):
    assert cli.main(["anatomy", "inspect", str(inverted_tube_yaml)]) == 0
    out = capfd.readouterr().out
    assert "winding      inward (fixed)" in out
    assert "landmark     target" in out


def test_inspect_sdf_checks_the_field(inverted_tube_yaml, capfd):
    assert cli.main(["anatomy", "inspect", str(inverted_tube_yaml), "--json", "--sdf"]) == 0
    report = json.loads(capfd.readouterr().out)["sdf"]
    assert report["points"] > 1000
    # The tube's end-cap rims are 90° edges: the kink bound 0.23 |Δn| h of sdf.py applies.
    assert report["max_abs_error_mm"] <= 0.23 * math.sqrt(2) * report["spacing_mm"]
    assert 0.3 <= report["spacing_mm"] <= 0.6
