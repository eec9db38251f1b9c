"""Batches of offline runs: the shared runner with its resume engine, Monte Carlo and sweeps, the
noise/mismatch/rate grids, gain tuning and the paper reproduction."""
