"""Accuracy and speed benchmarks and the ruler (dataset readers, scoring)."""
