"""Robots as data: the three shipped robots load, their drive trains give the settings files'
steps/unit, and a malformed robot is refused naming the field and the fix."""

from pathlib import Path

import pytest

from drake_cath.actuation.grbl_settings import controller_settings, load_checked_robot
from drake_cath.core.errors import ConfigError
from drake_cath.core.robot import load_robot

HARDWARE = Path(__file__).resolve().parents[1] / "hardware"
WIRE, CATHETER = "radifocus_glidewire_035", "vertebral_catheter_5f"


@pytest.mark.parametrize("name, boards, dofs", [
    ("paper_guidewire_robot", ["wire"], [(WIRE, "insertion"), (WIRE, "rotation")]),
    ("two_tool_robot", ["tools"], [(WIRE, "insertion"), (WIRE, "rotation"),
                                   (CATHETER, "insertion")]),
    ("four_axis_robot", ["wire", "catheter"], [(WIRE, "insertion"), (WIRE, "rotation"),
                                               (CATHETER, "insertion"), (CATHETER, "rotation")]),
])
def test_shipped_robots(name, boards, dofs):
    robot = load_checked_robot(HARDWARE / f"{name}.yaml")
    assert [c.name for c in robot.controllers] == boards
    assert robot.dofs() == dofs
    for controller in robot.controllers:
        settings = controller_settings(robot, controller)
        for axis in controller.axes:
            assert settings[100 + axis.settings_index] == pytest.approx(axis.steps_per_unit,
                                                                        rel=1e-6)
            # the paper's numbers: 3200 steps/mm, 0.75 deg per microstep
            expected = 3200.0 if axis.dof == "insertion" else 3200.0 / 2400.0
            assert axis.steps_per_unit == pytest.approx(expected)
    record = robot.record()
    assert record["name"] == name and len(record["sha256"]) == 64
    assert record["dofs"] == [list(d) for d in dofs]


def test_two_tool_robot_uses_z_for_the_catheter_stage():
    robot = load_robot(HARDWARE / "two_tool_robot.yaml")
    z = robot.controllers[0].axes[2]
    assert (z.grbl_axis, z.tool, z.dof, z.travel) == ("Z", CATHETER, "insertion", 100.0)
    assert not robot.drives(CATHETER, "rotation")


def _write(tmp_path, text):
    path = tmp_path / "robot.yaml"
    path.write_text(text)
    return path


def test_a_robot_axis_driving_a_dof_twice_is_refused(tmp_path):
    text = (HARDWARE / "paper_guidewire_robot.yaml").read_text().replace(
        "dof: rotation", "dof: insertion").replace(
        "drive: !GearPair {motor_gear_teeth: 80, tool_gear_teeth: 12}",
        "drive: !LeadScrew {lead_mm: 1.0}")
    with pytest.raises(ConfigError, match="already drives"):
        load_robot(_write(tmp_path, text))


def test_a_rotation_on_a_lead_screw_is_refused(tmp_path):
    text = (HARDWARE / "paper_guidewire_robot.yaml").read_text().replace(
        "drive: !GearPair {motor_gear_teeth: 80, tool_gear_teeth: 12}",
        "drive: !LeadScrew {lead_mm: 1.0}")
    with pytest.raises(ConfigError, match="GearPair"):
        load_robot(_write(tmp_path, text))


def test_a_settings_file_that_disagrees_is_refused(tmp_path):
    text = (HARDWARE / "paper_guidewire_robot.yaml").read_text()
    (tmp_path / "paper_guidewire_robot.grbl.txt").write_text(
        (HARDWARE / "paper_guidewire_robot.grbl.txt").read_text().replace("$100=3200",
                                                                          "$100=3000"))
    with pytest.raises(ConfigError, match=r"\$100=3000.0 but the robot"):
        load_checked_robot(_write(tmp_path, text))
