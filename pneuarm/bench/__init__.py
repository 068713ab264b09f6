"""Benchmarks: ``pneuarm bench sim|arm|mpc|sweep`` (sim, arm, mpc, sweep modules)."""
