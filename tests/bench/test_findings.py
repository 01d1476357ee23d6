"""The findings report's verdicts from a fixed set of records: each follows its figures,
and swapping the figures flips it."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from rsobench.bench.findings import RECIPE, ProtocolData, claim_psnr, findings

IDS = np.arange(200)


def recovery(mse: np.ndarray):
    samples = pd.DataFrame({"sample_id": IDS, "mse": mse})
    return {"metrics": {"mse": {"mean": float(mse.mean())}}}, samples


def pose(errors: np.ndarray, seed: int = 0):
    samples = pd.DataFrame({"sample_id": IDS, "angular_error": errors})
    metrics = {"angular_error": {"mean": float(errors.mean()), "median": float(np.median(errors)),
                                 "std": float(errors.std())}, "rotation_mse": {"mean": 0.1, "std": 0.1}}
    return {"metrics": metrics, "checkpoint": {"settings": {"seed": seed}}}, samples


def protocol(name: str, rng, good: str = "unet", recovery_helps: bool = True, nearest: float = 0.6) -> ProtocolData:
    """Records where ``good`` is the better U-Net and (``recovery_helps``) every recovery
    lowers the pose error, by clear margins on 200 images."""
    data = ProtocolData(name, f"iss-{name}", None)
    base = rng.uniform(1e-5, 2e-5, IDS.size)
    other = "gk-unet" if good == "unet" else "unet"
    data.recovery = {"none": recovery(4 * base), good: recovery(base), other: recovery(1.5 * base),
                     "gk-tikhonov": recovery(2 * base)}
    none = rng.uniform(0.8, 1.2, IDS.size)
    step = -0.3 if recovery_helps else 0.3
    errors = {"none": none, "gk-tikhonov": none + step, "gk-unet": none + 1.5 * step, "unet": none + 2 * step}
    errors["unet"][:3] = 3.1                                   # a few errors near pi after the best recovery
    for variant, e in errors.items():
        data.pose[(RECIPE, variant)] = [pose(np.clip(e + rng.normal(0, 0.01, IDS.size), 0, np.pi), s)
                                        for s in range(3)]
    data.pose[("nearest-train", "none")] = [pose(nearest + rng.uniform(0, 0.1, IDS.size))]
    return data


def verdicts(protocols: dict) -> dict[int, str]:
    return {c.number: c.verdict() for c in findings(protocols)}


def test_verdicts_follow_the_figures_and_flip_when_they_are_swapped():
    rng = np.random.default_rng(0)
    holds = verdicts({"paper": protocol("paper", rng, nearest=0.2), "rsobench": protocol("rsobench", rng)})
    assert holds[1] == "survives"          # the U-Net's MSE is lowest, measurably
    assert holds[2] == "survives"          # gk-unet measurably worse than unet
    assert holds[3] == holds[4] == holds[5] == holds[6] == "survives"
    assert holds[9] == "does not survive"  # the lookup gains 0.4 rad from the random split
    assert holds[7].startswith("not testable here: no representation ablation")

    swapped = verdicts({"paper": protocol("paper", rng, good="gk-unet", recovery_helps=False),
                        "rsobench": protocol("rsobench", rng, good="gk-unet", recovery_helps=False, nearest=0.2)})
    assert swapped[1] == swapped[2] == swapped[3] == swapped[5] == "does not survive"
    assert swapped[9] == "survives"        # the random split's lookup is no better than the grouped one's

    only_paper = verdicts({"paper": protocol("paper", rng), "rsobench": protocol("rsobench", rng,
                                                                                   recovery_helps=False)})
    assert only_paper[3] == "does not survive (holds under the paper's protocol only)"


def test_the_psnr_claim_names_the_convention_that_gives_the_paper_figure():
    at_paper_peak_one = np.full(IDS.size, 10 ** (-79.9 / 10))        # 79.9 dB with peak 1
    data = ProtocolData("rsobench", "iss", None, recovery={"unet": recovery(at_paper_peak_one)})
    claim = claim_psnr({"rsobench": data})
    assert claim.verdict() == "survives" and "79.90 dB (peak 1" in claim.figures["rsobench"]
    realistic = ProtocolData("rsobench", "iss", None, recovery={"unet": recovery(np.full(IDS.size, 1e-3))})
    claim = claim_psnr({"rsobench": realistic})
    assert claim.verdict() == "does not survive"
    assert "30.00 dB (peak 1" in claim.figures["rsobench"] and "78.13 dB (peak 255, per-image mean" in \
        claim.figures["rsobench"]
    assert claim_psnr({}).verdict() == "not testable here: no U-Net recovery record"
    # the paper's own MSE of 8.36e-4 at peak 255: 10 log10(255^2 / 8.36e-4) = 78.91 dB; at peak 1, 30.78
    assert "78.91 and 78.73 dB at peak 255" in claim.paper and "30.78 and 30.59 dB at peak 1" in claim.paper
