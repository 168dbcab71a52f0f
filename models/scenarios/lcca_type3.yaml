# The paper's first task (Tamhankar & Pittiglio, sec. IV): from the descending aorta into the
# left common carotid artery (LCCA) without entering
# the left subclavian (LSA), on the generated type3 arch.
#
# Paper settings kept: l = 1.25 mm, the 0.035" angled Glidewire as tool 1, the robot's
# 100 mm stroke (tools' travel_mm). The paper explored 100 configurations: run its mode with
# `--mode paper --max-explored 100`; the budget below is the guided mode's.
# Kept too: both tools start 12.5 mm inserted at the base of the descending aorta, 45 mm
# below the LSA ostium (the target is ~90 mm along the lumen, within 12.5 + 100 mm).
# Changed, and why:
# - Catheter. Pushed alone, the stiff wire rides the descending aorta's axis into the LSA at
#   every rotation (measured at 0, ±45, ±90, ±135, 180 deg); with an angled 5 Fr catheter over
#   it the pair passes under the LSA. So tool 2 is the angled catheter and the planner moves
#   both (the paper moved only the wire).
name: lcca_type3
anatomy: ../anatomy/arch_type3.yaml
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
initial_insertion_mm: [12.5, 12.5]
# The paper's 100 mm stroke: the robot could re-grip (hardware/four_axis_robot.yaml), but
# this plan keeps within one stroke; delete the line to plan with the tools' whole insertion.
travel_mm: [100, 100]
initial_rotation_deg: [0.0, 0.0]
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
