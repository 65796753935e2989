"""The roadside planner: diffusion prior, samplers, CBS coordination (pure core) and its node."""
