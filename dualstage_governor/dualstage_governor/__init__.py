"""Reference governor (Problem 1): bang-bang profiles, FIR coarse reference, slowdown."""
