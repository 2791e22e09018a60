"""Experiment sweeps over algorithms × scenarios × seeds."""
