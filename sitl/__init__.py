"""Simulation: a synthetic aerial world with ground truth and matching telemetry."""
