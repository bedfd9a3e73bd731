"""Centralized Greedy-GQ with linear joint-action values (Maei et al. 2010): gradient-TD control.

Greedy-GQ (Maei, Szepesvari, Bhatnagar & Sutton, ICML 2010) is the control member of the
gradient-TD family of Sutton & Barto 11.7: off-policy, linear, with secondary weights that turn
the semi-gradient of Q-learning into a stochastic gradient of the projected Bellman error of the
greedy policy. Its step is Q-learning's plus a correction along the greedy next feature vector.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import torch
from pydantic import BaseModel
from tensordict import TensorDictBase

from deepnoma.agents.linear_common import LinearJointLearner
from deepnoma.agents.linear_q import member_metrics, transitions
from deepnoma.agents.tabular_ops import unique_counts
from deepnoma.approx.rules import td_error
from deepnoma.config.schema import GreedyGQConfig
from deepnoma.envs.simulator import NomaSimulator

__all__ = ["GreedyGQ"]


class GreedyGQ(LinearJointLearner):
    """Greedy-GQ(0), linear in the joint action's features (Maei et al. 2010).

    The values, features, step size, batched step and exploration are
    ``LinearJointLearner``'s; ``u [K, F, A^N]`` are the secondary weights, laid out as ``w``.

    **Update** (everything from the weights before the step), with ``phi = x(S, A)``, the greedy
    next action ``a* = argmax_{a' allowed} q(S', a')`` (ties to the lowest) and
    ``phi' = x(S', a*)``:

    * ``delta = R + gamma q(S', a*) - q(S, A)`` (``deepnoma.approx.rules.td_error``);
    * ``w += (alpha / n_active) (delta phi - gamma (u . phi) phi')``;
    * ``u += (beta / n_active) (delta - u . phi) phi``.

    That is ``deepnoma.approx.rules.greedy_gq`` with steps ``alpha / n_active`` and
    ``beta / n_active`` (tested equal to it): ``q(S, A)`` moves by ``alpha`` times the
    correction, and ``u . phi`` by ``beta`` times its own. Without the correction term it is
    ``linear_q``'s step. At a truncation it bootstraps from the state the episode was cut at;
    nothing waits between batches.

    **Batched step.** One synchronous step per batch, over its transitions in sequential order.
    A transition's two corrections of one weight (when ``phi`` and ``phi'`` share it: the bias
    of an action taken again, a cell kept) are added first, so that each weight receives one
    correction per transition, and then ``LinearJointLearner._apply`` combines the
    transitions; in sequential mode that is the textbook step.

    Args:
        cfg: Hyper-parameters.
        sim: The simulator the agent acts in (grid size, N, A).
        seeds: One exploration seed per member (an int: one member).
    """

    name: ClassVar[str] = "greedy_gq"
    label: ClassVar[str] = "Greedy-GQ"
    config_class: ClassVar[type[BaseModel]] = GreedyGQConfig

    def __init__(self, cfg: GreedyGQConfig, sim: NomaSimulator, seeds: int | Sequence[int]) -> None:
        super().__init__(cfg, sim, seeds)
        self.u = torch.zeros_like(self.w)

    def update(self, batch: TensorDictBase) -> list[dict[str, float]]:
        """One synchronous Greedy-GQ step on every transition of the batch."""
        tr = transitions(self, batch)
        cfg, n = self.cfg, self.features.n_active
        member, cont = tr["member"], tr["cont"]
        best, greedy = self._best(tr["next_cells"], tr["next_mask"], member)
        best = torch.where(cont > 0, best, 0.0)  # a terminal S' may allow nothing
        here = self._flat(tr["cells"], tr["action"], member)  # [M, n]
        q = self._q_at(here)
        delta = td_error(tr["reward"], q, best, cfg.gamma, cont)
        u_phi = self._q_at(here, self.u)
        there = self._flat(tr["next_cells"], greedy, member)
        correction = -cfg.gamma * u_phi * cont  # phi' drops out at a terminal S'
        index = torch.cat([here, there], -1)  # [M, 2n]: phi's weights, then phi''s
        value = torch.cat(
            [(delta / n).unsqueeze(-1).expand(-1, n), (correction / n).unsqueeze(-1).expand(-1, n)],
            -1,
        )
        index, value = _per_transition(index, value)
        self._apply(self.w, index, value, cfg.alpha)
        self._apply(self.u, here.reshape(-1), ((delta - u_phi) / n).repeat_interleave(n), cfg.beta)
        self._count(member)
        self._changed()
        return member_metrics(self, delta, member)

    def state_dict(self, member: int = 0) -> dict[str, Any]:
        """Weights ``w`` and ``u``, counts, exploration generator, epsilon."""
        return {**self._common_state(member), "u": self.u[member].clone()}

    def load_state_dict(self, state: dict[str, Any], member: int = 0) -> None:
        """Restore ``state_dict(member)`` into member ``member``."""
        self.u[member].copy_(state["u"])
        self._load_common(state, member)

    def tables(self, member: int = 0) -> dict[str, torch.Tensor]:
        """``w`` and ``u``, each ``[F, A^N]`` (rows: ``StateFeatures`` indices)."""
        return {"w": self.w[member], "u": self.u[member]}


def _per_transition(index: torch.Tensor, value: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Each transition's corrections of one weight added: flat ``(index [E], value [E])``.

    Args:
        index: ``[M, C]`` int64 weight indices of each transition's ``C`` corrections.
        value: ``[M, C]`` float64 corrections.

    Returns:
        The distinct ``(transition, index)`` pairs in transition order, each with the sum of its
        corrections (in column order).
    """
    m = index.shape[0]
    span = int(index.max()) + 1 if index.numel() else 1
    key = torch.arange(m, device=index.device).unsqueeze(-1) * span + index
    unique, inverse, _, _, _ = unique_counts(key.reshape(-1))
    total = torch.zeros(unique.numel(), dtype=value.dtype, device=value.device)
    total.index_add_(0, inverse, value.reshape(-1))
    return unique % span, total
