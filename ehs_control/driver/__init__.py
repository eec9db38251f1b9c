"""The actuator side: the base every pump driver (simulated or real) builds on, and the
conformance suite a driver runs against itself."""
