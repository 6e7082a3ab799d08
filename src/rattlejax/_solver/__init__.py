"""rattlejax solving: diffrax solve, solutions, the fused engines (event-located RK, affine) (private; the public API is rattlejax)."""
