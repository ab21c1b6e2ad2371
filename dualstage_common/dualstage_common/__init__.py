"""ROS-free parameter schema, pattern files and the governor-to-MPC data contract."""
