"""nes-pipeline: design Nonlinear Energy Sinks for automotive drivetrains."""
