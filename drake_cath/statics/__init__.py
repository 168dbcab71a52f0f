"""The telescoping statics: the model (telescoping), one configuration's problem and result
(problem), the MathematicalProgram with its SNOPT/IPOPT backends (program), the fast SQP
backend (sqp, with its compiled kernels and QP) and validation against exact elastica."""
