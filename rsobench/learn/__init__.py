"""Learning: torch datasets over generated data (training loops and checkpoints come
with the learned baselines).
"""
