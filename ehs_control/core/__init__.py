"""Pure controller core: model, observers, RBF network, laws, trajectories (no rclpy import)."""
