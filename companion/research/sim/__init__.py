"""Simulated worlds for the controller (no rendering): analytic evidence from known geometry."""
