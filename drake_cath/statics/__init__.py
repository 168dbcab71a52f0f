"""The telescoping statics: the model, the MathematicalProgram (SNOPT/IPOPT), the fast SQP
backend (solver, compiled kernels and QP) and validation against exact elastica."""
