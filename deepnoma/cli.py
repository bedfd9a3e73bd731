"""Shared command-line handling: ``key=value`` arguments, ``--help`` and clean exits."""

from __future__ import annotations

import re
import sys
import textwrap
from collections.abc import Callable, Sequence

from deepnoma.errors import CliError, UserError, check_unique_keys, parse_bool
from deepnoma.plugins import load_plugins

__all__ = [
    "CliError",
    "check_paths_given",
    "fill_help",
    "main_guard",
    "parse_bool",
    "split_args",
]

HELP_WIDTH = 96
"""Width the filled-in parts of a ``--help`` text are wrapped to."""


def fill_help(doc: str, **values: str) -> str:
    """``doc`` with each ``{name}`` replaced by ``values[name]``, the lines holding one rewrapped.

    For choices known only at run time (the registered learners, the presets), so that
    ``--help`` lists what the program really accepts. A filled-in line wraps at
    ``HELP_WIDTH``, continuing at its description's column in an argument row
    (``    key=V     text``), else at its own indentation.

    Args:
        doc: A help text holding ``{name}`` placeholders (other braces are left alone).
        **values: The text of each placeholder.

    Returns:
        The filled-in text.
    """
    lines = []
    for line in doc.splitlines():
        filled = line
        for name, value in values.items():
            filled = filled.replace("{" + name + "}", value)
        if filled == line:
            lines.append(line)
            continue
        row = re.match(r"\s+\S+\s{2,}", line)
        indent = " " * (row.end() if row else len(line) - len(line.lstrip()))
        lines += textwrap.wrap(
            filled,
            HELP_WIDTH,
            subsequent_indent=indent,
            break_on_hyphens=False,
            break_long_words=False,
        )
    return "\n".join(lines)


_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z0-9_]+)*")
"""What the left of ``key=value`` must be: a dotted key (``scenario.users.clusters.0.p``)."""


def split_args(
    argv: Sequence[str], selectors: Sequence[str]
) -> tuple[dict[str, str], list[str], list[str]]:
    """Split ``argv`` into selector values, config overrides and positional arguments.

    An argument is ``key=value`` when the text before its first ``=`` is a dotted key
    (letters, digits, ``_`` and dots, not starting with a digit); anything else, a path such
    as ``runs/lr=0.1/s0`` included, is positional. Arguments are never looked up on disk.

    One rule for repeated keys: every key, selector or config key, may be given once
    (``logger=NAME`` counts as ``logger.backend``); ``seed=0 seed=1`` is refused as
    ``config=a config=b`` is, naming the key and both values.

    Args:
        argv: The arguments after the program name.
        selectors: Keys handled by the program itself (``config``, ``resume``, ...).

    Returns:
        ``(selected, overrides, positional)``: ``{selector: value}``, the other ``key=value``
        strings in order (config overrides), and the other arguments.

    Raises:
        CliError: For an unknown ``--option`` or a key given twice.
    """
    selected: dict[str, str] = {}
    overrides: list[str] = []
    positional: list[str] = []
    keyed: list[str] = []
    for arg in argv:
        if arg.startswith("-"):
            raise CliError(
                f"unknown option {arg!r}; options are --help, everything else is key=value"
            )
        key, sep, value = arg.partition("=")
        if not sep or not _KEY.fullmatch(key):
            positional.append(arg)
            continue
        check_unique_keys([*keyed, arg])
        keyed.append(arg)
        if key in selectors:
            selected[key] = value
        else:
            overrides.append(arg)
    return selected, overrides, positional


def check_paths_given(selected: dict[str, str], fixes: dict[str, str]) -> None:
    """Refuse a path selector given empty (``out=``), which would mean the working directory.

    Args:
        selected: The selectors of ``split_args``.
        fixes: For each path selector, what to give instead (its message's second half).

    Raises:
        CliError: Naming the selector and the fix.
    """
    for key, fix in fixes.items():
        if key in selected and not selected[key].strip():
            raise CliError(f"{key}= is empty: {fix}")


def main_guard(main: Callable[[list[str]], int], doc: str | Callable[[], str]) -> None:
    """Run ``main(argv)``: print ``doc`` for ``--help``; bad input exits 2 with its message.

    The plugins (``deepnoma.plugins``) are imported first.

    Args:
        main: The program, taking the arguments after its name and returning its exit status.
        doc: The ``--help`` text, or a function building it (to list choices known at run
            time, see ``fill_help``).
    """
    argv = sys.argv[1:]
    try:
        load_plugins()  # before --help, so that it lists the plugins' learners too
        if any(a in ("-h", "--help") for a in argv):
            print((doc if isinstance(doc, str) else doc()).strip())
            sys.exit(0)
        sys.exit(main(argv))
    except UserError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(err.exit_code)
    except KeyboardInterrupt:
        print("\ninterrupted", file=sys.stderr)
        sys.exit(130)
