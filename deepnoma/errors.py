"""The errors deepnoma raises for bad input: each ends a command with exit status 2 and its message.

Every class here derives from ``UserError``; the command-line tools (``deepnoma.cli.main_guard``)
print the message and exit 2 for any of them, never a traceback. Messages name the key or the
file, the bad value and the fix.
"""

from __future__ import annotations

from collections.abc import Sequence

__all__ = [
    "ActionError",
    "CheckpointError",
    "CliError",
    "ConfigError",
    "EpisodeEndedError",
    "OutputError",
    "RunDirError",
    "TrainingDiverged",
    "UserError",
    "check_unique_keys",
    "parse_bool",
]


class UserError(Exception):
    """Base of every error caused by what the user gave (config, files, arguments).

    Attributes:
        exit_code: The status a command-line tool exits with (2 unless a subclass says).
    """

    exit_code: int = 2


class ConfigError(UserError, ValueError):
    """A config that cannot be used; the message says which key, which value and the fix."""


class CliError(UserError, ValueError):
    """A bad command line; the message says what to type instead."""


class CheckpointError(UserError, RuntimeError):
    """A checkpoint that cannot be read or written; the message names the file."""


class RunDirError(UserError, RuntimeError):
    """A run folder that cannot be claimed, found, resumed or read; the message says why."""


class OutputError(UserError, RuntimeError):
    """An output (a report folder) that cannot be written; the message names it and why."""


class TrainingDiverged(UserError, RuntimeError):
    """A non-finite loss, parameter or reward stopped the run at its last good checkpoint."""


class ActionError(UserError, ValueError):
    """An action no env face accepts; the message names the face, the value and what is expected.

    Not integers, the wrong shape, out of range, or a masked move in strict mode.
    """


class EpisodeEndedError(UserError, RuntimeError):
    """A step of an env copy whose episode has ended and was not reset; the message says how."""


def check_unique_keys(args: Sequence[str]) -> None:
    """Refuse a command line that gives one key twice (``seed=0 seed=1``).

    The one rule of every program and the sweep, for config keys and the programs' own keys
    (``config=``, ``out=``, ...) alike; ``logger=NAME`` counts as ``logger.backend``, and a
    Hydra-style prefix (``+``, ``++``) is ignored.

    Args:
        args: ``key=value`` strings (others are skipped).

    Raises:
        CliError: Naming the key and both values.
    """
    seen: dict[str, str] = {}
    for arg in args:
        key, sep, value = arg.lstrip("+").partition("=")
        if not sep:
            continue
        canonical = "logger.backend" if key == "logger" else key
        if canonical in seen:
            raise CliError(
                f"{key}= given twice ({seen[canonical]!r} and {value!r}): give each key once"
            )
        seen[canonical] = value


def parse_bool(key: str, value: str) -> bool:
    """A ``key=true`` / ``key=false`` command-line value (any case) as a bool.

    The one rule every program and the sweep apply.

    Raises:
        CliError: Naming the key, the value and the fix, for anything else.
    """
    lowered = value.strip().lower()
    if lowered not in ("true", "false"):
        raise CliError(f"{key}={value!r}: give {key}=true or {key}=false")
    return lowered == "true"
