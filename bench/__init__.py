"""Benchmarks: estimator step, tick latency inside the daemon, vehicles per ground-station process."""
