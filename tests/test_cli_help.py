"""The help of the data, reconstruct and serve commands: every option says what it does, and
where its default is no plain value (None) the help says in words what happens."""

import argparse

import pytest

from recon.core.cli import build_parser


def _subparser(parser: argparse.ArgumentParser, *names: str) -> argparse.ArgumentParser:
    for name in names:
        action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        parser = action.choices[name]
    return parser


@pytest.mark.parametrize("command", [("data", "generate"), ("data", "check"), ("data", "show"), ("reconstruct",),
                                     ("serve",)])
def test_every_option_has_help_and_an_unset_default_is_said_in_words(command):
    parser = _subparser(build_parser(), *command)
    # One of a required choice (--views or --views-dir), or an alternative to other options: no default.
    chosen = {a for g in parser._mutually_exclusive_groups if g.required for a in g._group_actions}
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction) or action.dest == "debug":
            continue
        name = "/".join(action.option_strings) or action.dest
        assert action.help and len(action.help) > 10, f"{' '.join(command)} {name} has no help"
        unset = action.default is None or action.default is argparse.SUPPRESS
        if action.option_strings and unset and not action.required and action not in chosen \
                and action.dest not in ("overrides", "pipeline"):
            assert "default" in action.help or "with --pipeline" in action.help, f"{' '.join(command)} {name}"
