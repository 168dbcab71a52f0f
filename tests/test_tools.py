"""Tool specs: the shipped YAMLs and clear errors for bad ones."""

import math

import numpy as np
import pytest

from drake_cath.core.errors import ConfigError
from drake_cath.core.tools import TOOLS_DIR, load_tool, segment_properties

GOOD = """\
name: test_wire
kind: guidewire
outer_diameter_mm: 0.889
length_mm: 2600
travel_mm: 100
material: {youngs_modulus_GPa: 70, poisson_ratio: 0.33, density_g_cm3: 6.45}
tip_sections:
  - {length_mm: 10, bend_angle_deg: 45}
"""


def write(tmp_path, text):
    path = tmp_path / "tool.yaml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("path", sorted(TOOLS_DIR.glob("*.yaml")), ids=lambda p: p.stem)
def test_shipped_tools_load(path):
    tool = load_tool(path)
    assert tool.name == path.stem


def test_glidewire_stiffness_from_the_paper_values():
    wire = load_tool("radifocus_glidewire_035")
    expected = 70e9 * math.pi * (0.889e-3) ** 4 / 64  # E·πd⁴/64
    assert wire.body_bending_stiffness() == pytest.approx(expected, rel=1e-12)
    assert 290e-6 <= wire.body_bending_stiffness() <= 4900e-6  # Harrison et al. 2011 range
    catheter = load_tool("glidecath_5f")
    assert catheter.body_bending_stiffness() < wire.body_bending_stiffness() / 5


def test_rest_curvature_is_bend_angle_over_bend_length(tmp_path):
    tool = load_tool(write(tmp_path, GOOD))
    l = 1.25e-3
    K, rest = segment_properties(tool, 40, l)
    # The distal 10 mm (8 segments) carry 45°; the total bend is exact.
    assert np.sum(rest[:, 1]) == pytest.approx(math.radians(45), rel=1e-12)
    assert np.allclose(rest[-8:, 1], math.radians(45) / 8)
    assert np.all(rest[:-8] == 0) and np.all(rest[:, [0, 2]] == 0)
    EI = tool.body_bending_stiffness()
    assert np.allclose(K, np.array([EI, EI, EI / 1.33]) / l)


def test_straddling_segment_gets_the_bend_inside_it(tmp_path):
    tool = load_tool(write(tmp_path, GOOD.replace("length_mm: 10,", "length_mm: 10.5,")))
    _, rest = segment_properties(tool, 20, 1.25e-3)
    assert np.sum(rest[:, 1]) == pytest.approx(math.radians(45), rel=1e-12)
    assert rest[-9, 1] == pytest.approx(math.radians(45) * 0.5 / 10.5, rel=1e-12)


@pytest.mark.parametrize("edit, field", [
    (("length_mm: 2600", "length_mm: -5"), "length_mm"),
    (("outer_diameter_mm: 0.889\n", ""), "outer_diameter_mm"),
    (("kind: guidewire", "kind: guidewire\ncolour: blue"), "colour"),
    (("outer_diameter_mm: 0.889", "outer_diameter_mm: 0.035"), "outer_diameter_mm"),
    (("outer_diameter_mm: 0.889", "outer_diameter_mm: 889"), "outer_diameter_mm"),
    (("density_g_cm3: 6.45", "density_g_cm3: -1"), "density_g_cm3"),
    (("length_mm: 2600", "length_mm: 2.6"), "length_mm"),
])
def test_bad_tool_yaml_names_the_field(tmp_path, edit, field):
    path = write(tmp_path, GOOD.replace(*edit))
    with pytest.raises(ConfigError, match=field) as info:
        load_tool(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_wrong_units_message_says_millimetres(tmp_path):
    path = write(tmp_path, GOOD.replace("outer_diameter_mm: 0.889", "outer_diameter_mm: 0.035"))
    with pytest.raises(ConfigError, match="millimetres"):
        load_tool(path)
