"""Executing plans on robots of GRBL 1.1 boards (core.robot): each board's settings file,
plan -> G-code of the statics' quasi-static sub-steps with host-side safety checks, a serial
client, a simulated controller on a pty, the one run log of every board, the session that
opens them, and the StepperDriver LeafSystem."""
