"""The ``recon`` command: parses, calls the wings, prints. User errors exit 2 without a traceback.

The top floor: every subcommand lives in a module of its own here and registers itself; no wing
imports this package. The parser class below is every subcommand's too (argparse makes
subparsers of their parent's class), so each gets the same help formatter and ``--debug``.
"""

from __future__ import annotations

import argparse
import errno
import importlib
import os
import sys
from typing import Optional, Sequence

from rich.markup import escape
from rich_argparse import RichHelpFormatter

from ..contracts.errors import ReconError
from ..registry.registry import recon_version
from ..run.host_memory import keep_freed_memory
from ..run.stops import StopRequest, stops_as_interrupts
from .common import err_console

# Each adds its commands through its own ``register(subparsers)``, in this order.
COMMAND_MODULES: tuple[str, ...] = (
    "recon.core.cli.plugins", "recon.core.cli.data", "recon.core.cli.train", "recon.core.cli.evaluate",
    "recon.core.cli.compare", "recon.core.cli.reconstruct", "recon.core.cli.serve", "recon.core.cli.bench",
)

# 128 + the signal: what a shell reports for a program that a closed pipe (SIGPIPE), Ctrl-C (SIGINT) or
# a stop request (SIGTERM) ended.
CLOSED_PIPE, INTERRUPTED, TERMINATED = 141, 130, 143


class HelpFormatter(RichHelpFormatter):
    """rich's look, as the rest of recon's output, with the default of every option that has one."""

    def _get_help_string(self, action: argparse.Action) -> Optional[str]:
        text = action.help or ""
        default = action.default
        shown = action.option_strings or action.nargs in (argparse.OPTIONAL, argparse.ZERO_OR_MORE)
        # None, a flag's False and an empty list are no value worth showing; 0 is.
        nothing = default is None or default is False or default == [] or default is argparse.SUPPRESS
        if not shown or nothing or "%(default)" in text:
            return text
        return f"{text} (default: %(default)s)"


class Parser(argparse.ArgumentParser):
    """recon's parser, and every subcommand's: its help formatter, and ``--debug`` at every level."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)
        # SUPPRESS: a subcommand that is not given --debug leaves the top level's value as it is.
        self.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                          help="show the traceback of an error (accepted before or after the subcommand)")


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="recon", description="Multi-view 3D voxel reconstruction, as plugins.")
    parser.set_defaults(debug=False)
    parser.add_argument("--version", action="version", version=f"recon {recon_version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in COMMAND_MODULES:
        importlib.import_module(module).register(sub)
    return parser


def os_error_message(e: OSError) -> str:
    """An operating-system error as the user reads it: the file (or files) and what went wrong."""
    where = " -> ".join(str(name) for name in (e.filename, e.filename2) if name is not None)
    what = e.strerror or str(e)
    message = f"{where}: {what}" if where else what
    if e.errno == errno.ENOSPC:
        message += "; free some space on that disk and run the command again"
    return message + " (--debug shows the traceback)"


def _print_error(message: str) -> None:
    err_console.print(f"[bold red]error:[/bold red] {escape(message)}", highlight=False, soft_wrap=True)


def _output_closed() -> int:
    """The reader of the output went away (`recon schema | head`): stop quietly, as a program that the
    pipe's signal ends would. Standard output then points at /dev/null, so Python's last flush cannot
    fail again on the way out."""
    os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return CLOSED_PIPE


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    keep_freed_memory()
    with stops_as_interrupts() as stop:
        return _run(args, stop)


def _run(args: argparse.Namespace, stop: StopRequest) -> int:
    try:
        code = int(args.func(args) or 0)
        sys.stdout.flush()  # here, where a closed pipe is caught, not at the interpreter's exit
        return code
    except ReconError as e:
        if args.debug:
            raise
        _print_error(str(e))
        return 2
    except BrokenPipeError:
        return _output_closed()
    except OSError as e:  # files, permissions, ports, a full disk: the user's to fix, with the path named
        if args.debug:
            raise
        _print_error(os_error_message(e))
        return 2
    except KeyboardInterrupt:
        err_console.print("stopped (SIGTERM)" if stop.terminated else "interrupted")
        return TERMINATED if stop.terminated else INTERRUPTED
