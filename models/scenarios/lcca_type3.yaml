# The paper's first task (Tamhankar & Pittiglio, sec. IV): from the descending aorta into the
# left common carotid artery (LCCA, target within ε = 2 mm, from the anatomy YAML) without
# entering the left subclavian (LSA), on the generated type3 arch.
#
# Paper settings kept: l = 1.25 mm, the 0.035" angled Glidewire as tool 1, the robot's
# 100 mm stroke (tools' travel_mm). The paper explored 100 configurations: run its mode with
# `--mode paper --max-explored 100`; the budget below is the guided mode's.
# Changed, and why:
# - Start depth. This arch's introducer sits 80 mm below the LSA, not at the paper
#   phantom's: the LCCA target is ~121 mm away along the lumen, beyond 12.5 + 100 mm of wire.
#   The wire starts 30 mm in (still straight in the descending aorta, no contact).
# - Catheter. Pushed alone, the stiff wire rides the descending aorta's axis into the LSA at
#   every rotation (measured at 0, ±45, ±90, ±135, 180 deg); an angled 5 Fr catheter leading
#   the wire by its 15 mm curve passes under the LSA. So tool 2 is the angled catheter, 15 mm
#   ahead of the wire at V(0), and the planner moves both (the paper moved only the wire).
name: lcca_type3
anatomy: ../anatomy/arch_type3.yaml
tools: [radifocus_glidewire_035, vertebral_catheter_5f]
segment_length_mm: 1.25
initial_insertion_mm: [30.0, 45.0]
initial_rotation_deg: [0.0, 0.0]
planner:
  mode: guided
  max_explored: 600
  time_budget_s: 1800
  seed: 0
  # null: derived from ε and the tip shape (ΔM·l <= 2ε; Δθ sweeps the tip by ~ε).
  step_segments: null
  step_rotation_deg: null
  actuated_tools: [radifocus_glidewire_035, vertebral_catheter_5f]
statics:
  solver: fast  # the SQP path (drake_cath.fast_statics); snopt and ipopt are the references
