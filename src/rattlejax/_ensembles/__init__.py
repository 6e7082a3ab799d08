"""rattlejax ensembles: grids x realisations, the chunk store, Monte Carlo, estimators (private; the public API is rattlejax)."""
