"""rattlejax analysis: impacts, rattle metrics, spectra, bifurcation and regime maps, plots, the paper's figures (private; the public API is rattlejax)."""
