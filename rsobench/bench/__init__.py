"""Benchmark: metrics, evaluate (per-sample results and records), scoring your own
predictions, paired comparisons and the leaderboard tables.
"""
