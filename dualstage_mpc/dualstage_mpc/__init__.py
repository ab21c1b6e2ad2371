"""Coarse-stage constrained MPC (Problem 2): QP (25), OSQP and PQP solvers."""
