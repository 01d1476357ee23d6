"""The findings report of ``rsobench reproduce``: which of the paper's claims hold.

One row per claim of the paper (and two about its protocol), with the paper's figure,
the figure under each protocol (a seed spread or an interval beside it) and a verdict.
Every verdict follows from the figures by a stated rule, mostly a paired comparison on
the same test images (:func:`rsobench.bench.compare.paired_difference`; recovery rows
are one training each, so their intervals cover the test images alone). A claim holds
under a protocol when its rule does; the verdict is ``survives`` when it holds under the
valid protocol (``rsobench``), ``does not survive`` when it does not (saying when it
holds under the paper's own protocol only), and ``not testable here`` (with the reason)
without the records.

A claim that a recovery lowers the pose error (claims 3, 4 and 5:
:data:`RECOVERY_HELPS_POSE`) is testable under a protocol only where the clean renders
help the same pose model: ``clean - none`` of ``resnet18-svd-cpu`` (paired on the same
test images, seeds pooled) measurably below 0. A model that does no better on the clean
renders than on the degraded ones cannot show that a recovery, which at best gives it
the clean renders, helps it: a null difference there says the study has no power, not
that the claim is false. Under such a protocol the claim is not judged: it is ``not
testable`` there, and its figures carry the ``clean - none`` difference beside its own
(a protocol without a clean row is not testable either). The two protocols then combine
as for records that are missing: testable under ``rsobench`` -> judged as above (the
verdict adds that the paper's protocol could not test it, where so); not testable under
``rsobench`` -> ``not testable here: the clean renders do not measurably help this model
(clean - none ... under rsobench's protocol ...)``, adding what the paper's protocol shows
(holds, does not hold, or not testable either, with its figure).

Then the pose models' state (:func:`model_state`: the recipe's mean error on ``none``
and on the clean renders, chance, ``nearest-train`` on the same inputs and the paired
learned - ``nearest-train`` difference, per protocol), Tables 1-3 beside the paper's,
the figures, the stage times and what was not run.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..files import atomic_write
from ..bench.compare import (PairedDifference, error_matrix, paired_difference, shared_images,
                             unpaired_difference)
from ..bench.leaderboard import is_oracle, latest_records, pose_groups
from ..bench.metrics import PAPER_PEAK
from .curve import listed
from .engine import sittings_markdown
from .protocols import PROTOCOLS

RECIPE = "resnet18-svd-cpu"
VARIANTS = ("gk-tikhonov", "gk-unet", "unet")       # the paper's recovery variants of pose
PAPER = {"unet_mse": 8.36e-4, "gk_unet_mse": 8.72e-4, "unet_psnr": 79.90, "gk_unet_psnr": 79.80,
         "unet_ssim": 0.982, "gk_unet_ssim": 0.979,
         "pose": {"none": (1.460, 1.040), "gk-tikhonov": (1.050, 1.010), "gk-unet": (0.447, 0.693),
                  "unet": (0.414, 0.637)},
         "rotation_mse": {"none": (0.4020, 0.352), "gk-tikhonov": (0.2720, 0.337), "gk-unet": (0.0868, 0.217),
                          "unet": (0.0784, 0.202)}}
PI_FRACTION = 0.9            # claim 6: an error within 10% of pi "reaches pi"
LARGE_ERROR_RAD = np.radians(150.0)
PSNR_TOLERANCE_DB = 1.0      # claim 8: a PSNR convention "gives" the paper's figure within this
CHANCE_RAD = np.pi / 2 + 2 / np.pi   # mean geodesic error of a uniformly random rotation (2.21 rad)
RECOVERY_HELPS_POSE = (3, 4, 5)      # claims that a recovery lowers the pose error: they need power
NO_POWER = "the clean renders do not measurably help this model"
UNDER = {"rsobench": "rsobench's protocol", "paper": "the paper's protocol"}
NAMES = {"none": "no recovery", "gk-tikhonov": "Golub-Kahan Tikhonov", "gk-unet": "GK-Tikhonov + U-Net",
         "unet": "U-Net", "clean": "clean (oracle)"}


@dataclass
class ProtocolData:
    """The test-split records of one protocol's dataset and their per-sample tables."""

    protocol: str
    dataset_id: str
    folder: Path | None
    recovery: dict = field(default_factory=dict)      # method name -> (record, samples)
    pose: dict = field(default_factory=dict)          # (row label, recovery name) -> [(record, samples)]

    def pose_row(self, variant: str, row: str = RECIPE) -> list:
        return self.pose.get((row, variant), [])


def load_protocol(results: Path, protocol: str, dataset_id: str, folder: Path | None = None) -> ProtocolData:
    """The latest test records of ``dataset_id`` under ``results``: recovery rows by method
    (the cpu preset of a learned one), pose rows by (row label, recovery method)."""
    data = ProtocolData(protocol, dataset_id, folder)
    items = [(p, r) for p, r in latest_records(results).values()
             if r["dataset"]["dataset_id"] == dataset_id and r["split"] == "test"]
    for path, record in items:
        if record["task"] != "recovery" or record.get("transfer"):
            continue
        name = record["method"].get("name") or record["method"]["label"]
        if record["method"]["params"].get("preset", "cpu") != "cpu":
            continue
        data.recovery[name] = (record, pd.read_parquet(path.parent / record["results_file"]))
    pose = [(p, r) for p, r in items if r["task"] == "pose"]
    by_record = {id(r): (r, pd.read_parquet(p.parent / r["results_file"])) for p, r in pose}
    for (row, _), group in pose_groups([r for _, r in pose]).items():
        if "(trained on" in row:
            continue
        variant = "clean" if is_oracle(group[0]) else group[0]["recovery"].get("name", group[0]["recovery"]["label"])
        data.pose[(row, variant)] = [by_record[id(r)] for r in group]
    return data


@dataclass
class Claim:
    """One row of the findings table."""

    number: int
    claim: str
    paper: str
    figures: dict = field(default_factory=dict)      # protocol -> text
    holds: dict = field(default_factory=dict)        # protocol -> bool (absent: not testable there)
    why_not: str = ""                                # why it is not testable (no records)
    untestable: dict = field(default_factory=dict)   # protocol -> (reason, figure): records there, but no power

    def _blocked(self, protocols: list[str], under: bool = True) -> str:
        """Why the claim is not testable under ``protocols`` (with the figures that say so),
        one reason at a time: ``reason (figure under rsobench's protocol, ...)``."""
        reasons: dict[str, list[str]] = {}
        for p in protocols:
            reasons.setdefault(self.untestable[p][0], []).append(p)
        texts = []
        for reason, where in reasons.items():
            figures = [self.untestable[p][1] for p in where]
            if not any(figures):
                texts.append(reason + (" under " + " and ".join(UNDER.get(p, p) for p in where) if under else ""))
            else:
                parts = [f"{f} under {UNDER.get(p, p)}" if under else f for p, f in zip(where, figures) if f]
                texts.append(f"{reason} ({', '.join(parts)})")
        return "; ".join(texts)

    def verdict(self) -> str:
        blocked = [p for p in ("rsobench", "paper") if p in self.untestable and p not in self.holds]
        if "rsobench" in self.holds:
            if self.holds["rsobench"]:
                text = "survives" if self.holds.get("paper", True) else "survives (not under the paper's protocol)"
            else:
                text = "does not survive" + (" (holds under the paper's protocol only)" if self.holds.get("paper")
                                             else "")
            if "paper" in blocked:
                text += f"; not testable under the paper's protocol: {self._blocked(['paper'], under=False)}"
            return text
        if "rsobench" in blocked:
            text = f"not testable here: {self._blocked(blocked)}"
            if "paper" in self.holds:
                text += "; under the paper's protocol it " + ("holds" if self.holds["paper"] else "does not hold")
            return text
        if "paper" in self.holds:
            return ("holds under the paper's protocol" if self.holds["paper"] else "does not hold even under the "
                    "paper's protocol") + "; not testable under rsobench's here (not run)"
        if blocked:
            return f"not testable here: {self._blocked(blocked)}; not run under rsobench's protocol"
        return f"not testable here: {self.why_not}"


# --- helpers -----------------------------------------------------------------------
def _pose_diff(data: ProtocolData, variant: str, reference: str, row: str = RECIPE, ref_row: str | None = None):
    these, others = data.pose_row(variant, row), data.pose_row(reference, ref_row or row)
    if not these or not others:
        return None
    a, b = [s for _, s in these], [s for _, s in others]
    ids = shared_images(a, b)
    return paired_difference(error_matrix(a, ids), error_matrix(b, ids)) if len(ids) else None


def _recovery_diff(data: ProtocolData, method: str, reference: str, column: str = "mse"):
    if method not in data.recovery or reference not in data.recovery:
        return None
    a, b = [data.recovery[method][1]], [data.recovery[reference][1]]
    ids = shared_images(a, b, column=column)
    return paired_difference(error_matrix(a, ids, column), error_matrix(b, ids, column)) if len(ids) else None


def _interval(diff, fmt: str = "{:+.3f}") -> str:
    return f"{fmt.format(diff.mean)} [{fmt.format(diff.low)}, {fmt.format(diff.high)}]"


def _mean_seeds(rows: list) -> tuple[float, float, int]:
    means = np.array([r["metrics"]["angular_error"]["mean"] for r, _ in rows])
    return float(means.mean()), float(means.std(ddof=1)) if len(means) > 1 else float("nan"), len(means)


def _pose_text(rows: list) -> str:
    mean, std, n = _mean_seeds(rows)
    return f"{mean:.3f}" + (f" ± {std:.3f}" if n > 1 else "") + f" rad ({n} seed{'s' if n > 1 else ''})"


def _pooled_errors(rows: list) -> np.ndarray:
    return np.concatenate([s.angular_error.dropna().to_numpy(np.float64) for _, s in rows])


def clean_gain(data: ProtocolData, row: str = RECIPE) -> PairedDifference | None:
    """``clean - none`` of a pose row (paired, seeds pooled): what the clean renders, the
    best any recovery can give, gain the model; None without both rows."""
    return _pose_diff(data, "clean", "none", row)


def _judge_recovery_helps_pose(c: Claim, name: str, data: ProtocolData, holds: bool) -> None:
    """Judge a claim that a recovery lowers the pose error under protocol ``name`` only
    where the clean renders measurably help the recipe; else mark it not testable there,
    with ``clean - none`` beside the claim's own figures."""
    gain = clean_gain(data)
    if gain is None:
        c.untestable[name] = (f"no {RECIPE} row on the clean renders to show that they help this model", "")
        return
    figure = f"clean - none {_interval(gain)} rad"
    c.figures[name] += f"; {figure} ({gain.verdict})"
    if gain.verdict == "helps":
        c.holds[name] = holds
    else:
        c.untestable[name] = (NO_POWER, figure)


# --- the claims ----------------------------------------------------------------------
def claim_unet_recovers_best(protocols: dict) -> Claim:
    c = Claim(1, "The U-Net recovers images best", "MSE 8.36e-4 (U-Net) against 8.72e-4 (GK-Tikhonov + U-Net)")
    for name, data in protocols.items():
        scored = {m: r["metrics"]["mse"]["mean"] for m, (r, _) in data.recovery.items()}
        if "unet" not in scored or len(scored) < 2:
            continue
        runner_up = min((m for m in scored if m != "unet"), key=scored.get)
        diff = _recovery_diff(data, "unet", runner_up)
        c.figures[name] = (f"U-Net MSE {scored['unet']:.3e}; best other {runner_up} {scored[runner_up]:.3e}; "
                           f"U-Net - {runner_up} {_interval(diff, '{:+.2e}')}")
        c.holds[name] = diff.verdict == "helps"
    c.why_not = "no U-Net recovery record"
    return c


def claim_gk_unet_worse(protocols: dict) -> Claim:
    c = Claim(2, "GK-Tikhonov + U-Net is worse than the U-Net alone", "MSE 8.72e-4 against 8.36e-4; SSIM 0.979 "
                                                                     "against 0.982")
    for name, data in protocols.items():
        diff = _recovery_diff(data, "gk-unet", "unet")
        if diff is None:
            continue
        worse = {"hurts": "worse", "helps": "better"}.get(diff.verdict, diff.verdict)
        c.figures[name] = f"MSE gk-unet - unet {_interval(diff, '{:+.2e}')} ({worse})"
        c.holds[name] = diff.verdict == "hurts"
    c.why_not = "no gk-unet or unet recovery record"
    return c


def claim_gk_lowers_pose_error(protocols: dict) -> Claim:
    c = Claim(3, "GK-Tikhonov deconvolution lowers the pose error by 27.92%", "1.460 -> 1.050 rad (-27.92%)")
    for name, data in protocols.items():
        diff = _pose_diff(data, "gk-tikhonov", "none")
        if diff is None:
            continue
        none = _mean_seeds(data.pose_row("none"))[0]
        c.figures[name] = (f"{_pose_text(data.pose_row('none'))} -> {_pose_text(data.pose_row('gk-tikhonov'))} "
                           f"({100 * diff.mean / none:+.1f}%); paired {_interval(diff)} rad, {diff.verdict}")
        _judge_recovery_helps_pose(c, name, data, diff.verdict == "helps")
    c.why_not = f"no {RECIPE} rows on none and gk-tikhonov"
    return c


def claim_unet_best_pose(protocols: dict) -> Claim:
    c = Claim(4, "U-Net recovery gives the best pose", "0.414 rad (U-Net); 0.447 after GK-Tikhonov + U-Net")
    for name, data in protocols.items():
        scored = {v: _mean_seeds(data.pose_row(v))[0] for v in ("none", *VARIANTS) if data.pose_row(v)}
        if "unet" not in scored or len(scored) < 2:
            continue
        runner_up = min((v for v in scored if v != "unet"), key=scored.get)
        diff = _pose_diff(data, "unet", runner_up)
        c.figures[name] = (f"unet {_pose_text(data.pose_row('unet'))}; best other {runner_up} "
                           f"{scored[runner_up]:.3f}; unet - {runner_up} {_interval(diff)} rad, {diff.verdict}")
        _judge_recovery_helps_pose(c, name, data, diff.verdict == "helps")
    c.why_not = f"no {RECIPE} row on unet and another variant"
    return c


def claim_every_recovery_helps(protocols: dict) -> Claim:
    c = Claim(5, "Every recovery improves pose over none (the ordering of Tables 2 and 3)",
              "none 1.460 > GK 1.050 > GK + U-Net 0.447 > U-Net 0.414 rad")
    for name, data in protocols.items():
        diffs = {v: _pose_diff(data, v, "none") for v in VARIANTS}
        diffs = {v: d for v, d in diffs.items() if d is not None}
        if len(diffs) < len(VARIANTS):
            continue
        c.figures[name] = "; ".join(f"{v} - none {_interval(d)} ({d.verdict})" for v, d in diffs.items())
        _judge_recovery_helps_pose(c, name, data, all(d.verdict == "helps" for d in diffs.values()))
    c.why_not = f"{RECIPE} rows on none and every variant"
    return c


def claim_errors_reach_pi(protocols: dict) -> Claim:
    c = Claim(6, "Errors reach pi even after recovery", "violins up to pi rad after every recovery")
    for name, data in protocols.items():
        rows = {v: data.pose_row(v) for v in VARIANTS if data.pose_row(v)}
        if not rows:
            continue
        best = min(rows, key=lambda v: _mean_seeds(rows[v])[0])
        errors = _pooled_errors(rows[best])
        c.figures[name] = (f"after {best} (the best variant): max {errors.max():.3f} rad, "
                           f"{100 * np.mean(errors > LARGE_ERROR_RAD):.1f}% above 150 deg")
        c.holds[name] = bool(errors.max() >= PI_FRACTION * np.pi)
    c.why_not = f"no {RECIPE} row on a recovery variant"
    return c


def claim_euler_angles(protocols: dict) -> Claim:
    c = Claim(7, "Euler angles are a suspected cause of the largest errors", "a conjecture (discussion of Fig. 7)")
    euler = f"{RECIPE} [rotation=euler]"
    for name, data in protocols.items():
        svd, eul = data.pose_row("none"), data.pose_row("none", euler)
        if not svd or not eul:
            continue
        share_svd = [((s.angular_error > LARGE_ERROR_RAD).astype(float)) for _, s in svd]
        share_eul = [((s.angular_error > LARGE_ERROR_RAD).astype(float)) for _, s in eul]
        a = [s.assign(angular_error=v) for (_, s), v in zip(eul, share_eul)]
        b = [s.assign(angular_error=v) for (_, s), v in zip(svd, share_svd)]
        ids = shared_images(a, b)
        diff = paired_difference(error_matrix(a, ids), error_matrix(b, ids))
        c.figures[name] = (f"errors above 150 deg on none: SVD head {100 * np.mean(share_svd):.1f}%, Euler-angle "
                           f"head {100 * np.mean(share_eul):.1f}% (difference {_interval(diff, '{:+.3f}')}); mean "
                           f"{_pose_text(svd)} (SVD), {_pose_text(eul)} (Euler)")
        # the claim holds when the Euler head makes measurably more gross errors and the SVD
        # head, which has no Euler angle anywhere, is nearly free of them
        c.holds[name] = diff.verdict == "hurts" and np.mean(share_svd) < 0.01
    c.why_not = f"no representation ablation ({euler} on none)"
    return c


def claim_psnr(protocols: dict) -> Claim:
    # the paper's own MSE gives its PSNR's convention: a per-image mean of PSNRs is at least
    # the PSNR of the mean MSE (Jensen), so the peak is the one that brings the latter just below
    of_mean = {peak: [10 * np.log10(peak ** 2 / PAPER[f"{k}_mse"]) for k in ("unet", "gk_unet")]
               for peak in (1.0, PAPER_PEAK)}
    c = Claim(8, "PSNR 79.90 dB (U-Net) and 79.80 dB (GK-Tikhonov + U-Net)",
              f"79.90 and 79.80 dB; the paper's MSEs give {of_mean[PAPER_PEAK][0]:.2f} and "
              f"{of_mean[PAPER_PEAK][1]:.2f} dB at peak 255 of the mean MSE (a per-image mean is higher), "
              f"{of_mean[1.0][0]:.2f} and {of_mean[1.0][1]:.2f} dB at peak 1: the paper's figures are peak 255 on "
              "[0, 1] images, averaged per image")
    for name, data in protocols.items():
        if "unet" not in data.recovery:
            continue
        samples = data.recovery["unet"][1]
        mse = samples.mse.to_numpy(np.float64)
        mse = mse[np.isfinite(mse) & (mse > 0)]
        per_image_1 = float(np.mean(10 * np.log10(1 / mse)))
        of_mean_255 = float(10 * np.log10(PAPER_PEAK ** 2 / mse.mean()))
        per_image_255 = per_image_1 + 20 * np.log10(PAPER_PEAK)
        c.figures[name] = (f"U-Net: {per_image_1:.2f} dB (peak 1, the photometric scale, per-image mean); "
                           f"{of_mean_255:.2f} dB (peak 255, of the mean MSE); {per_image_255:.2f} dB (peak 255, "
                           "per-image mean: the paper's convention)")
        c.holds[name] = abs(per_image_1 - PAPER["unet_psnr"]) <= PSNR_TOLERANCE_DB
    c.why_not = "no U-Net recovery record"
    return c


def leakage(folder: Path) -> float:
    """Share of the test samples whose rotation also occurs in train: the manifest's
    figure, counted on the splits by :func:`rsobench.sim.orientations.split_leakage`
    (``folder``: a dataset, or a study board's card of it, which keeps the manifest's
    ``splits``)."""
    import json

    from ..dataset.layout import load_manifest

    splits = json.loads(folder.read_text())["splits"] if folder.is_file() else load_manifest(folder)["splits"]
    return float(splits["test_samples_with_rotation_in_train"])


def claim_leakage_pose(protocols: dict) -> Claim:
    c = Claim(9, "The random split measures generalisation to unseen rotations (implicit in Tables 2-3)",
              "a random 80/10/10 split of the 13,824 renders")
    paper, ours = protocols.get("paper"), protocols.get("rsobench")
    for name, data in protocols.items():
        parts = []
        if data.folder is not None:
            parts.append(f"{100 * leakage(data.folder):.1f}% of test images have their rotation in train")
        if data.pose_row("none", "nearest-train"):
            parts.append(f"nearest-train on none {_pooled_errors(data.pose_row('none', 'nearest-train')).mean():.3f} "
                         "rad")
        if data.pose_row("none"):
            parts.append(f"{RECIPE} on none {_pose_text(data.pose_row('none'))}")
        if parts:
            c.figures[name] = "; ".join(parts)
    if paper is None or ours is None or not paper.pose_row("none", "nearest-train") \
            or not ours.pose_row("none", "nearest-train"):
        c.why_not = "both protocols' nearest-train rows on none"
        return c
    nearest = unpaired_difference(_pooled_errors(paper.pose_row("none", "nearest-train")),
                                  _pooled_errors(ours.pose_row("none", "nearest-train")))
    text = f"paper - rsobench: nearest-train {_interval(nearest)} rad"
    if paper.pose_row("none") and ours.pose_row("none"):
        learned = unpaired_difference(_pooled_errors(paper.pose_row("none")), _pooled_errors(ours.pose_row("none")))
        text += f", {RECIPE} {_interval(learned)} rad"
    c.figures["paper"] = "; ".join(filter(None, [c.figures.get("paper"), text]))
    # the random split measures generalisation when the lookup gains nothing from it
    c.holds["rsobench"] = nearest.verdict != "helps"
    return c


def claim_leakage_recovery(protocols: dict) -> Claim:
    c = Claim(10, "The recovery scores are not flattered by the leakage (implicit in Table 1)",
              "the U-Nets scored on a test split whose clean targets they saw in train")
    paper, ours = protocols.get("paper"), protocols.get("rsobench")
    ratios = {}
    for name, data in (("paper", paper), ("rsobench", ours)):
        if data is None or "unet" not in data.recovery or "none" not in data.recovery:
            continue
        unet, none = data.recovery["unet"][1], data.recovery["none"][1]
        merged = unet[["sample_id", "mse"]].merge(none[["sample_id", "mse"]], on="sample_id", suffixes=("", "_none"))
        ratios[name] = np.log(merged.mse / merged.mse_none).to_numpy(np.float64)
        c.figures[name] = f"U-Net MSE / none's MSE, geometric mean {np.exp(np.nanmean(ratios[name])):.3f}"
    if len(ratios) < 2:
        c.why_not = "both protocols' unet and none recovery records"
        return c
    diff = unpaired_difference(ratios["paper"], ratios["rsobench"])
    c.figures["paper"] += f"; log ratio, paper - rsobench: {_interval(diff)}"
    c.holds["rsobench"] = diff.verdict != "helps"
    return c


CLAIMS = (claim_unet_recovers_best, claim_gk_unet_worse, claim_gk_lowers_pose_error, claim_unet_best_pose,
          claim_every_recovery_helps, claim_errors_reach_pi, claim_euler_angles, claim_psnr, claim_leakage_pose,
          claim_leakage_recovery)


def findings(protocols: dict) -> list[Claim]:
    """Every claim's row from the protocols' data (:func:`load_protocol`)."""
    return [claim(protocols) for claim in CLAIMS]


def model_state(data: ProtocolData) -> dict[str, dict]:
    """The pose models' state under one protocol, per input (``none``, ``clean``) that the
    recipe ran on: ``learned``, its mean error over seeds (mean, seed std, seeds);
    ``nearest``, ``nearest-train``'s mean error on the same input (None without that row);
    ``versus``, the paired ``recipe - nearest-train`` difference on the same test images,
    seeds pooled (None without it)."""
    state = {}
    for variant in ("none", "clean"):
        rows = data.pose_row(variant)
        if not rows:
            continue
        nearest = data.pose_row(variant, "nearest-train")
        state[variant] = {"learned": _mean_seeds(rows),
                          "nearest": float(_pooled_errors(nearest).mean()) if nearest else None,
                          "versus": _pose_diff(data, variant, variant, ref_row="nearest-train")}
    return state


def model_state_markdown(protocols: dict) -> list[str]:
    """Whether the pose models are trained well enough for the pose claims to mean
    anything: the recipe on ``none`` and clean against ``nearest-train`` and chance, and
    the ``clean - none`` difference that gates claims :data:`RECOVERY_HELPS_POSE`."""
    body = []
    for p, data in protocols.items():
        for variant, state in model_state(data).items():
            versus = state["versus"]
            if versus is not None:
                word = {"helps": "learned better", "hurts": "learned worse"}.get(versus.verdict, versus.verdict)
                versus = f"{_interval(versus)} rad ({word})"
            body.append([p, NAMES[variant], _pose_text(data.pose_row(variant)),
                         "-" if state["nearest"] is None else f"{state['nearest']:.3f} rad", versus or "-"])
    claims = listed(RECOVERY_HELPS_POSE)
    lines = _table(["Protocol", "Input", f"{RECIPE} (mean ± seed std)", "nearest-train",
                    f"{RECIPE} - nearest-train (paired)"], body)
    measured = [f"{p} {_pooled_errors(d.pose_row('none', 'random')).mean():.3f}" for p, d in protocols.items()
                if d.pose_row("none", "random")]
    lines += ["", f"Chance, the mean error of a uniformly random rotation, is pi/2 + 2/pi = {CHANCE_RAD:.2f} rad"
              + (f" (the `random` control on none: {', '.join(measured)} rad)" if measured else "") + ". "
              f"The clean renders, the best any recovery can give the model, gate claims {claims}:", ""]
    for p, data in protocols.items():
        gain = clean_gain(data)
        if gain is None:
            lines.append(f"- **{p}**: no {RECIPE} row on clean and none: claims {claims} are not testable "
                         "under this protocol.")
        elif gain.verdict == "helps":
            lines.append(f"- **{p}**: clean - none {_interval(gain)} rad (helps): the clean renders help this "
                         f"model, so claims {claims} are judged under this protocol.")
        else:
            lines.append(f"- **{p}**: clean - none {_interval(gain)} rad ({gain.verdict}): {NO_POWER}, so claims "
                         f"{claims} are not testable under this protocol.")
    return lines


# --- the report --------------------------------------------------------------------
def _table(head: list[str], body: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(head) + " |", "|" + "---|" * len(head), *("| " + " | ".join(r) + " |" for r in body)]


def findings_markdown(claims: list[Claim], protocols: dict) -> list[str]:
    head = ["#", "Claim", "Paper", *(f"{p} protocol" for p in protocols), "Verdict"]
    body = [[str(c.number), c.claim, c.paper, *(c.figures.get(p, "-") for p in protocols), c.verdict()]
            for c in claims]
    return _table(head, body)


def paper_tables(protocols: dict) -> list[str]:
    """Tables 1-3 of the paper beside each protocol's figures."""
    lines = ["### Table 1: image recovery (U-Net rows)", ""]
    head = ["Method", "Paper MSE", "Paper PSNR", "Paper SSIM"]
    for p in protocols:
        head += [f"{p} MSE", f"{p} PSNR (peak 1)", f"{p} PSNR (paper's convention)", f"{p} SSIM"]
    body = []
    for method, key in (("unet", "unet"), ("gk-unet", "gk_unet")):
        row = [NAMES[method], f"{PAPER[f'{key}_mse']:.2e}", f"{PAPER[f'{key}_psnr']:.2f}", f"{PAPER[f'{key}_ssim']:.3f}"]
        for data in protocols.values():
            if method in data.recovery:
                m = data.recovery[method][0]["metrics"]
                row += [f"{m['mse']['mean']:.2e}", f"{m['psnr']['mean']:.2f}",
                        f"{m['psnr']['mean'] + 20 * np.log10(PAPER_PEAK):.2f}", f"{m['ssim']['mean']:.3f}"]
            else:
                row += ["-"] * 4
        body.append(row)
    lines += _table(head, body)
    for number, metric, paper in ((2, "angular_error", PAPER["pose"]), (3, "rotation_mse", PAPER["rotation_mse"])):
        what = "error (rad)" if metric == "angular_error" else "rotation-matrix MSE"
        lines += ["", f"### Table {number}: pose {what} of {RECIPE} after each recovery, seeds pooled", ""]
        head = ["Recovery", "Paper mean", "Paper std"] + [f"{p} {c}" for p in protocols for c in ("mean", "std",
                                                                                                    "seed std")]
        body = []
        for variant in ("none", *VARIANTS, "clean"):
            row = [NAMES[variant], *(f"{v:.3f}" for v in paper[variant])] if variant in paper else \
                [NAMES[variant], "-", "-"]
            for data in protocols.values():
                rows = data.pose_row(variant)
                if rows:
                    means = np.array([r["metrics"][metric]["mean"] for r, _ in rows])
                    stds = [r["metrics"][metric]["std"] for r, _ in rows]
                    row += [f"{means.mean():.3f}", f"{np.mean(stds):.3f}",
                            f"{means.std(ddof=1):.3f}" if len(means) > 1 else "-"]
                else:
                    row += ["-"] * 3
            body.append(row)
        lines += _table(head, body)
    return lines


def stage_times(ledger: dict) -> list[str]:
    """Measured time per protocol and stage kind, from the reproduce ledger."""
    totals: dict[tuple, list] = {}
    for key, entry in ledger.items():
        totals.setdefault((entry["protocol"], entry["kind"]), []).append(entry["seconds"])
    body = [[protocol, kind, str(len(s)), f"{sum(s) / 60:.1f}"] for (protocol, kind), s in sorted(totals.items())]
    body.append(["all", "", str(sum(len(s) for s in totals.values())),
                 f"{sum(sum(s) for s in totals.values()) / 60:.1f}"])
    return _table(["Protocol", "Stage", "Stages", "Minutes"], body)


def training_budgets(ledger: dict) -> list[str]:
    """The budget of each model the run trained (samples and epochs) and what it ran in
    (precision and device: bfloat16 steps are the faster trainer's), from the ledger."""
    counts: dict[tuple, int] = {}
    for key, entry in ledger.items():
        if entry["kind"] != "train":
            continue
        facts = entry["outputs"]
        ran = f"{facts['precision']} on {facts['device']}" if "precision" in facts else "not recorded"
        row = (entry["protocol"], facts["model"], entry["units"], facts["epochs"], ran)
        counts[row] = counts.get(row, 0) + 1
    body = [[protocol, model, f"{samples:,}", str(epochs), ran, str(n)]
            for (protocol, model, samples, epochs, ran), n in sorted(counts.items())]
    return _table(["Protocol", "Model", "Samples a training", "Epochs", "Ran in", "Trainings"], body)


def learning_curve_section(out: Path, dataset_id: str | None) -> list[str]:
    """REPORT.md's learning curve: where learning passes the lookup on each input with a
    curve (``none`` first), then the curve's tables (:mod:`rsobench.study.curve`, written
    beside the report); empty without one."""
    from .curve import lookup_comparison

    found = sorted(out.glob(f"{dataset_id}-*-test-pose-learning-curve.csv")) if dataset_id else []
    if not found:
        return []
    frame = pd.read_csv(found[0])
    grouped = frame[frame.split_of == dataset_id] if "split_of" in frame else frame
    tables = found[0].with_name(found[0].name[:-len(".csv")] + ".md").read_text()
    sizes = grouped[grouped.method == "resnet18-svd"].groupby("recovery").train_images.nunique()
    curves = sorted((r for r, n in sizes.items() if n > 1), key=lambda r: (r != "none", r))
    sentences = [lookup_comparison(grouped, recovery=r) for r in curves or ["none"]]
    return ["## The learning curve (rsobench protocol)", "", " ".join(sentences), "",
            tables.replace("### ", "#### "), ""]


def write_findings(results: str | Path, out: str | Path, datasets: dict, ledger: dict | None = None,
                   not_run: list[str] | None = None, folders: dict | None = None,
                   sittings: list[dict] | None = None, progress: tuple[int, int] | None = None) -> Path:
    """Write ``<out>/REPORT.md`` from the records of ``datasets`` (protocol -> dataset id),
    with the stage times and budgets of ``ledger`` and the ``sittings`` that ran them;
    ``progress`` (records in the board, records planned) marks a study in progress."""
    results, out = Path(results), Path(out)
    protocols = {p: load_protocol(results, p, d, (folders or {}).get(p)) for p, d in datasets.items()}
    claims = findings(protocols)
    lines = ["# Reproducing the paper: findings", "",
             "Written by `rsobench reproduce` from the records in this folder's `records/`. Protocols:", ""]
    lines += [f"- **{p}** ({datasets[p]}): {PROTOCOLS[p].description}." for p in protocols]
    if progress is not None and progress[0] < progress[1]:
        present, planned = progress
        lines += ["", f"**In progress:** {present:,} of the {planned:,} records planned so far are in the board. "
                  f"The rows of the other {planned - present:,} are left out, so a claim or a cell that needs them "
                  "reads *not run* or - for now; `rsobench reproduce --plan` lists what is left."]
    lines += ["", "## Claims", "", *findings_markdown(claims, protocols), "",
              f"Pose rows are `{RECIPE}` (the CPU recipe), seeds pooled; intervals are 95% bootstrap intervals of "
              "paired differences on the same test images (unpaired between protocols, whose test images differ). "
              "A verdict follows its rule in `rsobench/study/findings.py`.", "",
              f"Claims {listed(RECOVERY_HELPS_POSE)} say that a recovery lowers the pose error. Under a protocol "
              f"where the clean renders do not measurably help the same model (clean - none of `{RECIPE}`, paired, "
              "seeds pooled, not below 0) no recovery can show that it helps, so such a claim is not judged there: "
              "it is *not testable* under that protocol, and its figures give clean - none beside its own. "
              "Testable under rsobench's protocol, it is judged as the others (saying when the paper's protocol "
              "could not test it); not testable there, its verdict says so and adds what the paper's protocol "
              "shows.", "", "## The pose models' state", "", *model_state_markdown(protocols), "",
              "## Tables 1-3 beside the paper's", "", *paper_tables(protocols), ""]
    figures = []
    for p, dataset_id in datasets.items():
        for suffix, what in (("recovery-boxplots", "recovery box plots"), ("pose-violins", "pose violins"),
                             ("pose-learning-curve", "learning curve")):
            name = next(iter(sorted(out.glob(f"{dataset_id}-*-test-{suffix}.png"))), None)
            if name is not None:
                figures.append(f"- {p}, {what}: ![{p} {what}]({name.name})")
    if figures:
        lines += ["## Figures", "", *figures, ""]
    lines += learning_curve_section(out, datasets.get("rsobench"))
    if ledger:
        lines += ["## Stage times (measured)", "", *stage_times(ledger), "", "## Training budgets", "",
                  "Learned pose models train for a budget of samples (the CPU recipe's 40,000 on the paper's grid, "
                  "scaled by the frames on a reduced one), the U-Nets for at least one epoch:", "",
                  *training_budgets(ledger), ""]
    if sittings:
        lines += ["## Sittings", "", *sittings_markdown(sittings), ""]
    if not_run:
        lines += ["## Not run here", "", *(f"- {line}" for line in not_run), ""]
    path = out / "REPORT.md"
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda tmp: tmp.write_text("\n".join(lines)))
    return path
