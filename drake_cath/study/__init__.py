"""The robustness study: perturbation grids, open-loop replay, pool/Ray execution, reports and
robust planning."""
