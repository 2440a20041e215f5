"""The data order of an epoch and the loader over it: a function of ``(seed, epoch)`` only, so a
resumed run sees the very order the uninterrupted one saw; and batches moved to the device."""

from __future__ import annotations

import random
from typing import Any, Iterator

import numpy as np
import torch
from torch.utils.data import BatchSampler, DataLoader, Dataset, Sampler

from ..data.dataset import collate_views
from .stops import ignore_stops, stops_deferred


def seed_process(seed: int) -> None:
    """Python's, NumPy's and torch's global generators from one seed (NumPy's takes it mod 2^32)."""
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    random.seed(seed)


def epoch_generator(seed: int, epoch: int, rank: int = 0) -> torch.Generator:
    """The generator of one epoch's order (rank 0's) and of a process's worker seeds: a function
    of (seed, epoch, rank) only, so a resumed run sees the very order the uninterrupted one saw."""
    g = torch.Generator()
    g.manual_seed(seed * 1_000_003 + epoch + 7_919 * rank)
    return g


class EpochOrder(Sampler[int]):
    """A permutation of ``n`` indices drawn from ``(seed, epoch)``, from position ``start`` on.

    With ``world`` processes, process ``rank`` takes every ``world``-th position of it from its
    own: their batches together are the single process's batch of ``world`` times the size.
    """

    def __init__(self, n: int, seed: int, epoch: int, start: int = 0, rank: int = 0, world: int = 1):
        self.order = torch.randperm(n, generator=epoch_generator(seed, epoch)).tolist()[start + rank::world]

    def __iter__(self) -> Iterator[int]:
        return iter(self.order)

    def __len__(self) -> int:
        return len(self.order)


def make_loader(dataset: Dataset, batch_size: int, workers: int, *, seed: int = 0, epoch: int = 0,
                shuffle: bool = False, start: int = 0, drop_last: bool = False, rank: int = 0, world: int = 1,
                pin_memory: bool = False, spread: tuple[int, int] | None = None) -> DataLoader:
    """``start`` counts samples of the whole (all processes') order; ``pin_memory`` lets the copies
    to a GPU overlap (``to_device`` is non-blocking). In order (no ``shuffle``), process ``rank`` of
    ``world`` reads every world-th sample, each with its first k views where ``spread`` gives a range
    of k (:class:`SpreadViewCounts`)."""
    kw: dict[str, Any] = {"worker_init_fn": ignore_stops}
    if not shuffle and (world > 1 or spread is not None):
        kw["batch_sampler"] = SpreadViewCounts(len(dataset), batch_size, spread, rank, world)
        return _Loader(dataset, num_workers=workers, collate_fn=collate_views, pin_memory=pin_memory, **kw)
    if shuffle:
        kw["sampler"] = EpochOrder(len(dataset), seed, epoch, start, rank, world)
        # Worker seeds (and so the augmentation) come from the same (seed, epoch) generator, one per process.
        kw["generator"] = epoch_generator(seed, epoch, rank)
        counts = getattr(dataset, "view_counts", None)
        if counts is not None:
            first = start // (batch_size * world)  # the batch of the epoch this loader starts at
            batches = BatchSampler(kw.pop("sampler"), batch_size, drop_last)
            kw["batch_sampler"] = ViewCounts(batches, counts, epoch_generator(seed, epoch), first)
            return _Loader(dataset, num_workers=workers, collate_fn=collate_views, pin_memory=pin_memory, **kw)
    return _Loader(dataset, batch_size=batch_size, num_workers=workers, collate_fn=collate_views,
                   drop_last=drop_last, pin_memory=pin_memory, **kw)


class _Loader(DataLoader):
    """Its workers leave Ctrl-C and SIGTERM to the main process, which stops them itself (and torch
    ends them if it dies), from the moment they start; they start and end with a stop deferred, as
    Python would drop its interrupt in the fork hooks and the finaliser that do that."""

    def __iter__(self) -> Iterator:
        with stops_deferred():
            batches = super().__iter__()
        try:
            yield from batches
        finally:  # often in the finaliser of this generator
            with stops_deferred(raise_after=False):
                del batches


class ViewCounts(Sampler[list]):
    """Batches of ``(index, k)``: each batch takes k views, k drawn uniformly in ``[low, high]``
    from ``(seed, epoch)`` per batch of the epoch, so a resumed epoch draws the very same k's."""

    def __init__(self, batches: BatchSampler, counts: tuple[int, int], generator: torch.Generator, first: int = 0):
        self.batches, self.first = batches, first
        total = first + len(batches)
        self.counts = torch.randint(counts[0], counts[1] + 1, (total,), generator=generator)[first:].tolist()

    def __iter__(self) -> Iterator[list]:
        for batch, k in zip(self.batches, self.counts):
            yield [(i, k) for i in batch]

    def __len__(self) -> int:
        return len(self.batches)


class SpreadViewCounts(Sampler[list]):
    """The batches of samples ``rank, rank + world, ...`` of ``n``; with ``counts`` (low, high), items
    ``(index, k)``, the k's of the range dealt in turn over a fixed permutation of the samples, so each
    k has the same share of them (and of their kinds) and a sample takes the same k whatever the number
    of processes. A batch holds one k: its views stack."""

    def __init__(self, n: int, batch_size: int, counts: tuple[int, int] | None = None, rank: int = 0,
                 world: int = 1):
        mine = range(rank, n, world)
        groups: list[list] = [list(mine)]
        if counts is not None:
            low, high = counts
            k = torch.empty(n, dtype=torch.long)
            k[torch.randperm(n, generator=torch.Generator().manual_seed(0))] = low + torch.arange(n) % (high - low + 1)
            groups = [[(i, int(k[i])) for i in mine if k[i] == count] for count in range(low, high + 1)]
        self.batches = [group[s : s + batch_size] for group in groups for s in range(0, len(group), batch_size)]

    def __iter__(self) -> Iterator[list]:
        return iter(self.batches)

    def __len__(self) -> int:
        return len(self.batches)


def to_device(batch: dict, device: torch.device) -> dict:
    return {k: v.to(device, non_blocking=True) if torch.is_tensor(v) else v for k, v in batch.items()}
