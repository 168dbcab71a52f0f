# The guidewire actuator of Tamhankar & Pittiglio (section IV, "Actuation System"):
# insertion by a 100 mm linear stage with a T6x1 lead screw and a NEMA 11 stepper,
# rotation by a NEMA 17 whose 80-tooth gear drives a 12-tooth gear on the guidewire;
# Arduino Uno + CNC Shield V3 + A4988 drivers at 1/16 microstepping, running GRBL 1.1h.
# Lengths in mm, angles in degrees, feeds per minute (G-code units).
name: paper_actuator
# The robot drives tool 1 of the plan (innermost: the guidewire). A plan that moves any
# other tool is refused.
actuated_tool_index: 0
insertion:
  grbl_axis: X
  # T6x1: 6 mm screw, 1 mm pitch, single start -> 1 mm of carriage travel per revolution.
  lead_mm: 1.0
  # 200 full steps/rev x 16 microsteps / 1 mm = 3200 steps/mm ($100), 0.3125 um per step.
  motor_full_steps_per_rev: 200
  microstepping: 16
  stage_travel_mm: 100.0
  # The operator puts the carriage at its proximal end (0 mm) with the plan's V(0) inserted,
  # then zeroes; every plan step must keep the carriage within 0..100 mm.
  stage_position_at_start_mm: 0.0
  # 1 mm/s advance for execution, 3 mm/s hard limit (9600 step/s, well below GRBL's 30 kHz).
  feed_mm_min: 60.0
  max_feed_mm_min: 180.0
  acceleration_mm_s2: 20.0
  # A plan step is a quasi-static increment; a larger jump means the plan's statics do not
  # describe the motion in between.
  max_step_mm: 10.0
rotation:
  grbl_axis: Y
  motor_full_steps_per_rev: 200
  microstepping: 16
  # 80-tooth motor gear -> 12-tooth guidewire gear: 80/12 = 6.67 wire turns per motor turn,
  # 2400 wire degrees per motor turn; 3200 microsteps / 2400 deg = 1.3333333 steps/deg ($101),
  # i.e. 0.75 deg per microstep. (The paper's 41 mm / 7 mm pitch diameters are inconsistent
  # with the tooth counts; the tooth ratio is what counts.)
  motor_gear_teeth: 80
  tool_gear_teeth: 12
  # 30 deg/s for execution, 90 deg/s hard limit.
  feed_deg_min: 1800.0
  max_feed_deg_min: 5400.0
  acceleration_deg_s2: 360.0
  max_step_deg: 180.0
  # A guidewire held at the hub and twisted more than a few turns stores torsion and whips.
  rotation_limit_deg: 1080.0
grbl_settings_file: grbl_settings.txt
max_step_rate_hz: 30000.0
source: "Tamhankar & Pittiglio, Towards Autonomous Navigation of Neuroendovascular Tools..., sec. IV; feeds and limits chosen here"
