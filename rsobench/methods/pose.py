"""Built-in pose methods that need no training: the chance control.

Learned pose methods (ResNet + SVD) come with :mod:`rsobench.learn`.
"""

from __future__ import annotations

import numpy as np

from ..errors import check_number


class RandomRotation:
    """Control: rotations drawn uniformly on SO(3), whatever the image (seeded).

    Its expected geodesic error against any fixed rotation is ``pi/2 + 2/pi`` = 2.21 rad
    (the angle of a uniform rotation has density ``(1 - cos t) / pi`` on [0, pi]).

    Parameters
    ----------
    seed : int
        Seed of the draws: the same seed and number of images give the same rotations.
    """

    name = "random"
    task = "pose"
    description = "Uniform random rotations (chance)"

    def __init__(self, seed: int = 0):
        self.params = {"seed": check_number("seed", seed, 0, 2**63 - 1, integer=True)}

    def predict(self, images) -> np.ndarray:
        from scipy.spatial.transform import Rotation

        n = len(np.asarray(images))
        rng = np.random.default_rng(self.params["seed"])
        return Rotation.random(n, random_state=rng).as_matrix()
