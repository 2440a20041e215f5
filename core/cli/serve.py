"""``recon serve``: a local web page that reconstructs the images dropped on it."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..reconstruct.serve import serve


def _serve(args: argparse.Namespace) -> int:
    serve(args.checkpoint, host=args.host, port=args.port, out_dir=args.out)
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("serve", help="a local web page: drop five images, see and download the reconstruction")
    p.add_argument("--checkpoint", required=True, type=Path)
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default: this machine only)")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--out", type=Path, help="the server's output folder (default: a new temporary folder)")
    p.set_defaults(func=_serve)
