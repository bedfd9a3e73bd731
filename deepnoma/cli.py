"""Shared command-line handling: ``key=value`` arguments, ``--options``, ``--help`` and clean exits.

Every program takes ``key=value`` arguments (``split_args``) and ``--options`` anywhere on the
line, before, between or after them, as a Hydra app does (``parse_flags``; each program lists
its own, an unknown one is refused with the list). ``main_guard`` runs a program: ``--help``
and ``--version`` anywhere, bad input as exit status 2 with its message, and a closed output
pipe (``train.py --help | head``) as a quiet exit.
"""

from __future__ import annotations

import difflib
import os
import re
import signal
import sys
import textwrap
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

from deepnoma.errors import CliError, UserError, check_unique_keys, parse_bool
from deepnoma.plugins import load_plugins

__all__ = [
    "COMMON_FLAGS",
    "HELP",
    "VERSION",
    "CliError",
    "Flag",
    "check_paths_given",
    "fill_help",
    "flag_usage",
    "main_guard",
    "parse_bool",
    "parse_flags",
    "split_args",
    "version_text",
]

HELP_WIDTH = 96
"""Width the filled-in parts of a ``--help`` text are wrapped to."""


def fill_help(doc: str, **values: str) -> str:
    """``doc`` with each ``{name}`` replaced by ``values[name]``, the lines holding one rewrapped.

    For choices known only at run time (the registered learners, the presets), so that
    ``--help`` lists what the program really accepts. A filled-in line wraps at
    ``HELP_WIDTH``, continuing at its description's column in an argument row
    (``    key=V     text``), else at its own indentation; a value of several lines is
    wrapped line by line.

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
        for part in filled.splitlines():  # a value of several lines: each wrapped alone
            row = re.match(r"\s+\S+\s{2,}", part)
            indent = " " * (row.end() if row else len(part) - len(part.lstrip()))
            lines += textwrap.wrap(
                part,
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


@dataclass(frozen=True)
class Flag:
    """A ``--option`` of a program.

    Attributes:
        names: Its spellings, the canonical one first (``("--cfg", "-c")``).
        takes: ``"none"`` (a switch), ``"value"`` (the next argument, or ``--name=value``) or
            ``"optional"`` (the next argument when it is one of ``choices``).
        choices: The values it accepts (empty: any).
        metavar: How its value is shown in the list of options.
        refused: When set, the option is known (Hydra has it) but not taken: the message says
            what to use instead.
    """

    names: tuple[str, ...]
    takes: Literal["none", "value", "optional"] = "none"
    choices: tuple[str, ...] = ()
    metavar: str = ""
    refused: str = ""

    @property
    def key(self) -> str:
        """The canonical spelling, the key of ``parse_flags``'s result."""
        return self.names[0]

    def usage(self) -> str:
        """How the option is written, e.g. ``-c/--cfg job|hydra|all``."""
        spelled = "/".join(sorted(self.names, key=len))
        value = "|".join(self.choices) if self.choices else self.metavar
        if self.takes == "value":
            return f"{spelled} {value}"
        if self.takes == "optional":
            return f"{spelled} [{value}]"
        return spelled


HELP = Flag(("--help", "-h"))
VERSION = Flag(("--version",))
COMMON_FLAGS: tuple[Flag, ...] = (HELP, VERSION)
"""The options every program takes (``main_guard`` answers them)."""


def flag_usage(flags: Sequence[Flag]) -> str:
    """The options a program takes, as one comma-separated list (refused ones left out)."""
    return ", ".join(f.usage() for f in flags if not f.refused)


def parse_flags(
    argv: Sequence[str], flags: Sequence[Flag], program: str
) -> tuple[dict[str, str | None], list[str]]:
    """Take the ``--options`` out of ``argv``, wherever they stand.

    Args:
        argv: The arguments after the program name.
        flags: The options the program takes.
        program: Its name, for the messages.

    Returns:
        ``(given, rest)``: each option given, by its canonical spelling (``Flag.key``), with
        its value (None for a switch, or an optional value not given), and the other
        arguments in order.

    Raises:
        CliError: For an unknown option (the message lists the real ones, with a
            did-you-mean), a refused one (with what to use instead), an option given twice,
            or a value that is missing or not among its choices.
    """
    spelling = {name: flag for flag in flags for name in flag.names}
    given: dict[str, str | None] = {}
    rest: list[str] = []
    args = list(argv)
    i = 0
    while i < len(args):
        arg = args[i]
        i += 1
        if not arg.startswith("-") or arg == "-" or _is_number(arg):
            rest.append(arg)
            continue
        name, eq, inline = arg.partition("=")
        flag = spelling.get(name)
        if flag is None:
            close = difflib.get_close_matches(name, list(spelling), n=1, cutoff=0.6)
            hint = f"did you mean {close[0]}? " if close else ""
            raise CliError(
                f"unknown option {arg!r}; {hint}{program} takes {flag_usage(flags)}, and "
                f"key=value arguments (see {program} --help)"
            )
        value: str | None = None
        if flag.takes == "none":
            if eq:
                raise CliError(f"{name} takes no value, got {arg!r}")
        elif eq:
            value = inline
        elif flag.takes == "value":
            if i >= len(args) or (args[i].startswith("-") and not _is_number(args[i])):
                raise CliError(f"{name} needs a value: {flag.usage()}")
            value, i = args[i], i + 1
        elif i < len(args) and args[i] in flag.choices:
            value, i = args[i], i + 1
        if value is not None and flag.choices and value not in flag.choices:
            raise CliError(f"{name} {value}: give one of {', '.join(flag.choices)}")
        if flag.refused:
            raise CliError(f"{'/'.join(sorted(flag.names, key=len))} is Hydra's: {flag.refused}")
        if flag.key in given:
            raise CliError(f"{flag.key} given twice")
        given[flag.key] = value
    return given, rest


def _is_number(arg: str) -> bool:
    try:
        float(arg)
    except ValueError:
        return False
    return True


def version_text() -> str:
    """What ``--version`` prints: ``deepnoma <version>``."""
    from deepnoma import __version__

    return f"deepnoma {__version__}"


def main_guard(main: Callable[[list[str]], int], doc: str | Callable[[], str]) -> None:
    """Run ``main(argv)``: answer ``--help`` and ``--version``; bad input exits 2 with its message.

    The plugins (``deepnoma.plugins``) are imported first. ``-h``/``--help`` and ``--version``
    count anywhere on the line. When the output is a pipe that closes early (``train.py
    --help | head``), the program stops quietly with status 141 (128 + SIGPIPE, as a process
    the signal ends), without a traceback.

    Args:
        main: The program, taking the arguments after its name and returning its exit status.
        doc: The ``--help`` text, or a function building it (to list choices known at run
            time, see ``fill_help``).
    """
    argv = sys.argv[1:]
    try:
        try:
            load_plugins()  # before --help, so that it lists the plugins' learners too
            if any(a in HELP.names for a in argv):
                print((doc if isinstance(doc, str) else doc()).strip())
                sys.stdout.flush()
                sys.exit(0)
            if VERSION.key in argv:
                print(version_text())
                sys.stdout.flush()
                sys.exit(0)
            status = main(argv)
            sys.stdout.flush()
            sys.exit(status)
        except UserError as err:
            print(f"error: {err}", file=sys.stderr)
            sys.exit(err.exit_code)
        except KeyboardInterrupt:
            print("\ninterrupted", file=sys.stderr)
            sys.exit(130)
    except BrokenPipeError:
        _silence_stdout()
        sys.exit(128 + signal.SIGPIPE if hasattr(signal, "SIGPIPE") else 1)


def _silence_stdout() -> None:
    """Point standard output at the null device (its reader is gone).

    Python's last flush at exit would otherwise report the closed pipe.
    """
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (AttributeError, OSError, ValueError):
        pass  # no file descriptor (a test's captured stream): nothing will be flushed
