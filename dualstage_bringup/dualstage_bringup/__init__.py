"""Bringup of the dualstage graph: the nodes as processes (judged) or composed."""
