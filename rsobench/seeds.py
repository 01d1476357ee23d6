"""Random streams: one root seed per spec, never global seeding.

Each sample's generator comes from ``SeedSequence(root, spawn_key=(sample_index,))``, so
results do not depend on sharding, worker count or order. A degradation condition's
stream of a sample is its child ``spawn_key=(sample_index, crc32(condition_name))``,
stable when conditions are added or reordered. Dataset-level draws use keys above
2**32, which no sample index reaches.
"""

from __future__ import annotations

import zlib

import numpy as np

STREAM_ORIENTATIONS = 2**32 + 1
STREAM_SPLITS = 2**32 + 2


def dataset_rng(root_seed: int, stream: int) -> np.random.Generator:
    """Generator of one dataset-level random stream of the spec's root seed."""
    return np.random.default_rng(np.random.SeedSequence(root_seed, spawn_key=(stream,)))


def sample_rng(root_seed: int, sample_index: int) -> np.random.Generator:
    """Generator of one sample: independent of sharding, worker count and order."""
    return np.random.default_rng(np.random.SeedSequence(root_seed, spawn_key=(sample_index,)))


def condition_key(condition: str) -> int:
    """The spawn-key element of a degradation condition: crc32 of its name."""
    return zlib.crc32(condition.encode())


def condition_rng(root_seed: int, sample_index: int, condition: str) -> np.random.Generator:
    """Generator of one sample under one degradation condition."""
    key = (sample_index, condition_key(condition))
    return np.random.default_rng(np.random.SeedSequence(root_seed, spawn_key=key))
