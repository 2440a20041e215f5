"""``recon serve``: a local web page that reconstructs the images dropped on it."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..reconstruct.serve import KEEP_RESULTS, serve
from .common import add_precision_arg


def _serve(args: argparse.Namespace) -> int:
    serve(args.checkpoint, host=args.host, port=args.port, out_dir=args.out, precision=args.precision)
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "serve", help="a local web page: drop five images, see and download the reconstruction",
        description="A local web page: drop the view images, see the reconstruction and download every output. "
                    "Each request is logged on standard error: client, method, path, status, bytes, seconds.",
    )
    p.add_argument("--checkpoint", required=True, type=Path, metavar="CKPT",
                   help="a checkpoint written by `recon train` (runs/<run>/checkpoints/best.pt)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to listen on; 127.0.0.1 is this machine only, 0.0.0.0 every network")
    p.add_argument("--port", type=int, default=8000, help="port to listen on, 1-65535 (0: any free port)")
    p.add_argument("--out", type=Path, metavar="DIR",
                   help="where results go, one folder each; only the server's own folders are ever deleted "
                        f"(it keeps the newest {KEEP_RESULTS}) (default: a new temporary folder)")
    add_precision_arg(p)
    p.set_defaults(func=_serve)
