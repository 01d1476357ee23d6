"""The findings report's verdicts from a fixed set of records: each follows its figures,
and swapping the figures flips it."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from rsobench.bench.compare import error_matrix, paired_difference
from rsobench.study.findings import (CHANCE_RAD, NO_POWER, RECIPE, ProtocolData, claim_psnr, findings,
                                     model_state, model_state_markdown)

IDS = np.arange(200)


def recovery(mse: np.ndarray):
    samples = pd.DataFrame({"sample_id": IDS, "mse": mse})
    return {"metrics": {"mse": {"mean": float(mse.mean())}}}, samples


def pose(errors: np.ndarray, seed: int = 0):
    samples = pd.DataFrame({"sample_id": IDS, "angular_error": errors})
    metrics = {"angular_error": {"mean": float(errors.mean()), "median": float(np.median(errors)),
                                 "std": float(errors.std())}, "rotation_mse": {"mean": 0.1, "std": 0.1}}
    return {"metrics": metrics, "checkpoint": {"settings": {"seed": seed}}}, samples


def protocol(name: str, rng, good: str = "unet", recovery_helps: bool = True, nearest: float = 0.6,
             clean: float | None = -0.4) -> ProtocolData:
    """Records where ``good`` is the better U-Net and (``recovery_helps``) every recovery
    lowers the pose error, by clear margins on 200 images; the clean renders change the
    pose error by ``clean`` (None: no clean row)."""
    data = ProtocolData(name, f"iss-{name}", None)
    base = rng.uniform(1e-5, 2e-5, IDS.size)
    other = "gk-unet" if good == "unet" else "unet"
    data.recovery = {"none": recovery(4 * base), good: recovery(base), other: recovery(1.5 * base),
                     "gk-tikhonov": recovery(2 * base)}
    none = rng.uniform(0.8, 1.2, IDS.size)
    step = -0.3 if recovery_helps else 0.3
    errors = {"none": none, "gk-tikhonov": none + step, "gk-unet": none + 1.5 * step, "unet": none + 2 * step}
    if clean is not None:
        errors["clean"] = none + clean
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


def clean_minus_none(data: ProtocolData) -> str:
    """clean - none of the recipe, computed here from the per-image tables, as the report prints it."""
    clean, none = ([s for _, s in data.pose[(RECIPE, v)]] for v in ("clean", "none"))
    d = paired_difference(error_matrix(clean, IDS), error_matrix(none, IDS))
    return f"clean - none {d.mean:+.3f} [{d.low:+.3f}, {d.high:+.3f}] rad"


def test_a_recovery_helps_pose_claim_is_not_testable_where_the_clean_renders_do_not_help():
    rng = np.random.default_rng(1)
    # every recovery helps, but so little do the clean renders that no gain can be shown
    flat = {"paper": protocol("paper", rng, clean=0.0), "rsobench": protocol("rsobench", rng, clean=0.05)}
    claims = {c.number: c for c in findings(flat)}
    paper_gain, our_gain = clean_minus_none(flat["paper"]), clean_minus_none(flat["rsobench"])
    for number in (3, 4, 5):
        assert claims[number].verdict() == (f"not testable here: {NO_POWER} ({our_gain} under rsobench's protocol, "
                                            f"{paper_gain} under the paper's protocol)")
        assert not claims[number].holds
        for p, gain in (("paper", paper_gain), ("rsobench", our_gain)):
            assert f"; {gain} (" in claims[number].figures[p]          # beside the claim's own figures
        assert "(hurts)" in claims[number].figures["rsobench"]
        assert "(no measurable difference)" in claims[number].figures["paper"]
    assert claims[1].verdict() == claims[2].verdict() == claims[6].verdict() == "survives"   # not gated

    # not testable under rsobench's protocol: the verdict adds what the paper's shows
    mixed = {"paper": protocol("paper", rng), "rsobench": protocol("rsobench", rng, clean=0.05)}
    our_gain = clean_minus_none(mixed["rsobench"])
    assert verdicts(mixed)[3] == (f"not testable here: {NO_POWER} ({our_gain} under rsobench's protocol); under "
                                  "the paper's protocol it holds")
    mixed = {"paper": protocol("paper", rng, recovery_helps=False), "rsobench": protocol("rsobench", rng, clean=0.05)}
    assert verdicts(mixed)[5].endswith("; under the paper's protocol it does not hold")

    # testable under rsobench's protocol: judged as before, either way, saying what the paper's could not test
    gated = {"paper": protocol("paper", rng, clean=0.05), "rsobench": protocol("rsobench", rng)}
    paper_gain = clean_minus_none(gated["paper"])
    assert verdicts(gated)[3] == (f"survives; not testable under the paper's protocol: {NO_POWER} "
                                  f"({paper_gain})")
    gated = {"paper": protocol("paper", rng, clean=0.05), "rsobench": protocol("rsobench", rng, recovery_helps=False)}
    assert verdicts(gated)[4].startswith(f"does not survive; not testable under the paper's protocol: {NO_POWER}")
    judged = verdicts({"paper": protocol("paper", rng), "rsobench": protocol("rsobench", rng, recovery_helps=False)})
    assert judged[3] == judged[4] == judged[5] == "does not survive (holds under the paper's protocol only)"

    # no clean row: nothing shows that the model can use a better image
    bare = verdicts({"rsobench": protocol("rsobench", rng, clean=None)})
    assert bare[3] == f"not testable here: no {RECIPE} row on the clean renders to show that they help this model " \
                      "under rsobench's protocol"


def test_the_pose_models_state_equals_a_direct_computation():
    rng = np.random.default_rng(2)
    protocols = {"paper": protocol("paper", rng, nearest=0.2), "rsobench": protocol("rsobench", rng, clean=0.05)}
    lines = "\n".join(model_state_markdown(protocols))
    for name, data in protocols.items():
        state = model_state(data)
        assert list(state) == ["none", "clean"]
        for variant, figures in state.items():
            seeds = [s for _, s in data.pose[(RECIPE, variant)]]
            [nearest] = [s for _, s in data.pose[("nearest-train", variant)]] if variant == "none" else [None]
            means = np.array([s.angular_error.mean() for s in seeds])
            mean, std, n = figures["learned"]
            assert mean == pytest.approx(means.mean()) and std == pytest.approx(means.std(ddof=1)) and n == 3
            assert f"| {name} | {'no recovery' if variant == 'none' else 'clean (oracle)'} | {mean:.3f} ± {std:.3f} " \
                   "rad (3 seeds) |" in lines
            if nearest is None:                     # the fixture's nearest-train ran on none only
                assert figures["nearest"] is None and figures["versus"] is None
                continue
            assert figures["nearest"] == pytest.approx(nearest.angular_error.mean())
            learned = np.stack([s.angular_error.to_numpy() for s in seeds])
            versus = figures["versus"]
            assert versus.mean == pytest.approx((learned - nearest.angular_error.to_numpy()).mean())
            direct = paired_difference(learned, nearest.angular_error.to_numpy()[None])
            assert (versus.low, versus.high) == pytest.approx((direct.low, direct.high))
            word = "learned worse" if direct.low > 0 else "learned better" if direct.high < 0 else \
                "no measurable difference"
            assert f"| {figures['nearest']:.3f} rad | {versus.mean:+.3f} [{versus.low:+.3f}, {versus.high:+.3f}] " \
                   f"rad ({word}) |" in lines
    assert f"pi/2 + 2/pi = {CHANCE_RAD:.2f} rad" in lines and f"{CHANCE_RAD:.2f}" == "2.21"
    assert f"- **paper**: {clean_minus_none(protocols['paper'])} (helps): the clean renders help this model, " \
           "so claims 3, 4 and 5 are judged under this protocol." in lines
    assert f"- **rsobench**: {clean_minus_none(protocols['rsobench'])} (hurts): {NO_POWER}, so claims 3, 4 and 5 " \
           "are not testable under this protocol." in lines


def test_the_lookup_sentence_gives_each_size_its_own_verdict_on_a_curve_that_is_not_monotone():
    """Learning ahead at the smallest size only, behind at the largest, tied between: the
    sentence must not read "passes from 800" (the old wording implied every larger size)."""
    from rsobench.study.curve import lookup_comparison

    rows = [(800, -0.2, -0.25, -0.15, "helps"), (2000, 0.01, -0.03, 0.05, "no measurable difference"),
            (5000, 0.4, 0.3, 0.5, "hurts")]
    frame = pd.DataFrame([{"method": "resnet18-svd", "recovery": "unet", "train_images": n,
                           "vs_nearest_difference": d, "vs_nearest_low": lo, "vs_nearest_high": hi,
                           "vs_nearest_verdict": v} for n, d, lo, hi, v in rows]
                         + [{"method": "nearest-train", "recovery": "unet", "train_images": 800}])
    sentence = lookup_comparison(frame, recovery="unet")
    assert "below nearest-train (learning passes the lookup) at 800 training images" in sentence
    assert "above nearest-train (the lookup is better) at 5,000 training images" in sentence
    assert "not measurably different from nearest-train at 2,000 training images" in sentence
    assert "5,000: +0.400 [+0.300, +0.500]" in sentence and "from 800" not in sentence
    assert sentence.index("at 800") < sentence.index("at 2,000") < sentence.index("at 5,000")   # told by size
    everywhere = lookup_comparison(frame.assign(vs_nearest_verdict="helps"), recovery="unet")
    assert "learning passes the lookup) at every size (" in everywhere
    assert "no nearest-train point" in lookup_comparison(frame, recovery="none")
