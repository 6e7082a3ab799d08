"""rattlejax kernels: backlash, smoothing, mesh stiffness, forcing, pitch deviations, clutch, gear geometry (private; the public API is rattlejax)."""
