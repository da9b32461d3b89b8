"""Polynomial Lyapunov functions: searched with casroa's own simulations, then proven."""
