"""A copy of a run's best.pt whose lift fuser forgives another number of views (``hull_misses``): the same
weights, evaluated under a wider or a stricter cap than they were trained with (docs/experiments.md).

    python bench/with_hull_misses.py RUN N OUT
    recon evaluate --checkpoint OUT/checkpoints/best.pt --data D --out OUT
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from recon.core import ReconError
from recon.core.run.checkpoint import read_checkpoint, stored_pipeline
from recon.core.run.files import write_atomically


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="a run folder whose pipeline's fuser is lift with inside_hull")
    parser.add_argument("misses", type=int, help="the views the copy's cap forgives (0: the strict cap)")
    parser.add_argument("out", type=Path, help="where the copy goes, as OUT/checkpoints/best.pt (a new one)")
    args = parser.parse_args(argv)
    source, copy = args.run / "checkpoints" / "best.pt", args.out / "checkpoints" / "best.pt"
    if copy.exists():
        parser.error(f"{copy} exists: give a new OUT")
    try:
        payload = read_checkpoint(source)
        fuser = payload["pipeline"]["model"]["fuser"]
        if fuser.get("type") != "lift" or not fuser.get("params", {}).get("inside_hull"):
            raise ReconError(f"{source}'s fuser is not lift with inside_hull, so it has no cap to change")
        fuser["params"]["hull_misses"] = args.misses
        stored_pipeline(payload, source)  # refuses a value the pipeline would
    except ReconError as e:
        parser.error(str(e))  # exits 2
    copy.parent.mkdir(parents=True, exist_ok=True)
    write_atomically(copy, lambda f: torch.save(payload, f))
    print(f"{copy}: {source}'s weights with hull_misses {args.misses}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
