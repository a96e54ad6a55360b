"""Measurement: MACs (fvcore convention, cross-checked by torch's counter), parameters, latency."""
