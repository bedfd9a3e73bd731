"""Shell tab completion for ``train.py``, ``evaluate.py`` and ``reproduce.py``.

``python train.py --shell-completion bash`` prints a bash script; ``eval`` it (or save it as
a file that ``~/.bashrc`` sources) and TAB completes, after ``train.py`` (and ``python
train.py``, ``deepnoma-train``): presets (``config=``), learners (``agent=``), launchers and
sweepers, every config key (``agents.central_q.alpha=``, ...), the values of every key with a
fixed set of them (``logger=csv``, ``train.env_seeding=per_copy``, ``scenario.hover=true``)
and the options; after ``evaluate.py``: run folders, ``out=``, ``formats=`` (a comma list),
``animation=`` and the ``eval.*`` keys; after ``reproduce.py``: ``seeds=``, ``learners=`` (a
comma list of learners), ``stack=``, ``formats=``, ``runs=`` and the config keys.

The candidates are written into the script, so a TAB starts no Python; print the script
again after registering a plugin's learner or preset. ``python`` and ``python3`` keep the
completion they had (bash-completion's, which completes ``python -m deepnoma.<TAB>``): the
script wraps it and answers only when the word after ``python`` is one of the three programs.
"""

from __future__ import annotations

import shlex
import typing
from collections.abc import Iterator
from typing import Any, Literal

from pydantic import BaseModel

from deepnoma.errors import CliError

__all__ = [
    "PROGRAMS",
    "SHELLS",
    "bash_script",
    "completion_words",
    "config_keys",
    "config_values",
    "evaluate_words",
    "model_keys",
    "reproduce_words",
    "shell_completion",
]

SHELLS = ("bash",)
"""Shells ``--shell-completion`` writes a script for."""

PROGRAMS = {
    "train": ("train.py", "deepnoma-train"),
    "evaluate": ("evaluate.py", "deepnoma-evaluate"),
    "reproduce": ("reproduce.py", "deepnoma-reproduce"),
}
"""The command names the script completes, by program (``python <name>.py`` too)."""

_SELECTORS = ("resume=", "run_dir=", "reuse=true", "reuse=false", "runs=", "stack_seeds=true")
_TRAIN_OPTIONS = (
    "-m",
    "--multirun",
    "--cfg",
    "--package",
    "--resolve",
    "--info",
    "--hydra-help",
    "--config-name",
    "--help",
    "--version",
    "hydra.run.dir=",
    "hydra.sweep.dir=",
    "hydra.launcher.n_jobs=",
    "hydra.sweeper.n_trials=",
)
# Words after an option that takes a value (bash sees them as the next word).
_OPTION_VALUES = {
    "--cfg": ("job", "hydra", "all"),
    "-c": ("job", "hydra", "all"),
    "--info": ("all", "config", "defaults", "defaults-tree", "plugins", "searchpath"),
    "-i": ("all", "config", "defaults", "defaults-tree", "plugins", "searchpath"),
    "--shell-completion": ("bash",),
}
_FORMATS = ("png", "pdf", "svg")


def _types(annotation: Any) -> Iterator[Any]:
    """``annotation`` and every type inside it (``Optional``, ``list``, ``Annotated``, ...)."""
    yield annotation
    for arg in typing.get_args(annotation):
        yield from _types(arg)


def _nested_model(annotation: Any) -> type[BaseModel] | None:
    subs = [t for t in _types(annotation) if isinstance(t, type)]
    return next((t for t in subs if issubclass(t, BaseModel)), None)


def _choices(annotation: Any) -> list[str]:
    """The values a key may take when they are a fixed set: its ``Literal``s, or a bool's."""
    values: list[str] = []
    for t in _types(annotation):
        if typing.get_origin(t) is Literal:
            values += [str(v).lower() if isinstance(v, bool) else str(v) for v in t.__args__]
        elif t is bool:
            values += ["true", "false"]
    return list(dict.fromkeys(values))


def model_keys(model: type[BaseModel]) -> list[str]:
    """The keys of a config section, a nested section as ``name.{a,b}`` (no torch needed).

    Args:
        model: A pydantic config class (e.g. a learner's ``config_class``).

    Returns:
        Its keys in declaration order, e.g. ``["alpha", "epsilon.{start,end}", ...]``.
    """
    keys = []
    for name, field in model.model_fields.items():
        sub = _nested_model(field.annotation)
        keys.append(f"{name}.{{{','.join(model_keys(sub))}}}" if sub is not None else name)
    return keys


def _walk(model: type[BaseModel], prefix: str) -> Iterator[tuple[str, list[str]]]:
    """Every key under ``model`` (as ``prefix.key``) with its fixed values (or none)."""
    from deepnoma.config.loader import _keys, _sub_model
    from deepnoma.scenario.registry import CHANNEL_MODELS, USER_MODELS

    # A section chosen by its ``model`` key takes the keys of every registered model.
    by_model = {"scenario.users": USER_MODELS, "scenario.channel": CHANNEL_MODELS}
    for name, annotation in _keys(model).items():
        key = f"{prefix}{name}"
        registry = by_model.get(key)
        subs = [registry.get(n) for n in registry.names()] if registry else [_sub_model(annotation)]
        # A leaf, or a whole section: scenario.users={model: moving, ...}
        yield key, [] if subs != [None] else _choices(annotation)
        for sub in subs:
            if sub is not None:
                yield from _walk(sub, f"{key}.")


def _config_tree() -> dict[str, list[str]]:
    from deepnoma.config import Config

    tree: dict[str, list[str]] = {}
    for key, values in _walk(Config, ""):
        tree[key] = list(dict.fromkeys([*tree.get(key, []), *values]))
    return tree


def config_keys() -> list[str]:
    """Every dotted config key as ``key=`` (sections too; the learners' from the registry)."""
    return sorted(f"{key}=" for key in _config_tree())


def config_values() -> list[str]:
    """``key=value`` for every key with a fixed set of values (``Literal`` keys, bools).

    ``agent=`` takes the registered learners, and ``logger=`` (short for ``logger.backend=``)
    the backends.
    """
    from deepnoma.config.sections import agent_names

    words = []
    for key, values in _config_tree().items():
        words += [f"{key}={v}" for v in values]
        if key == "logger.backend":
            words += [f"logger={v}" for v in values]
    words += [f"agent={a}" for a in sorted(agent_names())]
    return sorted(set(words))


def completion_words() -> list[str]:
    """Everything TAB may offer after ``train.py``: choices, options, keys and their values."""
    from deepnoma.config.presets import available_presets

    words = [f"config={p}" for p in available_presets()]
    words += [f"hydra/launcher={name}" for name in _launchers()]
    words += ["hydra/sweeper=basic", "hydra/sweeper=optuna"]
    words += [*_TRAIN_OPTIONS, *_SELECTORS]
    return words + config_values() + config_keys()


def evaluate_words() -> list[str]:
    """What TAB may offer after ``evaluate.py`` (run folders are completed as folders)."""
    from deepnoma.config.schema import EvalConfig

    words = ["out=", "formats=", *(f"formats={f}" for f in _FORMATS)]
    words += ["animation=true", "animation=false", "--help", "--version"]
    for key, values in _walk(EvalConfig, "eval."):
        words += [f"{key}=", *(f"{key}={v}" for v in values)]
    return words


def reproduce_words() -> list[str]:
    """What TAB may offer after ``reproduce.py``: its own keys and the training overrides."""
    from deepnoma.config.sections import agent_names

    words = ["seeds=", "out=", "runs=", "formats=", *(f"formats={f}" for f in _FORMATS)]
    words += ["learners=", *(f"learners={a}" for a in sorted(agent_names()))]
    words += ["stack=auto", "stack=true", "stack=false", "--help", "--version"]
    words += [f"hydra/launcher={name}" for name in _launchers()]
    fixed = ("config=", "agent=", "seed=", "reuse=", "train.seeds=")
    words += [w for w in config_values() + config_keys() if not w.startswith(fixed)]
    return words


def _launchers() -> list[str]:
    from importlib.resources import files

    ours = files("deepnoma.hydra_conf").joinpath("hydra").joinpath("launcher")
    names = {"basic", "joblib", "submitit_local", "submitit_slurm", "ray"}
    names |= {p.name.removesuffix(".yaml") for p in ours.iterdir() if p.name.endswith(".yaml")}
    return sorted(names)


def _quoted(words: list[str]) -> str:
    """The words as one shell word; every ``key=value`` brings its ``key=`` (a bare word's)."""
    keys = [w.split("=", 1)[0] + "=" for w in words if "=" in w and not w.endswith("=")]
    return shlex.quote(" ".join(w for w in dict.fromkeys([*words, *keys]) if " " not in w))


def bash_script() -> str:
    """A bash completion script for ``PROGRAMS`` with their candidates built in."""
    lists = {
        "train": completion_words(),
        "evaluate": evaluate_words(),
        "reproduce": reproduce_words(),
    }
    option_values = "\n".join(
        f'        {flag}) COMPREPLY=($(compgen -W {shlex.quote(" ".join(values))} -- "$cur"));'
        " return ;;"
        for flag, values in _OPTION_VALUES.items()
    )
    names = {prog: " ".join(cmds) for prog, cmds in PROGRAMS.items()}
    return f"""# deepnoma tab completion (bash); from: python train.py --shell-completion bash
_deepnoma_words_train={_quoted(lists["train"])}
_deepnoma_words_evaluate={_quoted(lists["evaluate"])}
_deepnoma_words_reproduce={_quoted(lists["reproduce"])}

# _deepnoma_complete PROGRAM FIRST: COMPREPLY for the word under the cursor; FIRST is the
# index of the program's first argument in COMP_WORDS.
_deepnoma_complete() {{
    local prog=$1 first=$2 cur=${{COMP_WORDS[COMP_CWORD]}} prev=""
    local words_var=_deepnoma_words_$prog
    local words=${{!words_var}}
    (( COMP_CWORD > first )) && prev=${{COMP_WORDS[COMP_CWORD-1]}}
    if [[ $prog == train ]]; then
        case $prev in
{option_values}
        esac
    fi
    # bash splits words at '=' (COMP_WORDBREAKS); put the key back before matching.
    local key="" value=$cur
    if [[ $cur == "=" ]]; then
        key=$prev value=""
    elif [[ $prev == "=" ]] && (( COMP_CWORD - 2 >= first )); then
        key=${{COMP_WORDS[COMP_CWORD-2]}}
    fi
    if [[ -n $key ]]; then
        # A comma list (learners=a,b, formats=png,pdf): complete its last item.
        local head=""
        if [[ $key == learners || $key == formats ]] && [[ $value == *,* ]]; then
            head=${{value%,*}}, value=${{value##*,}}
        fi
        COMPREPLY=($(compgen -W "$words" -- "$key=$value"))
        COMPREPLY=("${{COMPREPLY[@]/#"$key="/$head}}")
        if [[ ${{#COMPREPLY[@]}} -eq 0 ]]; then
            COMPREPLY=($(compgen -f -- "$value"))  # a path: run_dir=, out=, config=my.yaml
            [[ -n $head ]] && COMPREPLY=()
        fi
        return
    fi
    # A bare word: the keys (key=), the options and the positional words, not the values.
    local word
    COMPREPLY=()
    for word in $(compgen -W "$words" -- "$cur"); do
        [[ $word == *= || $word != *=* ]] && COMPREPLY+=("$word")
    done
    if [[ $prog == evaluate && $cur != *=* ]]; then
        COMPREPLY+=($(compgen -d -- "$cur"))  # run folders
        compopt -o filenames 2>/dev/null
    fi
    [[ ${{#COMPREPLY[@]}} -eq 1 && ${{COMPREPLY[0]}} == *= ]] && compopt -o nospace 2>/dev/null
}}

_deepnoma_train() {{ _deepnoma_complete train 1; }}
_deepnoma_evaluate() {{ _deepnoma_complete evaluate 1; }}
_deepnoma_reproduce() {{ _deepnoma_complete reproduce 1; }}
complete -o default -F _deepnoma_train {names["train"]}
complete -o default -F _deepnoma_evaluate {names["evaluate"]}
complete -o default -F _deepnoma_reproduce {names["reproduce"]}

# python train.py ...: answer for the three programs only, and hand everything else (python
# -m deepnoma.<TAB>, other scripts) to the completion python had before this script.
_deepnoma_python() {{
    local script=""
    (( COMP_CWORD > 1 )) && script=${{COMP_WORDS[1]##*/}}
    case $script in
        train.py) _deepnoma_complete train 2; return ;;
        evaluate.py) _deepnoma_complete evaluate 2; return ;;
        reproduce.py) _deepnoma_complete reproduce 2; return ;;
    esac
    local cmd=${{1##*/}}
    local previous_var=_deepnoma_previous_${{cmd//[^a-zA-Z0-9_]/_}}
    local previous=${{!previous_var}}
    if [[ -n $previous ]]; then
        "$previous" "$@"
    else
        COMPREPLY=($(compgen -f -- "${{COMP_WORDS[COMP_CWORD]}}"))
    fi
}}
_deepnoma_wrap_python() {{
    local cmd=$1 spec function
    spec=$(complete -p "$cmd" 2>/dev/null)
    if [[ -z $spec ]]; then  # bash-completion loads a command's completion on first use
        if declare -F _comp_load >/dev/null; then _comp_load -- "$cmd"
        elif declare -F __load_completion >/dev/null; then __load_completion "$cmd"
        elif declare -F _completion_loader >/dev/null; then _completion_loader "$cmd"
        fi
        spec=$(complete -p "$cmd" 2>/dev/null)
    fi
    [[ $spec == *_deepnoma_python* ]] && return  # wrapped already
    if [[ $spec =~ -F\\ ([^ ]+) ]]; then
        function=${{BASH_REMATCH[1]}}
        printf -v "_deepnoma_previous_${{cmd//[^a-zA-Z0-9_]/_}}" %s "$function"
        eval "${{spec/"-F $function"/-F _deepnoma_python}}"
    elif [[ -z $spec ]]; then
        complete -o default -F _deepnoma_python "$cmd"
    fi  # a completion without a function (complete -W ...) is left alone
}} 2>/dev/null
_deepnoma_wrap_python python
_deepnoma_wrap_python python3
"""


def shell_completion(argv: list[str]) -> str:
    """The script ``--shell-completion SHELL`` prints (``argv``: the words after the option).

    Raises:
        CliError: For a missing or unsupported shell, or words after it.
    """
    shell = argv[0] if argv else ""
    if shell not in SHELLS:
        raise CliError(
            f"--shell-completion {shell or '(no shell)'}: supported shells are "
            f'{", ".join(SHELLS)}; use: eval "$(python train.py --shell-completion bash)"'
        )
    if len(argv) > 1:
        raise CliError(
            f"--shell-completion {shell} takes nothing after the shell, got {argv[1]!r}; use: "
            'eval "$(python train.py --shell-completion bash)"'
        )
    return bash_script()
