"""Centralized semi-gradient Q-learning with linear joint-action values: the deadly triad.

Off-policy control with function approximation (Sutton & Barto 10.1's features, 11.1's
off-policy setting): the behaviour is epsilon-greedy, the target the greedy policy, and the
update bootstraps from ``max_a q(s', a)``. Function approximation, bootstrapping and off-policy
training together are the book's "deadly triad" (11.3): unlike Sarsa on-policy, nothing
guarantees that the linear iterate converges. ``docs/approximation.md`` measures what happens on
the NOMA world.
"""

from __future__ import annotations

from typing import Any, ClassVar

import torch
from pydantic import BaseModel
from tensordict import TensorDictBase

from deepnoma.actions import joint_actions
from deepnoma.agents.linear_common import LinearJointLearner
from deepnoma.agents.q_table import member_time_major
from deepnoma.approx.rules import td_error
from deepnoma.config.schema import LinearQConfig

__all__ = ["LinearQLearning", "transitions"]


def transitions(learner: LinearJointLearner, batch: TensorDictBase) -> dict[str, torch.Tensor]:
    """A ``[K * B, T]`` batch's transitions in sequential order, member-major (``[M]`` rows).

    Slot by slot and copy by copy within each member (``member_time_major``): the order a
    sequential learner sees them in.

    Returns:
        ``cells``, ``next_cells`` ``[M, N]``; ``action`` ``[M]`` joint actions; ``reward``
        ``[M]`` float64 (eq. 7); ``next_mask`` ``[M, N, A]``; ``cont`` ``[M]`` float64 (0 where
        ``S'`` is terminal); ``member`` ``[M]``.
    """
    k = learner.n_members
    nxt = batch.get("next")
    b, t = batch.shape[0] // k, batch.shape[1]
    member = learner._members.repeat_interleave(b).unsqueeze(-1).expand(-1, t).contiguous()
    parts = {
        "cells": batch.get(("agents", "info", "cell_index")),
        "action": joint_actions(batch.get(("agents", "action")), learner.n_actions),
        "reward": nxt.get("reward")[..., 0].to(torch.float64),
        "next_cells": nxt.get(("agents", "info", "cell_index")),
        "next_mask": nxt.get(("agents", "action_mask")),
        "cont": (~nxt.get("terminated")[..., 0]).to(torch.float64),
        "member": member,
    }
    return {key: member_time_major(v, k).flatten(0, 1) for key, v in parts.items()}


def member_metrics(
    learner: LinearJointLearner, delta: torch.Tensor, member: torch.Tensor
) -> list[dict[str, float]]:
    """Each member's mean ``|delta|`` of a step and its largest ``|w|`` (divergence shows)."""
    out = []
    for i in range(learner.n_members):
        d = delta[member == i]
        out.append(
            {
                "td_error_abs": d.abs().mean().item() if d.numel() else 0.0,
                "weight_abs_max": float(learner.w[i].abs().max()),
            }
        )
    return out


class LinearQLearning(LinearJointLearner):
    """Semi-gradient Q-learning, linear in the joint action's features (Sutton & Barto 11.1-11.3).

    The values, features, step size, batched step and exploration are
    ``LinearJointLearner``'s. With one UAV and one-hot features it is tabular Q-learning (plus a
    per-action bias).

    **Update** (``delta`` from the weights before the step):
    ``delta = R + gamma max_{a' allowed} q(S', a') - q(S, A)`` (``deepnoma.approx.rules.td_error``
    of that bootstrap; 0 at a terminal ``S'``, which the NOMA world never has) and
    ``W[k, A] += (alpha / n_active) * delta`` for every active ``k``: the rule of
    ``deepnoma.approx.rules.semi_gradient_q_learning`` with step ``alpha / n_active`` (tested
    equal to it). The target does not depend on the next action, so no transition waits for
    the next batch: at a truncation the update bootstraps from the state the episode was cut
    at, as everywhere.

    **Batched step.** One synchronous step per batch, over its transitions in sequential order
    (``member_time_major``); in sequential mode (``train.envs=1``) one per env step, the
    textbook algorithm.

    Args:
        cfg: Hyper-parameters.
        sim: The simulator the agent acts in (grid size, N, A).
        seeds: One exploration seed per member (an int: one member).
    """

    name: ClassVar[str] = "linear_q"
    label: ClassVar[str] = "Linear Q-learning"
    config_class: ClassVar[type[BaseModel]] = LinearQConfig

    def update(self, batch: TensorDictBase) -> list[dict[str, float]]:
        """One synchronous semi-gradient Q-learning step on every transition of the batch."""
        tr = transitions(self, batch)
        cfg, n = self.cfg, self.features.n_active
        member = tr["member"]
        best, _ = self._best(tr["next_cells"], tr["next_mask"], member)
        best = torch.where(tr["cont"] > 0, best, 0.0)  # a terminal S' may allow nothing
        active = self._flat(tr["cells"], tr["action"], member)  # [M, n]
        q = self._q_at(active)
        delta = td_error(tr["reward"], q, best, cfg.gamma, tr["cont"])
        flat = active.reshape(-1)
        self._apply(self.w, flat, (delta / n).repeat_interleave(n), cfg.alpha)
        self._count(member)
        self._changed()
        return member_metrics(self, delta, member)

    def state_dict(self, member: int = 0) -> dict[str, Any]:
        """Weights, counts, exploration generator, epsilon (nothing waits between batches)."""
        return self._common_state(member)

    def load_state_dict(self, state: dict[str, Any], member: int = 0) -> None:
        """Restore ``state_dict(member)`` into member ``member``."""
        self._load_common(state, member)

    def tables(self, member: int = 0) -> dict[str, torch.Tensor]:
        """``w`` ``[F, A^N]`` (rows: ``StateFeatures`` indices)."""
        return {"w": self.w[member]}
