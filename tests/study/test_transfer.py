"""The transfer table from records: rows by training domain, seeds pooled, ratios, ranks."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from rsobench.study.transfer import reference_domain, transfer_frame, transfer_markdown


def _recovery(method, dataset, condition, mse, seed=None, trained_in=None, trained=False):
    record = {"task": "recovery", "dataset": {"dataset_id": dataset}, "condition": condition,
              "method": {"name": method, "label": method if not trained else f"{method}-cpu",
                         "params": {"preset": "cpu", "seed": seed} if trained else {}},
              "metrics": {"mse_footprint": {"mean": mse}, "ssim_footprint": {"mean": 1 - mse}},
              "checkpoint": {"settings": {"seed": seed}} if trained else None}
    if trained_in:
        record["trained_in"] = {"dataset_id": trained_in[0], "condition": trained_in[1]}
    return record


def _pose(dataset, condition, error, seed, trained_in=None):
    record = {"task": "pose", "dataset": {"dataset_id": dataset}, "condition": condition, "oracle": False,
              "recovery": {"label": "none"},
              "method": {"name": "resnet18-svd", "label": "resnet18-svd-cpu", "params": {"preset": "cpu", "seed": seed}},
              "metrics": {"angular_error": {"mean": error}}, "checkpoint": {"settings": {"seed": seed}}}
    if trained_in:
        record["trained_in"] = {"dataset_id": trained_in[0], "condition": trained_in[1]}
    return record


def test_transfer_rows_cells_ratios_and_ranks():
    home = ("set-1.0.0", "nominal")
    records = [_recovery("none", "set-1.0.0", "nominal", 2e-3), _recovery("none", "set-1.0.0", "poor", 4e-3),
               _recovery("gk", "set-1.0.0", "nominal", 1e-3), _recovery("gk", "set-1.0.0", "poor", 3e-3)]
    for seed, (home_mse, away_mse, own_mse) in enumerate([(5e-4, 5e-3, 1e-3), (7e-4, 6e-3, 2e-3)]):
        records += [_recovery("unet", "set-1.0.0", "nominal", home_mse, seed, trained=True),
                    _recovery("unet", "set-1.0.0", "poor", away_mse, seed, trained_in=home, trained=True),
                    _recovery("unet", "set-1.0.0", "poor", own_mse, seed, trained=True)]
    records += [_pose("set-1.0.0", "nominal", 0.5, s) for s in range(3)]
    records += [_pose("set-1.0.0", "poor", e, s, trained_in=home) for s, e in enumerate((1.0, 1.2, 1.1))]
    records.append(_recovery("unet", "set-1.0.0", "poor", 9.0, 5, trained_in=("other-1.0.0", "x"), trained=True))
    # a second object's pose model, learnt on its own nominal and scored on its poor condition
    records += [_pose("body-1.0.0", "nominal", 0.8, 0), _pose("body-1.0.0", "poor", 1.6, 0, trained_in=("body-1.0.0", "nominal"))]
    assert reference_domain(records) == "set-1.0.0/nominal"
    frame = transfer_frame(records, "set-1.0.0/nominal")
    cells = frame[frame.metric == "mse_footprint"].set_index(["row", "column"])
    transfer_row, own_row = "unet-cpu (trained in set-1.0.0/nominal)", "unet-cpu (in domain)"
    away = cells.loc[(transfer_row, "set-1.0.0/poor")]
    assert away.value == pytest.approx(5.5e-3) and away.seeds == 2 and away.seed_std == pytest.approx(np.std([5e-3, 6e-3], ddof=1))
    assert away.ratio == pytest.approx(5.5e-3 / 4e-3)
    assert cells.loc[(transfer_row, "set-1.0.0/nominal")].value == pytest.approx(6e-4)
    assert cells.loc[(own_row, "set-1.0.0/poor")].value == pytest.approx(1.5e-3)
    assert cells.loc[("unet-cpu (trained in other-1.0.0/x)", "set-1.0.0/poor")].value == 9.0   # a row of its own
    # ranks by footprint MSE per column, in-domain rows left out
    assert cells.loc[(transfer_row, "set-1.0.0/nominal")]["rank"] == 1
    assert cells.loc[(transfer_row, "set-1.0.0/poor")]["rank"] == 3 and np.isnan(cells.loc[(own_row, "set-1.0.0/poor")]["rank"])
    pose = frame[frame.task == "pose"].set_index(["row", "column"])
    row = "resnet18-svd-cpu after none (trained in set-1.0.0/nominal)"
    assert pose.loc[(row, "set-1.0.0/poor")].value == pytest.approx(1.1)
    assert pose.loc[(row, "set-1.0.0/poor")].ratio == pytest.approx(1.1 / 0.5)
    body = pose.loc[("resnet18-svd-cpu after none (trained in body-1.0.0/nominal)", "body-1.0.0/poor")]
    assert body.value == 1.6 and body.ratio == pytest.approx(2.0)          # over its own training domain
    text = transfer_markdown(frame, "t", "set-1.0.0/nominal")
    assert "5.500e-03 (7.071e-04, 2) [1.38]" in text and "1.100 (0.100, 3) [2.20]" in text


def test_paired_table_compares_the_same_images_with_seeds_pooled(tmp_path):
    """Each learned recovery row against its column's best classical row and its in-domain
    row, and a transfer pose row against its home column: the mean of per-image differences."""
    from rsobench.study.transfer import transfer_paired_frame, transfer_paired_markdown

    rng = np.random.default_rng(0)
    ids = np.arange(40)
    items = []

    def add(record, column, values):
        name = f"r{len(items)}.parquet"
        pd.DataFrame({"sample_id": ids, column: values}).to_parquet(tmp_path / name)
        record["results_file"] = name
        items.append((tmp_path / f"r{len(items)}.json", record))

    home = ("set-1.0.0", "nominal")
    base = rng.uniform(1e-3, 2e-3, ids.size)
    add(_recovery("none", "set-1.0.0", "poor", 4e-3), "mse_footprint", base + 2e-3)
    add(_recovery("gk", "set-1.0.0", "poor", 3e-3), "mse_footprint", base + 1e-3)        # the best classical row
    add(_recovery("gk", "set-1.0.0", "nominal", 1e-3), "mse_footprint", base)
    transferred, own = [], []
    for seed in range(3):
        transferred.append(base + 1.5e-3 + 1e-4 * seed)
        own.append(base + 0.5e-3)
        add(_recovery("unet", "set-1.0.0", "poor", transferred[-1].mean(), seed, trained_in=home, trained=True),
            "mse_footprint", transferred[-1])
        add(_recovery("unet", "set-1.0.0", "poor", own[-1].mean(), seed, trained=True), "mse_footprint", own[-1])
        add(_recovery("unet", "set-1.0.0", "nominal", base.mean(), seed, trained=True), "mse_footprint", base)
        add(_pose("set-1.0.0", "nominal", 0.5, seed), "angular_error", np.full(ids.size, 0.5))
        add(_pose("set-1.0.0", "poor", 0.9, seed, trained_in=home), "angular_error", np.full(ids.size, 0.9))
    template = _pose("set-1.0.0", "poor", 0.6, None)
    template.update(method={"name": "nearest-train", "label": "nearest-train", "params": {}}, checkpoint=None)
    add(template, "angular_error", np.full(ids.size, 0.6))
    frame = transfer_paired_frame(items, transfer_frame([r for _, r in items], "set-1.0.0/nominal"))
    cells = frame.set_index(["row", "column", "against"]).sort_index()
    transfer_row, own_row = "unet-cpu (trained in set-1.0.0/nominal)", "unet-cpu (in domain)"
    vs_gk = cells.loc[(transfer_row, "set-1.0.0/poor", "gk")]
    assert vs_gk.difference == pytest.approx(np.mean(transferred) - (base + 1e-3).mean())
    assert vs_gk.images == 40 and vs_gk.seeds == 3 and vs_gk.against_seeds == 1 and vs_gk.verdict == "higher"
    vs_own = cells.loc[(transfer_row, "set-1.0.0/poor", own_row)]
    assert vs_own.difference == pytest.approx(np.mean(transferred) - np.mean(own)) and vs_own.verdict == "higher"
    assert cells.loc[(own_row, "set-1.0.0/poor", "gk")].verdict == "lower"
    pose_row = "resnet18-svd-cpu after none (trained in set-1.0.0/nominal)"
    fall = cells.loc[(pose_row, "set-1.0.0/poor", pose_row)]
    assert fall.difference == pytest.approx(0.4) and fall.against_column == "set-1.0.0/nominal"
    vs_template = cells.loc[(pose_row, "set-1.0.0/poor", "nearest-train after none")]
    assert vs_template.difference == pytest.approx(0.3) and vs_template.against_seeds == 1
    text = transfer_paired_markdown(frame, "t")
    assert "itself in `set-1.0.0/nominal`" in text and "| higher |" in text
