"""Command-line tools, reports and plots (may import matplotlib; no rclpy)."""
