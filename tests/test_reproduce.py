"""reproduce.py's plan: which runs it stacks into one job, and how many jobs run at once."""

from pathlib import Path

import pytest

from deepnoma.commands import reproduce
from deepnoma.commands.reproduce import plan_jobs


@pytest.mark.parametrize(
    ("learners", "seeds", "cores", "local", "stack", "expected"),
    [
        (3, 5, 2, True, "auto", (True, 3)),  # the README's machine: 3 stacks share 2 cores
        (2, 5, 2, True, "auto", (True, None)),  # one stack per core
        (1, 5, 2, True, "auto", (False, None)),  # one stack would leave a core idle
        (3, 1, 2, True, "auto", (False, None)),  # no more than two runs per core
        (3, 5, 16, True, "auto", (False, None)),  # every run on a core of its own
        (3, 5, 2, False, "auto", (False, None)),  # SLURM, Ray: the jobs do not share cores
        (3, 5, 16, True, "true", (True, None)),
        (3, 5, 2, True, "false", (False, None)),
    ],
)
def test_plan_jobs(learners, seeds, cores, local, stack, expected):
    assert plan_jobs(learners, seeds, cores, local, stack) == expected


def _sweep_args(monkeypatch, cores: int, *argv: str) -> list[str]:
    """The overrides reproduce.main hands the sweep (which reports a failed job and stops)."""
    seen: list[str] = []

    def fake_sweep(args, sweep_dir, on_launch=None):
        seen.extend(args)
        return Path(sweep_dir), [{"status": "failed", "job": 0, "overrides": "", "error": ""}]

    monkeypatch.setattr("deepnoma.sweep.sweep", fake_sweep)  # what reproduce.main calls
    monkeypatch.setattr(reproduce.os, "cpu_count", lambda: cores)
    assert reproduce.main(list(argv)) == 2
    return seen


def test_the_sweep_reproduce_launches(monkeypatch, tmp_path):
    runs = f"runs={tmp_path}"
    two = _sweep_args(monkeypatch, 2, runs)
    assert {"seed=range(5)", "stack_seeds=true", "hydra.launcher.n_jobs=3", "reuse=true"} <= set(
        two
    )
    many = _sweep_args(monkeypatch, 16, runs)
    assert "seed=range(5)" in many and not any("stack_seeds" in a for a in many)
    # runtime.jobs given: the stacks run that many at once, as asked.
    given = _sweep_args(monkeypatch, 2, runs, "runtime.jobs=2")
    assert "stack_seeds=true" in given and not any("n_jobs" in a for a in given)
    slurm = _sweep_args(monkeypatch, 2, runs, "hydra/launcher=submitit_slurm", "seeds=3")
    assert "seed=range(3)" in slurm and "stack_seeds=true" not in slurm


def test_reproduce_solves_the_baselines_of_its_first_run_during_the_training(monkeypatch):
    from deepnoma.config import load_config
    from deepnoma.sweep import _split, sweep_jobs

    started = []

    def fake_sweep(args, sweep_dir, on_launch=None):
        _, ours, _ = _split(args)
        on_launch(sweep_jobs(ours)[1])  # the validated jobs, as the real sweep passes them
        return Path(sweep_dir), [{"status": "failed", "job": 0, "overrides": "", "error": ""}]

    monkeypatch.setattr("deepnoma.sweep.sweep", fake_sweep)  # what reproduce.main calls
    monkeypatch.setattr(
        "deepnoma.evaluation.report.BaselinesAhead.start", lambda *key: started.append(key)
    )
    monkeypatch.setattr(reproduce.os, "cpu_count", lambda: 2)
    assert reproduce.main(["runs=unused", "eval.draws=16"]) == 2
    first = load_config("paper_2uav", ["agent=central_q", "eval.draws=16"])
    assert started == [(first.scenario, first.eval, first.agent_config.gamma)]


def test_reproduce_refuses_what_it_sets_itself():
    from deepnoma.cli import CliError

    for arg, match in (
        ("stack=maybe", "give one of auto, true, false"),
        ("train.seeds=2", "set by"),
    ):
        with pytest.raises(CliError, match=match):
            reproduce.main([arg])
