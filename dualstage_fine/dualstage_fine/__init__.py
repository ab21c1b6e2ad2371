"""Fine-stage control (ROS-free core): PID with model feedforward on eq. 6."""
