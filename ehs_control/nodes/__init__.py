"""ROS 2 nodes of the controller side (control law, reference)."""
