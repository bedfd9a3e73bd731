"""Shared command-line handling: ``key=value`` arguments, ``--help`` and clean exits."""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from deepnoma.errors import CliError, UserError

__all__ = ["CliError", "main_guard", "split_args"]


def split_args(
    argv: Sequence[str], selectors: Sequence[str]
) -> tuple[dict[str, str], list[str], list[str]]:
    """Split ``argv`` into selector values, config overrides and positional arguments.

    Args:
        argv: The arguments after the program name.
        selectors: Keys handled by the program itself (``config``, ``resume``, ...).

    Returns:
        ``(selected, overrides, positional)``: ``{selector: value}``, the other ``key=value``
        strings in order (config overrides), and arguments without ``=``.

    Raises:
        CliError: For an unknown ``--option`` or a selector given twice.
    """
    selected: dict[str, str] = {}
    overrides: list[str] = []
    positional: list[str] = []
    for arg in argv:
        if arg.startswith("-"):
            raise CliError(
                f"unknown option {arg!r}; options are --help, everything else is key=value"
            )
        key, sep, value = arg.partition("=")
        if not sep or Path(arg).exists():  # a path may contain "="
            positional.append(arg)
        elif key in selectors:
            if key in selected:
                raise CliError(f"{key}= given twice ({selected[key]!r} and {value!r})")
            selected[key] = value
        else:
            overrides.append(arg)
    return selected, overrides, positional


def main_guard(main: Callable[[list[str]], int], doc: str) -> None:
    """Run ``main(argv)``: print ``doc`` for ``--help``; bad input exits 2 with its message."""
    argv = sys.argv[1:]
    if any(a in ("-h", "--help") for a in argv):
        print(doc.strip())
        sys.exit(0)
    try:
        sys.exit(main(argv))
    except UserError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(err.exit_code)
    except KeyboardInterrupt:
        print("\ninterrupted", file=sys.stderr)
        sys.exit(130)
