"""The ROS 2 stack run from Python: ament lookup, launch (three processes or one), operator
calls, records collected into metrics, the Foxglove view and the simulated drive server."""
