"""``recon plugins``, ``recon validate`` and ``recon schema``: what is installed, and what a pipeline resolves to."""

from __future__ import annotations

import argparse
import json

from rich.table import Table

from ..config.jsonschema import pipeline_json_schema
from ..config.loader import dump_pipeline, load_pipeline
from ..contracts.stages import STAGE_BASES
from ..registry import get_registry
from .common import add_pipeline_args, console, err_console


def _plugins(args: argparse.Namespace) -> int:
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
    spec = load_pipeline(args.pipeline, args.overrides)
    console.print(dump_pipeline(spec), end="", markup=False, highlight=False)
    err_console.print(f"[green]pipeline {spec.name!r} is valid[/green]")
    return 0


def _schema(args: argparse.Namespace) -> int:
    print(json.dumps(pipeline_json_schema(), indent=2))
    return 0


def register(sub) -> None:
    p = sub.add_parser("plugins", help="list the registered plugins")
    p.add_argument("pattern", nargs="?", default="*", help="wildcard on the name, e.g. '*att*'")
    p.add_argument("--stage", choices=list(STAGE_BASES), help="only this stage's plugins")
    p.add_argument("--pipelines", action="store_true", help="list the named pipelines instead")
    p.set_defaults(func=_plugins)

    p = sub.add_parser("validate", help="validate a pipeline and print it resolved")
    add_pipeline_args(p)
    p.set_defaults(func=_validate)

    p = sub.add_parser("schema", help="print the JSON Schema of pipeline files")
    p.set_defaults(func=_schema)
