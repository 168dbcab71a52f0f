"""The lowest layer: tool specs, PCC kinematics, the Lumen protocol, the plan file, units and
errors. It imports nothing else of drake_cath."""
