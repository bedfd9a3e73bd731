"""The paper's algorithm step for step: batches of T slots, the learner updated after each slot.

A sequential run (``agents.<name>.mode=sequential``, one env copy per member) learns after every
env step, as the paper's algorithm does (sections II-A and III, steps 2.c.i-vii). Its batches
are only the unit of the trainer's bookkeeping (logs, tests, checkpoints): each holds T =
``train.steps_per_batch`` slots of every copy, and between two slots the learner has updated
and the schedules (epsilon) have moved one env step on.

``SequentialLoop`` is the loop in torch, for any learner with a sequential mode: per slot, the
exploring policy, one env step (``UavNomaEnv.step_and_maybe_reset``) and one update. A learner
may offer the same loop compiled (``Agent.compiled_loop``: the tabular learners through
``deepnoma.compiled``), which ``sequential_loop`` takes when the scenario allows it; the two
draw the same random numbers and end in the same tables, bit for bit on CPU
(``tests/test_compiled.py``).
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase

from deepnoma.agents import Agent
from deepnoma.envs import UavNomaEnv

__all__ = ["SequentialLoop", "sequential_loop"]


def _mean_metrics(steps: list[list[dict[str, float]]]) -> list[dict[str, float]]:
    """Each member's metrics averaged over the slots of a batch."""
    out = []
    for member in zip(*steps, strict=True):
        keys = member[0].keys()
        out.append({key: sum(m[key] for m in member) / len(member) for key in keys})
    return out


class SequentialLoop:
    """Batches ``[K, T]`` of a K-copy env (one copy per member), an update after every slot.

    Iterating yields batches; ``metrics`` then holds each member's metrics of the last batch
    (averaged over its T updates). Like the trainer's collector, building it probes the
    policy once and puts the exploration generators back, and ``reset`` starts from the env's
    state (a restored env continues its episodes).

    Args:
        env: The training env, one copy per member of ``agent``.
        agent: A learner in sequential mode.
        steps: T, slots per batch.
        frames: Env steps each member has taken so far (the schedules' position).
    """

    learns = True
    """The loop updates the learner itself: the trainer takes ``metrics`` instead."""

    def __init__(self, env: UavNomaEnv, agent: Agent, steps: int, frames: int = 0) -> None:
        self.env, self.agent, self.steps, self.frames = env, agent, steps, frames
        self.metrics: list[dict[str, float]] = []
        before = [g.get_state() for g in agent.generators()]
        self._td = env.reset()
        agent.policy(self._td.clone())  # what a collector's probe does (and then undoes)
        for generator, state in zip(agent.generators(), before, strict=True):
            generator.set_state(state)

    def reset(self) -> None:
        """Start from the env's current state (after a restore: its restored episodes)."""
        self._td = self.env.reset()

    def __iter__(self) -> SequentialLoop:
        return self

    def __next__(self) -> TensorDictBase:
        slots, metrics = [], []
        td = self._td
        for _ in range(self.steps):
            self.agent.set_progress(self.frames)
            td = self.agent.policy(td)
            td, nxt = self.env.step_and_maybe_reset(td)
            step = td.unsqueeze(1)  # [K, 1]: one slot of every copy
            metrics.append(self.agent.update(step))
            slots.append(step)
            self.frames += 1
            td = nxt
        self._td = td
        self.metrics = _mean_metrics(metrics)
        # torch.cat dispatches TensorDicts to tensordict (__torch_function__); its stubs know
        # tensors only.
        return torch.cat(slots, dim=1)  # type: ignore[arg-type, return-value]

    def shutdown(self) -> None:
        """Nothing to release (the collector's interface)."""


def sequential_loop(env: UavNomaEnv, agent: Agent, steps: int, frames: int = 0) -> Any:
    """The loop a sequential run collects with: the learner's compiled one, or the torch one.

    Args:
        env: The training env (one copy per member).
        agent: The learner, in sequential mode.
        steps: T, slots per batch.
        frames: Env steps each member has taken so far.
    """
    compiled = getattr(agent, "compiled_loop", None)
    if compiled is not None:
        loop = compiled(env, steps, frames)
        if loop is not None:
            return loop
    return SequentialLoop(env, agent, steps, frames)
