"""The ``recon`` command: parses, calls the wings, prints. User errors exit 2 without a traceback."""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from typing import Optional, Sequence

from rich.console import Console
from rich.markup import escape
from rich.table import Table

from recon.core.engine.host_memory import keep_freed_memory
from recon.core.errors import ReconError

console = Console()
err_console = Console(stderr=True)

# The wings that add commands, each through its own ``register(subparsers)``.
COMMAND_MODULES: tuple[str, ...] = ("recon.core.data.cli", "recon.core.bench", "recon.core.engine.cli", "recon.core.reconstruct_cli")


def add_pipeline_args(parser: argparse.ArgumentParser, required: bool = True) -> None:
    """The pipeline argument and ``--set`` overrides, the same on every command that takes a pipeline."""
    kw = {} if required else {"nargs": "?"}
    parser.add_argument("pipeline", help="a pipeline name (see `recon plugins --pipelines`) or a YAML/JSON file", **kw)
    add_set_arg(parser)


def add_set_arg(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY.PATH=VALUE",
        help="override a pipeline field, e.g. --set train.epochs=3 (repeatable)",
    )


def _plugins(args: argparse.Namespace) -> int:
    from recon.core.registry import get_registry

    registry = get_registry()
    if args.pipelines:
        table = Table("pipeline", "package", "file")
        for p in sorted(registry.pipelines.values(), key=lambda p: p.name):
            table.add_row(p.name, str(p.source), str(p.path))
        console.print(table)
        return 0
    table = Table("name", "stage", "package", "summary")
    entries = registry.entries(args.stage, args.pattern)
    for e in entries:
        table.add_row(e.name, e.stage, str(e.source), e.summary)
    console.print(table)
    if not entries:
        err_console.print(f"no plugins match {args.pattern!r}" + (f" in stage {args.stage}" if args.stage else ""))
    return 0


def _validate(args: argparse.Namespace) -> int:
    from recon.core.config.loader import dump_pipeline, load_pipeline

    spec = load_pipeline(args.pipeline, args.overrides)
    console.print(dump_pipeline(spec), end="", markup=False, highlight=False)
    err_console.print(f"[green]pipeline {spec.name!r} is valid[/green]")
    return 0


def _schema(args: argparse.Namespace) -> int:
    from recon.core.config.jsonschema import pipeline_json_schema

    print(json.dumps(pipeline_json_schema(), indent=2))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="recon", description="Multi-view 3D voxel reconstruction, as plugins.")
    parser.add_argument("--debug", action="store_true", help="show tracebacks of user errors")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("plugins", help="list the registered plugins")
    p.add_argument("pattern", nargs="?", default="*", help="wildcard on the name, e.g. '*att*'")
    p.add_argument("--stage", choices=["encoder", "fuser", "decoder", "loss", "postproc"])
    p.add_argument("--pipelines", action="store_true", help="list the named pipelines instead")
    p.set_defaults(func=_plugins)

    p = sub.add_parser("validate", help="validate a pipeline and print it resolved")
    add_pipeline_args(p)
    p.set_defaults(func=_validate)

    p = sub.add_parser("schema", help="print the JSON Schema of pipeline files")
    p.set_defaults(func=_schema)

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


if __name__ == "__main__":
    sys.exit(main())
