"""Plant simulation, the offline closed loop, metrics and report plots (ROS-free cores)."""
