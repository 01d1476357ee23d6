"""Lookahead (Zhang, Lucas, Hinton & Ba 2019) around any torch optimiser.

The inner ("fast") optimiser takes ``k`` steps; then the slow weights move a fraction
``alpha`` towards the fast ones, and the fast weights are reset to the slow weights:
``slow += alpha * (fast - slow); fast = slow``. The slow weights and the step count are
part of :meth:`state_dict`, so a checkpoint resumes exactly. torch has none built in;
this follows timm's ``Lookahead(optimizer, alpha=0.5, k=6)`` (the paper's setting).

References
----------
Zhang, M. R., Lucas, J., Hinton, G. & Ba, J. (2019), Lookahead optimizer: k steps
forward, 1 step back, NeurIPS.
"""

from __future__ import annotations

import torch

from ..errors import check_number


class Lookahead:
    """Lookahead over ``optimizer`` (e.g. Adam), with ``k`` fast steps and ``alpha``."""

    def __init__(self, optimizer: torch.optim.Optimizer, k: int = 6, alpha: float = 0.5):
        self.optimizer = optimizer
        self.k = check_number("lookahead_k", k, 1, 1000, integer=True)
        self.alpha = check_number("lookahead_alpha", alpha, 0.0, 1.0)
        self.steps = 0
        self.slow = [[p.detach().clone() for p in group["params"]] for group in optimizer.param_groups]

    def zero_grad(self, set_to_none: bool = True) -> None:
        self.optimizer.zero_grad(set_to_none=set_to_none)

    @torch.no_grad()
    def step(self) -> None:
        """One fast step; every ``k``-th, the slow update and the reset of the fast weights."""
        self.optimizer.step()
        self.steps += 1
        if self.steps % self.k:
            return
        for group, slow_params in zip(self.optimizer.param_groups, self.slow):
            for fast, slow in zip(group["params"], slow_params):
                slow.add_(fast - slow, alpha=self.alpha)
                fast.copy_(slow)

    def state_dict(self) -> dict:
        return {"optimizer": self.optimizer.state_dict(), "k": self.k, "alpha": self.alpha, "steps": self.steps,
                "slow": [[s.clone() for s in group] for group in self.slow]}

    def load_state_dict(self, state: dict) -> None:
        self.optimizer.load_state_dict(state["optimizer"])
        self.k, self.alpha, self.steps = int(state["k"]), float(state["alpha"]), int(state["steps"])
        for group, saved in zip(self.slow, state["slow"]):
            for slow, value in zip(group, saved):
                slow.copy_(value)
