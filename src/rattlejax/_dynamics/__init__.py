"""rattlejax dynamics: Lyapunov exponents (tangent, time series), periodic orbits, basins (private; the public API is rattlejax)."""
