"""rattlejax design: the rattle objective, sensitivities, optimisation (private; the public API is rattlejax)."""
