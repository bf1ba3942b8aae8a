"""Simulator: scenario → mission → control loop → logs."""
