"""The statics against a mesh lumen: the smooth field keeps the guidewire inside the exact
mesh wall (penetration <= 0.05 mm) where it presses on it."""

import numpy as np
import pytest
import trimesh

from drake_cath.anatomy.anatomy import load_anatomy
from drake_cath.core.tools import load_tool
from drake_cath.core.units import MM

statics = pytest.importorskip("drake_cath.statics.telescoping")



def test_guidewire_in_a_tilted_tube_touches_without_penetrating(tmp_path, monkeypatch):
    monkeypatch.setenv("DRAKE_CATH_CACHE", str(tmp_path / "cache"))
    trimesh.creation.cylinder(radius=4.0, height=90.0, sections=40).export(tmp_path / "t.stl")
    # The introducer points 12° off the tube's axis: the wire must meet the wall.
    tilt = np.radians(12.0)
    (tmp_path / "t.yaml").write_text(f"""name: tilted
mesh: t.stl
units: mm
start: {{point: [0, 0, -35], direction: [{np.sin(tilt)}, 0, {np.cos(tilt)}]}}
target: {{point: [0, 0, 30]}}
""")
    anatomy = load_anatomy(tmp_path / "t.yaml", reach_m=0.06)
    wire = load_tool("radifocus_glidewire_035")
    chain = statics.TelescopingStatics([wire], 1.25 * MM, anatomy.p_WB, anatomy.R_WB,
                                       anatomy.lumen)
    result = None
    for segments in range(4, 37, 4):  # quasi-static insertion to 45 mm
        result = chain.solve([segments], [0.0], warm_start=result)
        assert result.success, result.status
    assert len(result.contact_nodes) > 0
    # Without the wall the tip would be 45 mm · sin 12° = 9.4 mm off the axis.
    assert np.hypot(*result.p_tip_W[:2]) < 4 * MM
    clearance = anatomy.exact_signed_distance(result.p_W) - wire.radius_m
    assert -0.05 * MM <= np.min(clearance) <= 0.05 * MM  # touching, by the exact distance
