"""The SOS certificate of a quadratic ``V`` for a polynomial loop: program, solve, float check,
exact check, and the estimator that raises the multiplier degree."""
