"""The U-Net of Ronneberger, Fischer & Brox (2015), as the paper uses it for image recovery.

Each block is two 3x3 convolutions, each followed by batch normalisation and ReLU. The
contracting path halves the resolution ``depth`` times by 2x2 max pooling and doubles the
filters; the expansive path upsamples by 2x2 transposed convolutions, concatenates the
skip connection of the same level and applies a block; a 1x1 convolution gives the one
output channel. With 64 base filters and depth 4 it has 31.0M parameters (the paper's),
with 16 base filters 1.94M.

Any input size works: the input is padded at the bottom and right, by replicating its
edge rows and columns, to the next multiple of ``2**depth``, and the output is cropped
back. Unlike the paper's wrap-around padding of the upsampled maps, every skip then
aligns exactly at every level, no feature map wraps the top edge of the frame onto the
bottom, and the padding repeats the sky background rather than inventing a black border.

References
----------
Ronneberger, O., Fischer, P. & Brox, T. (2015), U-Net: convolutional networks for
biomedical image segmentation, MICCAI, LNCS 9351, 234-241.
Ioffe, S. & Szegedy, C. (2015), Batch normalization, ICML.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn

from ..errors import check_number


@dataclass(frozen=True)
class UNetConfig:
    """The architecture: what a checkpoint must match.

    Attributes
    ----------
    base_filters : int
        Filters of the first block (doubled at every level).
    depth : int
        Number of 2x2 poolings.
    residual : bool
        Output ``input + network(input)`` instead of ``network(input)``; the last 1x1
        convolution then starts at zero, so the untrained network is the identity.
    """

    base_filters: int = 16
    depth: int = 4
    residual: bool = False

    def __post_init__(self):
        check_number("base_filters", self.base_filters, 1, 512, integer=True)
        check_number("depth", self.depth, 1, 6, integer=True)
        if not isinstance(self.residual, bool):
            from ..errors import SpecError

            raise SpecError("residual", self.residual, "true or false")

    def to_dict(self) -> dict:
        return asdict(self)


def _block(inputs: int, outputs: int) -> nn.Sequential:
    """Two 3x3 convolutions, each with batch normalisation and ReLU (the paper's block)."""
    return nn.Sequential(
        nn.Conv2d(inputs, outputs, 3, padding=1, bias=False), nn.BatchNorm2d(outputs), nn.ReLU(inplace=True),
        nn.Conv2d(outputs, outputs, 3, padding=1, bias=False), nn.BatchNorm2d(outputs), nn.ReLU(inplace=True),
    )


class UNet(nn.Module):
    """A U-Net with one input and one output channel (see the module docstring)."""

    def __init__(self, config: UNetConfig):
        super().__init__()
        self.config = config
        f = config.base_filters
        widths = [f * 2**level for level in range(config.depth + 1)]
        self.down = nn.ModuleList([_block(1, widths[0])] + [_block(widths[i - 1], widths[i])
                                                             for i in range(1, config.depth + 1)])
        self.up = nn.ModuleList([nn.ConvTranspose2d(widths[i], widths[i - 1], 2, stride=2)
                                 for i in range(config.depth, 0, -1)])
        self.merge = nn.ModuleList([_block(2 * widths[i - 1], widths[i - 1]) for i in range(config.depth, 0, -1)])
        self.head = nn.Conv2d(widths[0], 1, 1)
        if config.residual:     # start as the identity: the correction is learned from zero
            nn.init.zeros_(self.head.weight)
            nn.init.zeros_(self.head.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, 1, H, W) -> (N, 1, H, W), any H and W."""
        h, w = x.shape[-2:]
        multiple = 2 ** self.config.depth
        padded = F.pad(x, (0, -w % multiple, 0, -h % multiple), mode="replicate")
        skips, y = [], padded
        for level, block in enumerate(self.down):
            y = block(y if level == 0 else F.max_pool2d(y, 2))
            skips.append(y)
        for up, merge, skip in zip(self.up, self.merge, reversed(skips[:-1])):
            y = merge(torch.cat([skip, up(y)], dim=1))
        y = self.head(y)[..., :h, :w]
        return x + y if self.config.residual else y


def parameter_count(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
