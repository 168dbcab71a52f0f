# The guidewire robot of Tamhankar & Pittiglio (section IV, "Actuation System"): one Arduino
# Uno + CNC Shield V3 + A4988 drivers at 1/16 microstepping, running GRBL 1.1h.
#   X: the wire's insertion, a 100 mm linear stage with a T6x1 lead screw and a NEMA 11;
#   Y: the wire's rotation, a NEMA 17 whose 80-tooth gear drives a 12-tooth gear on the wire.
# The catheter is not driven: a plan for this robot keeps it at V(0).
# Lengths in mm, angles in degrees, feeds per minute (G-code units).
name: paper_guidewire_robot
description: "the paper's guidewire actuator: wire insertion (X) and rotation (Y) on one board"
controllers:
  - name: wire
    grbl_settings_file: paper_guidewire_robot.grbl.txt
    max_step_rate_hz: 30000.0
    axes:
      - grbl_axis: X
        tool: radifocus_glidewire_035
        dof: insertion
        # T6x1: 6 mm screw, 1 mm pitch, single start -> 1 mm of carriage travel per turn.
        # 200 full steps/rev x 16 microsteps / 1 mm = 3200 steps/mm ($100), 0.3125 um/step.
        drive: !LeadScrew {lead_mm: 1.0}
        # Thrust limit: F = 2 pi T eta / lead. T = 0.5 x 0.06 N m, the holding torque of a NEMA 11
        # (11HS18-0674S datasheet: 6 N cm) halved for the torque left while stepping; eta = 0.2 for
        # the T6x1 trapezoidal screw (lead angle atan(1 / (pi 5.5 mm)) = 3.3 deg, brass on steel
        # mu = 0.2: tan 3.3 / tan(3.3 + 11.7) = 0.22). F = 2 pi x 0.03 x 0.2 / 0.001 m = 37.7 N.
        limit: {motor: "NEMA 11, 11HS18-0674S (6 N cm holding)", holding_torque_Nm: 0.06,
                drive_efficiency: 0.2, usable_fraction: 0.5,
                source: "motor datasheet; screw efficiency tan(lambda)/tan(lambda + phi)"}
        motor_full_steps_per_rev: 200
        microstepping: 16
        # The operator puts the carriage at its proximal end (0 mm) with the plan's V(0)
        # inserted, then zeroes; every plan step must keep the carriage within 0..100 mm.
        travel: 100.0
        position_at_start: 0.0
        # 1 mm/s advance for execution, 3 mm/s hard limit (9600 step/s, below GRBL's 30 kHz).
        feed_per_min: 60.0
        max_feed_per_min: 180.0
        acceleration_per_s2: 20.0
        # A plan step is a quasi-static increment; a larger jump means the plan's statics do
        # not describe the motion in between.
        max_step: 10.0
        # Re-grip (clutch): a clamp at the introducer holds the tool while the carriage runs back with
        # its gripper open, then the gripper closes and the clamp opens, so the insertion is not
        # bounded by the 100 mm travel. GRBL 1.1h's two accessory outputs drive the solenoids: M8/M9
        # the flood coolant pin (Uno A3, the CNC Shield's CoolEn; coolant_control.c) closes the
        # normally-open clamp; M3 S1000/M5 the spindle PWM (D11 with the stock VARIABLE_SPINDLE;
        # S1000 = $30 gives a steady high, S0 would leave it off) opens the normally-closed gripper.
        # Both lines wait for the planner to empty (protocol_buffer_synchronize); a reset turns both
        # off (mc_reset), so the gripper then holds the tool: fail-safe. M7 needs ENABLE_M7 (off in
        # stock config.h). Small 12 V push-pull solenoids switch in tens of ms: settle_s 0.25 s
        # leaves a margin (measure yours).
        # max_insertion_mm: the tool's length less what stays outside the introducer.
        # wire: 2600 mm (radifocus_glidewire_035) - 150 mm from the introducer clamp to the
        # gripper at the carriage's proximal end (100 mm travel + jaws) = 2450 mm.
        regrip:
          clamp_on: M8
          clamp_off: M9
          gripper_open: "M3 S1000"
          gripper_close: M5
          settle_s: 0.25
          max_insertion_mm: 2450
          source: "GRBL 1.1h gcode.c (M3-M5, M8-M9), coolant_control.c, spindle_control.c, config.h"
      - grbl_axis: Y
        tool: radifocus_glidewire_035
        dof: rotation
        # 80-tooth motor gear -> 12-tooth wire gear: 2400 wire degrees per motor turn;
        # 3200 microsteps / 2400 deg = 1.3333333 steps/deg ($101), 0.75 deg per microstep.
        # (The paper's 41 mm / 7 mm pitch diameters do not fit the tooth counts; the tooth
        # ratio is what counts.)
        drive: !GearPair {motor_gear_teeth: 80, tool_gear_teeth: 12}
        # Torque limit: T_tool = T eta x 12 / 80. T = 0.5 x 0.40 N m, the holding torque of a NEMA 17
        # (17HS4401 datasheet: 40 N cm, 1.7 A) halved for the torque left while stepping; eta = 0.95
        # for the spur gears. T_tool = 0.2 x 0.95 x 12 / 80 = 0.0285 N m.
        limit: {motor: "NEMA 17, 17HS4401 (40 N cm holding)", holding_torque_Nm: 0.40,
                drive_efficiency: 0.95, usable_fraction: 0.5,
                source: "motor datasheet; spur gear efficiency"}
        motor_full_steps_per_rev: 200
        microstepping: 16
        # A wire held at the hub and twisted more than a few turns stores torsion and whips.
        travel: 1080.0
        # 30 deg/s for execution, 90 deg/s hard limit.
        feed_per_min: 1800.0
        max_feed_per_min: 5400.0
        acceleration_per_s2: 360.0
        max_step: 180.0
source: "Tamhankar & Pittiglio, Towards Autonomous Navigation of Neuroendovascular Tools..., sec. IV; feeds and limits chosen here"
