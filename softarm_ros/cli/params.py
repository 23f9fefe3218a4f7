"""``softarm params [--markdown]``: every parameter the package knows, with its range, unit and default."""

from __future__ import annotations

import argparse

from ..docgen import parameters_markdown, parameters_text

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the options."""
    parser.add_argument("--markdown", action="store_true", help="print the Markdown reference (docs/parameters.md)")


def run(args: argparse.Namespace) -> int:
    """Print the parameter reference."""
    print(parameters_markdown() if args.markdown else parameters_text(), end="")
    return 0
