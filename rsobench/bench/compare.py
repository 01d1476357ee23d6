"""Comparing pose rows: seeds pooled, paired differences on the same test images.

A learned row is several trainings (seeds) of one recipe on one recovery variant; a
control (``nearest-train``) is one. :func:`error_matrix` stacks a row's per-image angular
errors as (seeds, images) over the test images both rows scored. :func:`paired_difference`
is the mean over images and seeds of ``variant - reference`` (negative: the variant's
error is lower) with a two-level bootstrap interval: each replicate draws the images
with replacement (the same draw for both rows: the comparison is paired) and, for each
row, its seeds with replacement, so that both the test sample and the training seed are
sources of uncertainty (Efron & Tibshirani 1993, ch. 8 on nested resampling; Bouthillier
et al. 2021 on the variance of learned benchmarks).

References
----------
Efron, B. & Tibshirani, R. J. (1993), An Introduction to the Bootstrap, Chapman & Hall.
Bouthillier, X. et al. (2021), Accounting for variance in machine learning benchmarks, MLSys.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

REPLICATES = 4000
CONFIDENCE = 0.95
SEED = 20241213


@dataclass(frozen=True)
class PairedDifference:
    """``variant - reference`` in mean angular error (rad) over shared images and seeds."""

    mean: float
    low: float
    high: float
    images: int
    seeds_variant: int
    seeds_reference: int

    @property
    def verdict(self) -> str:
        """``helps`` (the interval lies below 0), ``hurts`` (above) or ``no measurable difference``."""
        if self.high < 0:
            return "helps"
        if self.low > 0:
            return "hurts"
        return "no measurable difference"


def error_matrix(samples: list[pd.DataFrame], sample_ids: np.ndarray, column: str = "angular_error") -> np.ndarray:
    """(seeds, images) errors (``column``) of a row's per-sample tables at ``sample_ids``."""
    return np.stack([frame.set_index("sample_id")[column].reindex(sample_ids).to_numpy(np.float64)
                     for frame in samples])


def shared_images(*rows: list[pd.DataFrame], column: str = "angular_error") -> np.ndarray:
    """Sample ids that every table of every row scored (a finite ``column``)."""
    ids = None
    for frames in rows:
        for frame in frames:
            ok = set(frame.sample_id[np.isfinite(frame[column].to_numpy(np.float64))])
            ids = ok if ids is None else ids & ok
    return np.array(sorted(ids or ()), dtype=np.int64)


def paired_difference(variant: np.ndarray, reference: np.ndarray, replicates: int = REPLICATES,
                      confidence: float = CONFIDENCE, seed: int = SEED) -> PairedDifference:
    """Mean of ``variant - reference`` and its percentile bootstrap interval.

    Parameters
    ----------
    variant, reference : ndarray, shape (seeds, images)
        Per-image errors on the same images (columns), one row per seed (1 for a control).
    replicates : int
        Bootstrap replicates; in each, the images are drawn with replacement (one draw for
        both) and each row's seeds with replacement (independently).
    confidence : float
        Central coverage of the interval.
    seed : int
        Seed of the draws (the interval is reproducible).
    """
    return paired_contrast([variant, reference], (1, -1), replicates, confidence, seed)


def paired_contrast(rows: list[np.ndarray], coefficients: tuple[float, ...], replicates: int = REPLICATES,
                    confidence: float = CONFIDENCE, seed: int = SEED) -> PairedDifference:
    """``sum_k c_k mean(row_k)`` over the same images, with :func:`paired_difference`'s
    two-level bootstrap (one draw of the images for every row, each row's seeds on their
    own): a difference of paired differences, e.g. how a headroom ``clean - none`` changed
    between two datasets of the same test rotations (coefficients ``(1, -1, -1, 1)``).
    ``seeds_variant`` and ``seeds_reference`` count the seeds of the first and last rows."""
    rows = [np.atleast_2d(np.asarray(r, dtype=np.float64)) for r in rows]
    n = rows[0].shape[1]
    if len(rows) != len(coefficients) or any(r.shape[1] != n for r in rows) or not n:
        raise ValueError(f"one coefficient a row and rows of errors on the same images, got "
                         f"{[r.shape for r in rows]} and {coefficients}")
    rng = np.random.default_rng(seed)
    weights = rng.multinomial(n, np.full(n, 1 / n), size=replicates) / n
    stats = np.zeros(replicates)
    for row, c in zip(rows, coefficients, strict=True):
        pick = rng.integers(0, row.shape[0], size=(replicates, row.shape[0]))
        stats += c * np.take_along_axis(weights @ row.T, pick, axis=1).mean(axis=1)
    alpha = (1 - confidence) / 2
    low, high = np.quantile(stats, [alpha, 1 - alpha])
    point = sum(c * r.mean() for r, c in zip(rows, coefficients, strict=True))
    return PairedDifference(float(point), float(low), float(high), n, rows[0].shape[0], rows[-1].shape[0])


def median_difference(variant: np.ndarray, reference: np.ndarray, replicates: int = 2000,
                      confidence: float = CONFIDENCE, seed: int = SEED) -> PairedDifference:
    """``median(variant) - median(reference)`` of the errors pooled over seeds and images,
    with the same two-level bootstrap as :func:`paired_difference` (images drawn once for
    both rows, each row's seeds on their own)."""
    variant, reference = np.atleast_2d(variant), np.atleast_2d(reference)
    if variant.shape[1] != reference.shape[1] or not variant.shape[1]:
        raise ValueError(f"rows of errors on the same images, got {variant.shape} and {reference.shape}")
    n = variant.shape[1]
    rng = np.random.default_rng(seed)
    stats = np.empty(replicates)
    for b in range(replicates):
        images = rng.integers(0, n, n)
        medians = [np.median(row[rng.integers(0, len(row), len(row))][:, images]) for row in (variant, reference)]
        stats[b] = medians[0] - medians[1]
    alpha = (1 - confidence) / 2
    low, high = np.quantile(stats, [alpha, 1 - alpha])
    return PairedDifference(float(np.median(variant) - np.median(reference)), float(low), float(high), n,
                            variant.shape[0], reference.shape[0])


@dataclass(frozen=True)
class GapClosed:
    """The share of the ``none - clean`` gap a recovery variant closes:
    ``(none - variant) / (none - clean)`` in mean angular error, with its interval."""

    share: float
    low: float
    high: float
    images: int


def gap_closed(none: np.ndarray, variant: np.ndarray, clean: np.ndarray, replicates: int = REPLICATES,
               confidence: float = CONFIDENCE, seed: int = SEED) -> GapClosed:
    """``(none - variant) / (none - clean)`` and its percentile bootstrap interval.

    1 closes the whole gap (the variant's error is the clean oracle's), 0 none of it,
    below 0 the variant is worse than no recovery. Each replicate draws the images with
    replacement (one draw for the three rows, which scored the same test images) and each
    row's seeds with replacement, as :func:`paired_difference` does; a replicate whose gap
    ``none - clean`` is not positive gives no finite share, and the interval is then taken
    over the shares as they are (an infinite bound says the gap is not resolved).

    Parameters
    ----------
    none, variant, clean : ndarray, shape (seeds, images)
        Per-image errors of the pose model on no recovery, on the variant and on the clean
        renders, on the same images (columns).
    """
    rows = [np.atleast_2d(np.asarray(r, dtype=np.float64)) for r in (none, variant, clean)]
    n = rows[0].shape[1]
    if any(r.shape[1] != n for r in rows) or not n:
        raise ValueError(f"rows of errors on the same images, got {[r.shape for r in rows]}")
    rng = np.random.default_rng(seed)
    weights = rng.multinomial(n, np.full(n, 1 / n), size=replicates) / n
    means = []
    for row in rows:
        per_seed = weights @ row.T
        pick = rng.integers(0, row.shape[0], size=(replicates, row.shape[0]))
        means.append(np.take_along_axis(per_seed, pick, axis=1).mean(axis=1))
    m_none, m_variant, m_clean = means
    gap = m_none - m_clean
    with np.errstate(divide="ignore", invalid="ignore"):
        shares = np.where(gap > 0, (m_none - m_variant) / gap, np.where(m_none - m_variant >= 0, np.inf, -np.inf))
    alpha = (1 - confidence) / 2
    low, high = np.quantile(shares, [alpha, 1 - alpha], method="inverted_cdf")
    point_gap = rows[0].mean() - rows[2].mean()
    share = (rows[0].mean() - rows[1].mean()) / point_gap if point_gap > 0 else float("nan")
    return GapClosed(float(share), float(low), float(high), n)


def unpaired_difference(variant: np.ndarray, reference: np.ndarray, replicates: int = REPLICATES,
                        confidence: float = CONFIDENCE, seed: int = SEED) -> PairedDifference:
    """``mean(variant) - mean(reference)`` of two independent samples (other test images:
    two protocols' splits) with scipy's percentile bootstrap interval, each sample
    resampled on its own; ``images`` counts the variant's values."""
    from scipy.stats import bootstrap

    variant, reference = (np.asarray(a, dtype=np.float64).ravel() for a in (variant, reference))
    variant, reference = variant[np.isfinite(variant)], reference[np.isfinite(reference)]
    if len(variant) < 2 or len(reference) < 2:
        raise ValueError(f"two samples of at least 2 values, got {len(variant)} and {len(reference)}")
    result = bootstrap((variant, reference), lambda a, b, axis=-1: a.mean(axis=axis) - b.mean(axis=axis),
                       n_resamples=replicates, confidence_level=confidence, method="percentile",
                       random_state=np.random.default_rng(seed), vectorized=True)
    interval = result.confidence_interval
    return PairedDifference(float(variant.mean() - reference.mean()), float(interval.low), float(interval.high),
                            len(variant), 1, 1)
