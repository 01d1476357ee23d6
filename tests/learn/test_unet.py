"""The U-Net and Lookahead: shapes, sizes, and the optimiser against an independent computation."""

from __future__ import annotations

import pytest
import torch

from rsobench.errors import SpecError
from rsobench.learn.lookahead import Lookahead
from rsobench.learn.train import train_settings
from rsobench.learn.unet import UNet, UNetConfig, parameter_count


@pytest.mark.parametrize("shape", [(135, 240), (64, 64), (33, 50), (17, 16)])
def test_output_shape_equals_input_shape(shape):
    model = UNet(UNetConfig(base_filters=4, depth=4)).eval()
    with torch.no_grad():
        assert model(torch.rand(2, 1, *shape)).shape == (2, 1, *shape)


def test_residual_network_starts_as_the_identity():
    model = UNet(UNetConfig(base_filters=4, depth=3, residual=True)).eval()
    x = torch.rand(1, 1, 27, 40)
    with torch.no_grad():
        assert torch.equal(model(x), x)


def test_preset_parameter_counts():
    counts = {preset: parameter_count(UNet(train_settings("unet", {"preset": preset}).model_config()))
              for preset in ("cpu", "paper")}
    assert counts == {"cpu": 1_942_289, "paper": 31_036_481}      # ~1.9M and the paper's ~31M
    with pytest.raises(SpecError, match="preset = 'huge': one of cpu, paper"):
        train_settings("unet", {"preset": "huge"})
    with pytest.raises(SpecError, match="--param dropout = 0.1: one of preset, crop_px, .*base_filters"):
        train_settings("unet", {"dropout": 0.1})
    with pytest.raises(SpecError, match="crop_px = 50: 0 \\(full frames\\) or a multiple of 2\\*\\*depth = 16"):
        train_settings("unet", {"crop_px": 50})


def test_lookahead_against_an_independent_computation():
    torch.manual_seed(0)
    weights = torch.nn.Parameter(torch.randn(5))
    target = torch.randn(5)
    optimizer = Lookahead(torch.optim.SGD([weights], lr=0.1), k=3, alpha=0.5)
    slow, fast = weights.detach().clone(), weights.detach().clone()
    for step in range(1, 8):
        optimizer.zero_grad()
        ((weights - target) ** 2).sum().backward()
        optimizer.step()
        fast = fast - 0.1 * 2 * (fast - target)          # plain SGD on the same loss
        if step % 3 == 0:
            slow = slow + 0.5 * (fast - slow)
            fast = slow.clone()
        torch.testing.assert_close(weights.detach(), fast)
    state = optimizer.state_dict()
    other = Lookahead(torch.optim.SGD([torch.nn.Parameter(torch.zeros(5))], lr=0.1), k=3)
    other.load_state_dict(state)
    assert other.steps == 7 and torch.equal(other.slow[0][0], optimizer.slow[0][0])
    with pytest.raises(SpecError, match="lookahead_k = 0"):
        Lookahead(torch.optim.SGD([weights], lr=0.1), k=0)
