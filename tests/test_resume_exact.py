"""Resume is exact for every learner late in training, when greedy actions dominate.

Each run trains with epsilon at its floor for most of its budget (a short decay), so almost
every action is the learner's greedy choice: a stale greedy table, or any state a checkpoint
misses, shows up as a different move. A resumed copy of the run, from a mid-training
checkpoint, must then give

* the same checkpoint one batch after the resume (learner and env state, bit for bit: the
  first batch's actions moved the UAVs, so a different move is a different env state);
* the same final learner state, tables and metrics;
* the same TensorBoard scalars (the ``perf/`` rates aside: wall-clock).

for every registered learner, on two seeds, and for a stack of two seeds resumed together. A
prediction learner acts by a fixed policy throughout; the 20-slot batches of these runs end
with its episodes, and ``tests/test_prediction.py`` resumes its windows in mid-episode.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import pytest
import torch
from helpers import tb_scalars

from deepnoma.agents import AGENTS
from deepnoma.config import load_config
from deepnoma.config.schema import EpsilonSchedule
from deepnoma.training.checkpoint import load_checkpoint
from deepnoma.training.stacked import StackedTrainer
from deepnoma.training.trainer import Trainer

# 16 copies x 20 slots = 320 env steps a batch; epsilon reaches its floor after 10 batches,
# the run has 30, a checkpoint every 2 (all kept), and the copies resume from batch 16.
_BATCH = 16 * 20
_BATCHES = 30
_RESUME_AT = 16


def _config(agent: str, seed: int, seeds: int = 1, sequential: bool = False) -> Any:
    # A sequential run: one copy, 320 slots a batch, an update after each (compiled loop).
    layout = (
        [f"agents.{agent}.mode=sequential", "train.envs=1", "train.steps_per_batch=320"]
        if sequential
        else ["train.envs=16", "train.steps_per_batch=20"]
    )
    return load_config(
        "tiny_2uav",
        [
            f"agent={agent}",
            f"seed={seed}",
            f"train.seeds={seeds}",
            *layout,
            f"train.total_frames={_BATCH * _BATCHES}",
            "train.checkpoint_every=2",
            "train.keep_checkpoints=100",
            "train.log_every=1",
            "train.eval_every=5",
            "train.progress=false",
            "eval.draws=8",
            *_epsilon_overrides(agent),
            *_deep_overrides(agent),
        ],
    )


def _epsilon_overrides(agent: str) -> list[str]:
    """Epsilon at its floor after 10 batches, for a learner with an epsilon schedule.

    A learner without one (a prediction learner) acts by a fixed policy from the start.
    """
    if not isinstance(getattr(AGENTS[agent].config_class(), "epsilon", None), EpsilonSchedule):
        return []
    return [f"agents.{agent}.epsilon.decay_frames={_BATCH * 10}"]


def _deep_overrides(agent: str) -> list[str]:
    """Deep learners learn from the first batches and take few gradient steps (a fast test)."""
    if agent not in ("dqn", "idqn", "vdn", "qmix"):
        return []
    return [
        f"agents.{agent}.learning_starts=640",
        f"agents.{agent}.batch_size=32",
        f"agents.{agent}.updates_per_batch=1",
    ]


def _same(a: Any, b: Any, path: str = "") -> None:
    """Assert two nested states are equal, tensors bit for bit."""
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and a.dtype == b.dtype and a.shape == b.shape, path
        assert torch.equal(a, b), path
    elif isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), (path, set(a) ^ set(b))
        for key in a:
            if key in ("wall_time", "progress_wall"):
                continue
            _same(a[key], b[key], f"{path}.{key}")
    elif isinstance(a, (list, tuple)):
        assert isinstance(b, (list, tuple)) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{path}[{i}]")
    else:
        assert a == b, (path, a, b)


def _checkpoint(run: Path, batches: int) -> dict[str, Any]:
    payload = load_checkpoint(run / "checkpoints" / f"step_{batches * _BATCH:015d}.pt")
    progress = dict(payload["progress"])
    progress.pop("wall_time")
    progress["evals"] = [e[:1] + e[2:] for e in progress["evals"]]  # wall times aside
    return {"agent": payload["agent"], "env": payload["env"], "progress": progress}


def _cut(source: Path, target: Path, keep_until: int) -> None:
    """A copy of a finished run as a crash after batch ``keep_until`` leaves it."""
    shutil.copytree(source, target)
    for name in ("metrics.json", "tables.pt", "curves.npz"):
        (target / name).unlink()
    for ckpt in (target / "checkpoints").glob("step_*.pt"):
        if int(ckpt.stem.removeprefix("step_")) > keep_until * _BATCH:
            ckpt.unlink()


def _tb(run: Path) -> dict[str, list[tuple[int, float]]]:
    return {tag: points for tag, points in tb_scalars(run).items() if not tag.startswith("perf/")}


def _check_resumed(full: Path, cut: Path) -> None:
    _same(_checkpoint(full, _RESUME_AT + 2), _checkpoint(cut, _RESUME_AT + 2))
    _same(_checkpoint(full, _BATCHES), _checkpoint(cut, _BATCHES))
    _same(torch.load(full / "tables.pt"), torch.load(cut / "tables.pt"))
    assert _tb(full) == _tb(cut)


def _cases() -> list[Any]:
    """Every learner on seed 0 and 1 (central_q, whose stale greedy table this caught, also on
    seed 2); the other learners' second seed in the slow suite."""
    cases = []
    for agent in sorted(AGENTS):
        seeds = (0, 1, 2) if agent == "central_q" else (0, 1)
        for seed in seeds:
            slow = seed > 0 and agent != "central_q"
            marks = [pytest.mark.slow] if slow else []
            cases.append(pytest.param(agent, seed, marks=marks, id=f"{agent}-{seed}"))
    return cases


@pytest.mark.parametrize(("agent", "seed"), _cases())
def test_a_late_resume_equals_the_uninterrupted_run(tmp_path, agent, seed):
    cfg = _config(agent, seed)
    full, cut = tmp_path / "full", tmp_path / "cut"
    Trainer(cfg, full).run()
    epsilon = _checkpoint(full, _RESUME_AT)["agent"]
    assert _floor_reached(epsilon, cfg)
    _cut(full, cut, _RESUME_AT)
    Trainer(cfg, cut).run(resume=True)
    _check_resumed(full, cut)


def _floor_reached(state: dict[str, Any], cfg: Any) -> bool:
    """Whether the checkpoint was written with epsilon at its floor (or a fixed policy)."""
    if not isinstance(getattr(cfg.agent_config, "epsilon", None), EpsilonSchedule):
        return True  # a fixed acting policy (a prediction learner): nothing to decay
    end = cfg.agent_config.epsilon.end
    if "epsilon" in state:
        return abs(state["epsilon"] - end) < 1e-9
    eps = state["explore"]["eps"]  # the deep learners' exploration module buffer
    return abs(float(eps) - end) < 1e-6


@pytest.mark.parametrize("agent", ["central_q", "decentral_q", "linear_sarsa", "dqn", "tdc"])
def test_a_late_resume_of_a_stack_equals_the_uninterrupted_stack(tmp_path, agent):
    cfg = _config(agent, 0, seeds=2)
    full = [tmp_path / "full" / f"s{k}" for k in range(2)]
    cut = [tmp_path / "cut" / f"s{k}" for k in range(2)]
    StackedTrainer(cfg, full).run()
    for f, c in zip(full, cut, strict=True):
        _cut(f, c, _RESUME_AT)
    StackedTrainer(cfg, cut, resume=[True, True]).run()
    for f, c in zip(full, cut, strict=True):
        _check_resumed(f, c)


@pytest.mark.parametrize("agent", ["central_q", "decentral_q"])
def test_a_late_resume_of_a_sequential_run_equals_the_uninterrupted_run(tmp_path, agent):
    # The compiled sequential loop: its state is the learner's and the env's, in place.
    cfg = _config(agent, 0, sequential=True)
    full, cut = tmp_path / "full", tmp_path / "cut"
    Trainer(cfg, full).run()
    _cut(full, cut, _RESUME_AT)
    Trainer(cfg, cut).run(resume=True)
    _check_resumed(full, cut)


def test_a_late_resume_of_a_sequential_stack_equals_the_uninterrupted_stack(tmp_path):
    cfg = _config("decentral_q", 0, seeds=2, sequential=True)
    full = [tmp_path / "full" / f"s{k}" for k in range(2)]
    cut = [tmp_path / "cut" / f"s{k}" for k in range(2)]
    StackedTrainer(cfg, full).run()
    for f, c in zip(full, cut, strict=True):
        _cut(f, c, _RESUME_AT)
    StackedTrainer(cfg, cut, resume=[True, True]).run()
    for f, c in zip(full, cut, strict=True):
        _check_resumed(f, c)
