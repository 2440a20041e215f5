"""The ``recon`` command: parses, calls the wings, prints. User errors exit 2 without a traceback.

The top floor: every subcommand lives in a module of its own here and registers itself; no wing
imports this package.
"""

from __future__ import annotations

import argparse
import importlib
from typing import Optional, Sequence

from rich.markup import escape

from ..contracts.errors import ReconError
from ..run.host_memory import keep_freed_memory
from .common import err_console

# Each adds its commands through its own ``register(subparsers)``, in this order.
COMMAND_MODULES: tuple[str, ...] = (
    "recon.core.cli.plugins", "recon.core.cli.data", "recon.core.cli.train", "recon.core.cli.evaluate",
    "recon.core.cli.compare", "recon.core.cli.reconstruct", "recon.core.cli.serve", "recon.core.cli.bench",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="recon", description="Multi-view 3D voxel reconstruction, as plugins.")
    parser.add_argument("--debug", action="store_true", help="show tracebacks of user errors")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in COMMAND_MODULES:
        importlib.import_module(module).register(sub)
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    keep_freed_memory()
    try:
        return int(args.func(args) or 0)
    except ReconError as e:
        if args.debug:
            raise
        err_console.print(f"[bold red]error:[/bold red] {escape(str(e))}", highlight=False, soft_wrap=True)
        return 2
    except KeyboardInterrupt:
        err_console.print("interrupted")
        return 130
