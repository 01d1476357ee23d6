"""The rows every study runs, and the paper's two protocols.

The rows: the classical recovery baselines, the two U-Nets, the pose inputs (the recovery
variants and the clean-image oracle) and the CPU pose recipe. A protocol (the paper's,
rsobench's) says how ``rsobench reproduce`` makes and scores those rows on one dataset.
"""

from __future__ import annotations

from dataclasses import dataclass

CLASSICAL = ("none", "arnoldi-tikhonov", "hgmres", "gk-tikhonov")
UNETS = ("unet", "gk-unet")
POSE_INPUTS = ("none", "gk-tikhonov", "gk-unet", "unet", "clean")
POSE_METHOD = "resnet18-svd"
PAPER_POSE_METHOD = "resnet50-svd"


@dataclass(frozen=True)
class Protocol:
    """How one protocol makes and scores its rows."""

    name: str
    spec: str                  # the shipped spec of its dataset
    noise: str                 # the noise figure every recovery gets
    gk_params: dict            # Golub-Kahan-Tikhonov's parameters (its row, gk-unet's input, the pose variant)
    description: str


PROTOCOLS = {
    "paper": Protocol("paper", "iss-paper-random", "oracle", {"iterations": 3},
                      "the paper's: random split (most test rotations are in train), GK-Tikhonov at 3 iterations, "
                      "the true noise figure"),
    "rsobench": Protocol("rsobench", "iss-paper", "estimated", {},
                         "grouped split (no rotation in two splits), the paper's iteration counts, the observer's "
                         "noise estimate"),
}
PROTOCOL_NAMES = tuple(PROTOCOLS)
