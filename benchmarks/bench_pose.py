"""Training, inference and feature-extraction speed of the pose networks, in images per second (medians).

Usage: python benchmarks/bench_pose.py [--repeats 5] [--steps 4] [--device auto] [--cases resnet50:0 ...]

For each (backbone, crop) of the presets (resnet18-svd cpu: ResNet18 on a 96 px crop;
resnet50-svd paper: ResNet50 on full 135 x 240 frames) and the other crop for
comparison, times training steps of the whole network (forward, rotation loss through
SVD, backward, Adam inside Lookahead) with oneDNN on and off, inference (network input
preparation included: object centring, crop, stretch) and backbone feature extraction
without gradients (what a frozen backbone computes once per split), on random images
of the dataset's shape. Each figure is the median over ``--repeats`` runs of ``--steps``
steps after one warm-up step. Runs on the GPU when one is there (``--device auto``);
quote ratios measured in the same run.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from rsobench.learn.lookahead import Lookahead
from rsobench.learn.resnet import PoseNet, network_input
from rsobench.learn.rotations import rotation_loss
from rsobench.learn.train import resolve_device, train_settings
from timing import median_rate

FRAME = (135, 240)
CASES = (("resnet18", 96, 16), ("resnet18", 0, 16), ("resnet50", 96, 32), ("resnet50", 0, 32))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--steps", type=int, default=4)
    parser.add_argument("--device", default="auto")
    parser.add_argument("--cases", nargs="*", default=[f"{b}:{c}" for b, c, _ in CASES],
                        help="backbone:crop pairs to time (crop 0 = full frame)")
    args = parser.parse_args()
    device = resolve_device(args.device)
    print(f"device {device}, torch {torch.__version__}, {torch.get_num_threads()} threads")
    defaults = {s.backbone: s for s in (train_settings("resnet18-svd"), train_settings("resnet50-svd"))}
    rng = np.random.default_rng(0)
    for backbone, crop, batch in (case for case in CASES if f"{case[0]}:{case[1]}" in args.cases):
        head = defaults[backbone].head
        model = PoseNet(backbone, "svd", head).to(device)
        optimizer = Lookahead(torch.optim.Adam(model.parameters(), lr=1e-3), k=6)
        frames = (0.003 + 0.3 * rng.random((batch, *FRAME)) ** 8).astype(np.float32)    # dim sky, bright object
        x = network_input(frames, crop).to(device)
        target = torch.linalg.qr(torch.randn(batch, 3, 3))[0].to(device)
        target = target * torch.linalg.det(target)[:, None, None]                          # det +1

        def step():
            loss = rotation_loss(model(x), target, "svd")
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()

        rates = {}
        model.train()
        for onednn in (True, False):
            torch.backends.mkldnn.enabled = onednn
            rates[onednn] = median_rate(step, batch, args.steps, args.repeats, device)
        torch.backends.mkldnn.enabled = True
        model.eval()
        with torch.no_grad():
            infer = median_rate(lambda: model.rotations(model(network_input(frames, crop).to(device))), batch,
                                 args.steps, args.repeats, device)
            features = median_rate(lambda: model.backbone(x), batch, args.steps, args.repeats, device)
        shape = f"{crop} x {crop} crop" if crop else f"{FRAME[0]} x {FRAME[1]} frame"
        print(f"{backbone} on a {shape} (head {head or 'linear'}, batch {batch}): training {rates[True]:.1f} images/s "
              f"with oneDNN, {rates[False]:.1f} without ({rates[True] / rates[False]:.2f}x); inference "
              f"{infer:.1f} images/s; features {features:.1f} images/s")


if __name__ == "__main__":
    main()
