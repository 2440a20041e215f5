"""Loader throughput, set beside the training step's."""

from __future__ import annotations

import time

from torch.utils.data import DataLoader

from ..data.dataset import MultiViewDataset, collate_views


def bench_loader(root, batch_size: int = 8, workers: int = 2, split: str = "train", batches: int = 50) -> float:
    """Samples per second of a DataLoader over ``split``, after one warm-up batch."""
    loader = DataLoader(MultiViewDataset(root, split=split), batch_size=batch_size, shuffle=True,
                        num_workers=workers, collate_fn=collate_views, persistent_workers=False)
    it = iter(loader)
    next(it)  # worker start-up is not throughput
    count, start = 0, time.perf_counter()
    for _, batch in zip(range(batches), it):
        count += len(batch["ids"])
    return count / (time.perf_counter() - start)
