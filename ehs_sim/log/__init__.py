"""Run logs: MCAP writing (rosbag2 layout), robust reading, runs from logs, replay, rerun."""
