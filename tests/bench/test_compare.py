"""The paired comparison of pose rows: the bootstrap against a direct computation."""

import numpy as np
import pandas as pd
import pytest

from rsobench.bench.compare import PairedDifference, error_matrix, paired_difference, shared_images


def table(ids, errors):
    return pd.DataFrame({"sample_id": ids, "angular_error": errors})


def direct_interval(variant, reference, replicates, seed, confidence=0.95):
    """The same bootstrap written as loops: per replicate, the images drawn with
    replacement (one draw for both rows), then each row's seeds drawn with replacement."""
    n = variant.shape[1]
    rng = np.random.default_rng(seed)
    weights = rng.multinomial(n, np.full(n, 1 / n), size=replicates)
    pick_v = rng.integers(0, variant.shape[0], size=(replicates, variant.shape[0]))
    pick_r = rng.integers(0, reference.shape[0], size=(replicates, reference.shape[0]))
    stats = []
    for b in range(replicates):
        images = np.repeat(np.arange(n), weights[b])            # the resampled test set
        v = np.mean([variant[s, images].mean() for s in pick_v[b]])
        r = np.mean([reference[s, images].mean() for s in pick_r[b]])
        stats.append(v - r)
    alpha = (1 - confidence) / 2
    return np.quantile(stats, [alpha, 1 - alpha])


def test_the_interval_equals_a_direct_computation_on_a_fixed_table():
    rng = np.random.default_rng(3)
    variant = rng.uniform(0, 1, size=(3, 25))
    reference = variant[:2] + rng.normal(0.1, 0.05, size=(2, 25))      # 2 seeds, correlated images
    diff = paired_difference(variant, reference, replicates=300, seed=11)
    low, high = direct_interval(variant, reference, 300, 11)
    assert (diff.low, diff.high) == pytest.approx((low, high), abs=1e-12)
    assert diff.mean == pytest.approx(variant.mean() - reference.mean())
    assert (diff.images, diff.seeds_variant, diff.seeds_reference) == (25, 3, 2)


def test_a_constant_shift_is_its_own_interval_and_verdict():
    base = np.random.default_rng(1).uniform(0, 2, size=(1, 40))      # one seed: only the images vary
    lower = paired_difference(base - 0.2, base)
    assert (lower.mean, lower.low, lower.high) == pytest.approx((-0.2, -0.2, -0.2))
    assert lower.verdict == "helps"
    assert paired_difference(base + 0.2, base).verdict == "hurts"
    same = paired_difference(base[:1], base[:1])
    assert (same.low, same.high, same.verdict) == (0.0, 0.0, "no measurable difference")


def test_pure_noise_is_no_measurable_difference_and_the_width_follows_the_standard_error():
    rng = np.random.default_rng(7)
    a, b = rng.normal(1, 0.5, size=(1, 2000)), rng.normal(1, 0.5, size=(1, 2000))
    diff = paired_difference(a, b)
    se = np.std(a - b) / np.sqrt(2000)
    assert diff.verdict == "no measurable difference"
    assert diff.high - diff.low == pytest.approx(2 * 1.96 * se, rel=0.1)


def test_seed_spread_widens_the_interval():
    rng = np.random.default_rng(5)
    images = rng.uniform(0, 1, size=200)
    tight = np.stack([images - 0.05] * 3)
    spread = np.stack([images - 0.05 + s for s in (-0.1, 0.0, 0.1)])
    narrow, wide = paired_difference(tight, images[None]), paired_difference(spread, images[None])
    assert (wide.high - wide.low) > 3 * (narrow.high - narrow.low)


def test_rows_of_other_images_are_refused():
    with pytest.raises(ValueError, match="same images"):
        paired_difference(np.zeros((1, 3)), np.zeros((1, 4)))


def test_shared_images_skip_failures_and_matrices_follow_the_ids():
    a = table([3, 1, 2], [0.3, 0.1, np.nan])
    b = table([1, 2, 3, 4], [1.0, 2.0, 3.0, 4.0])
    ids = shared_images([a], [b])
    assert list(ids) == [1, 3]
    np.testing.assert_array_equal(error_matrix([a, b], ids), [[0.1, 0.3], [1.0, 3.0]])
    assert PairedDifference(0.0, -1.0, 1.0, 2, 1, 1).verdict == "no measurable difference"


def test_unpaired_interval_follows_the_standard_error_of_two_independent_means():
    from rsobench.bench.compare import unpaired_difference

    rng = np.random.default_rng(3)
    a, b = rng.normal(1.0, 1.0, 400), rng.normal(0.0, 2.0, 900)
    diff = unpaired_difference(a, b)
    se = np.sqrt(a.var(ddof=1) / len(a) + b.var(ddof=1) / len(b))
    assert diff.mean == pytest.approx(a.mean() - b.mean())
    assert diff.high - diff.low == pytest.approx(2 * 1.96 * se, rel=0.1)
    assert diff.verdict == "hurts" and unpaired_difference(b, a).verdict == "helps"
    assert unpaired_difference(a, a + rng.normal(0, 1e-3, a.shape)).verdict == "no measurable difference"
    with pytest.raises(ValueError, match="at least 2 values"):
        unpaired_difference(a[:1], b)
