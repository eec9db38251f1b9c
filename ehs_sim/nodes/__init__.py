"""ROS 2 nodes of the simulator (the simulated EHPS plant)."""
