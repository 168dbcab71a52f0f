"""Executing plans on the GRBL 1.1 guidewire robot: the mechanism, plan -> G-code with host-side
safety checks, a serial client, a simulated controller on a pty, the run log, the session that
opens them, and the StepperDriver LeafSystem."""
