"""rattlejax models: the Eq. 7 / Eq. 6 gear, the Eq. 1 / Eq. 3 drivelines, defaults, reductions, modes (private; the public API is rattlejax)."""
