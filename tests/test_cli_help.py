"""Every option of every ``ppc-marl`` subcommand has a help line that states its default."""

from __future__ import annotations

import argparse

import pytest

from ppc_marl.cli import build_parser


def _subcommands():
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sorted(sub.choices.items())


def _arguments(parser):
    return [a for a in parser._actions if not isinstance(a, argparse._HelpAction)]


def test_the_walk_sees_every_subcommand():
    names = {name for name, _ in _subcommands()}
    assert {"paper", "simulate", "check", "evaluate", "train", "render", "bench"} <= names


@pytest.mark.parametrize("name,parser", _subcommands(), ids=[n for n, _ in _subcommands()])
def test_every_argument_has_help(name, parser):
    missing = [a.dest for a in _arguments(parser) if not (a.help or "").strip()]
    assert not missing, f"ppc-marl {name}: no help for {missing}"


@pytest.mark.parametrize("name,parser", _subcommands(), ids=[n for n, _ in _subcommands()])
def test_every_option_says_its_default(name, parser):
    """An option (``--x``) names its default in its help (``%(default)s`` or in words)."""
    silent = [
        a.option_strings[0]
        for a in _arguments(parser)
        if a.option_strings and "default" not in (a.help or "")
    ]
    assert not silent, f"ppc-marl {name}: help without the default for {silent}"


def test_defaults_are_filled_in_the_help_text():
    text = dict(_subcommands())["evaluate"].format_help()
    assert "%(default)" not in text
    assert "(default: 100)" in text  # --episodes
    assert "(default: results/evaluate)" in text  # --out
