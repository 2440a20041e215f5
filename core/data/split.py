"""Seeded train/val/test splits, stratified by shape kind."""

from __future__ import annotations

import zlib
from collections import defaultdict
from typing import Mapping

import numpy as np

SPLITS: tuple[str, ...] = ("train", "val", "test")


def stratified_split(kind_of: Mapping[str, str], fractions: Mapping[str, float], seed: int) -> dict[str, list[str]]:
    """Split sample ids (``kind_of``: id -> kind) by ``fractions`` (normalised to sum 1).

    Ids are shuffled within each kind, then the kinds are dealt round robin into one list that
    is cut at the cumulative fractions: every split gets each kind's share to within one sample
    and the overall counts are exact. Each split's ids are sorted.
    """
    rng = np.random.default_rng([seed, zlib.crc32(b"split")])
    by_kind: dict[str, list[str]] = defaultdict(list)
    for sid in sorted(kind_of):
        by_kind[kind_of[sid]].append(sid)
    shuffled = [list(rng.permutation(by_kind[k])) for k in sorted(by_kind)]
    # Deal by each id's rank within its kind scaled to [0, 1), so kinds of unequal size interleave evenly.
    ranked = sorted(((rank + 0.5) / len(ids), k, sid) for k, ids in enumerate(shuffled) for rank, sid in enumerate(ids))
    dealt = [sid for _, _, sid in ranked]
    total = sum(fractions[s] for s in SPLITS)
    if total <= 0:
        raise ValueError("the split fractions sum to 0")
    bounds = np.rint(np.cumsum([fractions[s] / total for s in SPLITS]) * len(dealt)).astype(int)
    starts = np.concatenate([[0], bounds[:-1]])
    return {s: sorted(str(x) for x in dealt[a:b]) for s, a, b in zip(SPLITS, starts, bounds)}
