"""Shell tab completion for ``train.py``: presets, learners, launchers and every config key.

``python train.py --shell-completion bash`` prints a bash script; ``eval`` it (or save it as
a file that ``~/.bashrc`` sources) and TAB completes ``config=``, ``agent=``,
``hydra/launcher=`` and dotted keys (``agents.central_q.alpha=``, ...) after ``train.py``,
``python train.py`` and ``deepnoma-train``. The candidates are written into the script, so a
TAB starts no Python; print the script again after registering a plugin's learner or preset.
"""

from __future__ import annotations

import shlex
from collections.abc import Iterator

from pydantic import BaseModel

from deepnoma.errors import CliError

__all__ = ["SHELLS", "bash_script", "completion_words", "config_keys", "shell_completion"]

SHELLS = ("bash",)
"""Shells ``--shell-completion`` writes a script for."""

PROGRAMS = ("train.py", "deepnoma-train")
"""The command names the script completes (``python train.py`` too)."""

_SELECTORS = ("resume=", "run_dir=", "reuse=true", "runs=")
_HYDRA = (
    "-m",
    "--multirun",
    "--cfg",
    "--help",
    "hydra.sweep.dir=",
    "hydra.launcher.n_jobs=",
    "hydra.sweeper.n_trials=",
)


def _walk(model: type[BaseModel], prefix: str) -> Iterator[str]:
    from deepnoma.config.loader import _keys, _sub_model
    from deepnoma.scenario.registry import CHANNEL_MODELS, USER_MODELS

    # A section chosen by its ``model`` key takes the keys of every registered model.
    by_model = {"scenario.users": USER_MODELS, "scenario.channel": CHANNEL_MODELS}
    for name, annotation in _keys(model).items():
        key = f"{prefix}{name}"
        yield f"{key}="  # a leaf, or a whole section: scenario.users={model: moving, ...}
        registry = by_model.get(key)
        subs = [registry.get(n) for n in registry.names()] if registry else [_sub_model(annotation)]
        for sub in subs:
            if sub is not None:
                yield from _walk(sub, f"{key}.")


def config_keys() -> list[str]:
    """Every dotted config key as ``key=`` (sections too; the learners' from the registry)."""
    from deepnoma.config import Config

    return sorted(set(_walk(Config, "")))


def completion_words() -> list[str]:
    """Everything TAB may offer after ``train.py``: choices with their values, then keys."""
    from deepnoma.agents import AGENTS
    from deepnoma.config.loader import available_presets

    words = [f"config={p}" for p in available_presets()]
    words += [f"agent={a}" for a in sorted(AGENTS)]
    words += [f"hydra/launcher={name}" for name in _launchers()]
    words += ["hydra/sweeper=basic", "hydra/sweeper=optuna", "--cfg job"]
    words += [w for w in _HYDRA if w != "--cfg"] + list(_SELECTORS)
    return words + config_keys()


def _launchers() -> list[str]:
    from importlib.resources import files

    ours = files("deepnoma.hydra_conf").joinpath("hydra", "launcher")
    names = {"basic", "joblib", "submitit_local", "submitit_slurm", "ray"}
    names |= {p.name.removesuffix(".yaml") for p in ours.iterdir() if p.name.endswith(".yaml")}
    return sorted(names)


def bash_script() -> str:
    """A bash completion script for ``PROGRAMS`` with ``completion_words()`` built in."""
    words = " ".join(shlex.quote(w) for w in completion_words() if " " not in w)
    progs = " ".join(PROGRAMS)
    return f"""# deepnoma tab completion (bash); from: python train.py --shell-completion bash
_deepnoma_train_words={shlex.quote(words)}
_deepnoma_train() {{
    local cur=${{COMP_WORDS[COMP_CWORD]}} first=${{COMP_WORDS[0]##*/}}
    if [[ $first == python* ]]; then
        # python train.py ...: complete our words only when the script is train.py.
        if [[ $COMP_CWORD -lt 2 || ${{COMP_WORDS[1]##*/}} != train.py ]]; then
            COMPREPLY=($(compgen -f -- "$cur"))
            return
        fi
    fi
    # bash splits words at '=' (COMP_WORDBREAKS); put the key back before matching.
    local word=$cur prev=${{COMP_WORDS[COMP_CWORD-1]}}
    if [[ $cur == "=" || $prev == "=" ]]; then
        local key=${{COMP_WORDS[COMP_CWORD-2]}}
        [[ $cur == "=" ]] && key=$prev && cur=""
        word="$key=$cur"
        COMPREPLY=($(compgen -W "$_deepnoma_train_words" -- "$word"))
        COMPREPLY=("${{COMPREPLY[@]#"$key="}}")
    else
        COMPREPLY=($(compgen -W "$_deepnoma_train_words" -- "$word"))
    fi
    [[ ${{#COMPREPLY[@]}} -eq 1 && ${{COMPREPLY[0]}} == *= ]] && compopt -o nospace
}}
complete -o default -F _deepnoma_train {progs} python python3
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
