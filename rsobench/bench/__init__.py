"""Benchmark: metrics, evaluate (per-sample results and records), and the leaderboard.
"""
