"""Offline analysis of the flight configuration (paper Section III: near-hover stability)."""
