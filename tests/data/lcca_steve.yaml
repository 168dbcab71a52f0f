# Test data: the tests' stEVE scenario, beside the hand-made anatomy YAML it names. A user
# plans the same tree from its OBJ with `drake-cath anatomy prepare` (models/anatomy/README.md).
# The paper's first task (Tamhankar & Pittiglio, sec. IV): from the descending aorta into the
# left common carotid artery (LCCA) without entering the left subclavian (LSA), on the
# stEVE patient tree (its mesh is read from ../shared, which must sit beside the repository).
#
# Paper settings kept: l = 1.25 mm, the 0.035" angled Glidewire as tool 1, the robot's
# 100 mm stroke (tools' travel_mm). The paper explored 100 configurations: run its mode with
# `--mode paper --max-explored 100`; the budget below is the guided mode's.
# Changed, and why:
# - Start depth. The stEVE start sits 75 mm below the LSA origin, not at the paper
#   phantom's: the LCCA target is ~128 mm away along the lumen, beyond 12.5 + 100 mm of wire.
#   The wire starts 30 mm in (still straight in the descending aorta, no contact).
# - Catheter. Pushed alone, the stiff wire rides the descending aorta's axis into the LSA at
#   every rotation (measured at 0, ±90, 180 deg); an angled 5 Fr catheter leading
#   the wire by its 15 mm curve passes under the LSA. So tool 2 is the angled catheter, 15 mm
#   ahead of the wire at V(0), and the planner moves both (the paper moved only the wire).
name: lcca_steve
anatomy: stEVE_dualdevicenav.yaml
tools: [radifocus_glidewire_035, vertebral_catheter_5f]
segment_length_mm: 1.25
# The goal as the paper's experiments counted success (drake_cath.planning.goals): the tip in
# the LCCA at least 20 mm past its ostium, and no tool ever more than 3 mm into the LSA or the BCA.
# Delete `goal` and `avoid` for the paper's form: the anatomy's target point (within ε) and
# its avoid spheres.
goal: {branch: LCCA, depth_mm: [20, null]}
avoid:
- {branch: LSA, beyond_mm: 3}
- {branch: BCA, beyond_mm: 3}
initial_insertion_mm: [30.0, 45.0]
# The paper's 100 mm stroke: the robot could re-grip (hardware/four_axis_robot.yaml), but
# this plan keeps within one stroke; delete the line to plan with the tools' whole insertion.
travel_mm: [100, 100]
# This anatomy YAML has no bend_reference, so rotation 0 is an arbitrary direction; the
# operator turns the curves toward the arch apex (the aortic_arch landmark), which is
# -110.2 deg here (0 on the generated arches, whose bend_reference points there).
initial_rotation_deg: [-110.0, -110.0]
# The plans move both tools' insertions and rotations: the paper's actuator twice, one board
# per tool (hardware/README.md). `drake-cath plan --robot` plans for another robot.
robot: ../../hardware/four_axis_robot.yaml
planner:
  mode: guided
  max_explored: 1500
  time_budget_s: 1800
  seed: 0
  # null: derived from ε and the tip shape (ΔM·l <= 2ε; Δθ sweeps the tip by ~ε).
  step_segments: null
  step_rotation_deg: null
  actuated_tools: [radifocus_glidewire_035, vertebral_catheter_5f]
  # SNOPT must reproduce every step of a plan that reaches, or the move is discarded as
  # multi-stable (a real wire could snap either way) and the search goes on (README,
  # Planning). It adds SNOPT's replay time, not counted as planning time; `--verify-with
  # none` skips it for a quick look.
  verify_with: snopt
# The SQP path (drake_cath.statics.sqp); !Snopt {} and !Ipopt {} are the references.
statics: !FastSqp {}
