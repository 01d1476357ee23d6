"""The learning curve's paired intervals (rsobench.study.curve)."""
from __future__ import annotations

import numpy as np
import pandas as pd

from rsobench.bench.compare import paired_difference
from rsobench.study.curve import curve_frame


def _record(recovery: str, seed: int, mean: float) -> dict:
    """A resnet18-svd record of the whole train split (100 images, 4 epochs) with ``seed``."""
    return {"task": "pose", "method": {"name": "resnet18-svd", "label": "resnet18-svd", "params": {"seed": seed}},
            "recovery": {"name": recovery, "label": recovery},
            "checkpoint": {"settings": {"seed": seed}, "budget": {"samples_seen": 400, "epochs": 4}},
            "metrics": {"angular_error": {"mean": mean, "median": mean, "acc_30deg": 0.5}}}


def test_a_curve_interval_is_the_same_whatever_order_its_records_come_in():
    """The bootstrap draws follow the order of a row's seeds, so the curve sorts each row's
    records by seed, as the leaderboard does (bench.leaderboard.by_seed): one comparison
    gets one interval in every table of a report, however the records were found."""
    rng = np.random.default_rng(3)
    ids = np.arange(60)
    records, samples = [], {}
    for recovery, shift in (("none", 0.0), ("unet", -0.05)):
        for seed in range(3):
            errors = np.abs(rng.normal(0.5 + shift + 0.1 * seed, 0.3, ids.size))
            record = _record(recovery, seed, float(errors.mean()))
            records.append(record)
            samples[id(record)] = pd.DataFrame({"sample_id": ids, "angular_error": errors})
    frames = [curve_frame(order, samples)[0] for order in (records, records[::-1], records[2::-1] + records[:2:-1])]
    cells = [f.loc[f.recovery == "unet", ["vs_none_difference", "vs_none_low", "vs_none_high"]].iloc[0].tolist()
             for f in frames]
    assert cells[0] == cells[1] == cells[2]
    matrix = {r: np.stack([samples[id(x)].angular_error.to_numpy() for x in records if x["recovery"]["name"] == r])
              for r in ("none", "unet")}          # records were built in seed order
    expected = paired_difference(matrix["unet"], matrix["none"])
    assert cells[0] == [expected.mean, expected.low, expected.high]
