"""``recon compare``: one table of the standard metrics across runs."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..evaluation.compare import compare, render
from .common import err_console as console


def cmd_compare(args: argparse.Namespace) -> int:
    text = render(compare(args.runs), args.format)
    if args.out:
        args.out.write_text(text)
        console.print(f"wrote {args.out}")
    else:
        print(text, end="")
    return 0


def register(sub) -> None:
    p = sub.add_parser("compare", help="one table of the standard metrics across runs")
    p.add_argument("runs", nargs="+", type=Path, metavar="RUN", help="run folders or report.json files")
    p.add_argument("--format", choices=["terminal", "markdown", "csv"], default="terminal",
                   help="terminal: runs as columns; markdown and csv: runs as rows")
    p.add_argument("--out", type=Path, help="write the table to this file")
    p.set_defaults(func=cmd_compare)
