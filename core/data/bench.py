"""Loader throughput, for comparison with the training step: ``python -m recon.core.data.bench DIR``."""

from __future__ import annotations

import argparse
import time

from torch.utils.data import DataLoader

from recon.core.data.dataset import MultiViewDataset, collate_views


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


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("dir")
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--batches", type=int, default=50)
    args = parser.parse_args(argv)
    rate = bench_loader(args.dir, args.batch_size, args.workers, batches=args.batches)
    print(f"loader: {rate:.1f} samples/s (batch {args.batch_size}, {args.workers} workers)")


if __name__ == "__main__":
    main()
