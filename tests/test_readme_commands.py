"""Every ``python train.py`` command of the README and the docs gives valid configs, as written.

Each command of a bash block of ``README.md`` and ``docs/**/*.md`` is parsed the way
``train.py`` parses it, and every config it would train (each job of a sweep) goes through the
strict loader and the learners' own checks, in process and without training: a renamed key, a
preset or learner that no longer exists, or a sweep value the loader refuses makes this fail
before a reader meets it. The commands train for long, so they are checked, not run; the
docs' Python blocks run in ``tests/test_docs.py``.
"""

import re
import shlex
from pathlib import Path

import pytest
import torch

from deepnoma.agents import trainability_problems
from deepnoma.cli import split_args
from deepnoma.config import DEFAULT_PRESET, check_learner_overrides, load_config
from deepnoma.sweep import _split, is_multirun, sweep_jobs

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]


def _commands() -> list[str]:
    """The ``python train.py`` command lines of the pages' bash blocks (continuations joined)."""
    text = "\n".join(page.read_text() for page in PAGES)
    found = []
    for block in re.findall(r"```bash\n(.*?)```", text, re.S):
        variables: dict[str, str] = {}  # NAME="..." lines of the block, as the shell expands them
        for line in block.replace("\\\n", " ").splitlines():
            line = line.split(" # ", 1)[0].strip()
            assignment = re.fullmatch(r'([A-Z_][A-Z0-9_]*)="([^"$]*)"', line)
            if assignment:
                variables[assignment[1]] = " ".join(assignment[2].split())
                continue
            for name, value in variables.items():
                line = re.sub(rf"\${name}\b", value, line)
            # Other substitutions aside, and plugin commands (tests/test_plugins.py runs them).
            if line.startswith("python train.py") and "$" not in line:
                found.append(line)
    return found


COMMANDS = _commands()


def test_the_readme_and_the_docs_have_train_commands():
    assert len(COMMANDS) >= 30


@pytest.mark.parametrize("command", COMMANDS)
def test_a_readme_train_command_gives_valid_configs(command):
    argv = shlex.split(command)[2:]  # after "python train.py"
    if not torch.cuda.is_available():  # the rest of a GPU command is still checked
        argv = [a.replace("runtime.device=cuda", "runtime.device=cpu") for a in argv]
    if is_multirun(argv):
        _, ours, flags = _split(argv)
        assert not flags, flags
        ours, jobs = sweep_jobs(ours)  # raises ConfigError naming the bad job
        assert jobs
        check_learner_overrides([job.cfg.agent for job in jobs], ours)
        return
    if argv[:2] == ["--cfg", "job"]:
        argv = argv[2:]
    selected, overrides, positional = split_args(argv, ("config", "resume", "run_dir", "reuse"))
    assert not positional, positional
    if "resume" in selected:
        return  # names a run folder of the reader's
    cfg = load_config(selected.get("config", DEFAULT_PRESET), overrides)
    check_learner_overrides([cfg.agent], overrides)
    assert trainability_problems(cfg) == []
