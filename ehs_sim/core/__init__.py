"""Pure simulation core: plant integrator, scenario timeline, noise, closed-loop engine, metrics."""
