"""Centralized joint Q-learning, the paper's section II.

One table ``Q[(s_1, ..., s_N), (a_1, ..., a_N)]`` over the joint state (eq. 3) and the joint
action (eq. 4), trained on the centralized reward (eq. 7). The behaviour policy is epsilon-greedy
over the possible joint actions only, and the target's max runs over possible actions only.
"""

from __future__ import annotations

from typing import Any, ClassVar

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from deepnoma.agents.base import Agent, EpsilonGreedy, GreedyPolicy
from deepnoma.agents.tabular_ops import (
    apply_sequentially,
    joint_action,
    joint_mask,
    masked_argmax,
    masked_max,
    split_joint,
    visit_step_sizes,
)
from deepnoma.config.schema import TabularQConfig
from deepnoma.envs.simulator import NomaSimulator
from deepnoma.schedules import epsilon_at

__all__ = ["CentralQ", "joint_greedy", "joint_table_policy", "time_major"]

_KEYS = ["joint_index", ("agents", "action_mask")]


def time_major(x: torch.Tensor) -> torch.Tensor:
    """Flatten a ``[B, T, ...]`` batch entry in the order a sequential learner would see it.

    Slot by slot, and copy by copy within a slot: ``[T * B, ...]``.
    """
    return x.transpose(0, 1).reshape(-1, *x.shape[2:])


def joint_greedy(q: torch.Tensor, td: TensorDictBase, n_uavs: int, n_actions: int) -> torch.Tensor:
    """Greedy joint action of a ``[G^N, A^N]`` table among the possible ones: ``[..., N]``.

    Reads ``joint_index`` and ``("agents", "action_mask")``; ties go to the lowest joint action.
    """
    allowed = joint_mask(td.get(("agents", "action_mask")))
    best = masked_argmax(q[td.get("joint_index")], allowed)
    return split_joint(best, n_uavs, n_actions)


def joint_table_policy(q: torch.Tensor, n_uavs: int, n_actions: int) -> GreedyPolicy:
    """The greedy policy of any joint table (a learner's, or the oracle's Q*)."""
    return GreedyPolicy(lambda td: joint_greedy(q, td, n_uavs, n_actions), _KEYS)


class CentralQ(Agent):
    """Joint-state, joint-action Q-learning (paper, section II; Sutton & Barto, 6.5).

    Args:
        cfg: Hyper-parameters.
        sim: The simulator the agent acts in (for sizes).
        seed: Seed of the exploration generator.
    """

    name: ClassVar[str] = "central_q"

    def __init__(self, cfg: TabularQConfig, sim: NomaSimulator, seed: int) -> None:
        if not sim.joint_fits:
            raise ValueError(f"{sim.n_cells}^{sim.n_uavs} joint states do not fit one table")
        self.cfg = cfg
        self.n_uavs, self.n_actions = sim.n_uavs, sim.n_actions
        self.n_states = sim.n_cells**sim.n_uavs
        self.n_joint = sim.n_actions**sim.n_uavs
        dtype = torch.float32 if cfg.dtype == "float32" else torch.float64
        self.q = torch.full((self.n_states, self.n_joint), cfg.init_q, dtype=dtype)
        self.policy = EpsilonGreedy(self._greedy, _KEYS, per_uav=False, seed=seed)
        self.updates = 0
        self.entry_updates = torch.zeros(self.q.numel(), dtype=torch.long)

    def _greedy(self, td: TensorDictBase) -> torch.Tensor:
        return joint_greedy(self.q, td, self.n_uavs, self.n_actions)

    def _step_sizes(self, flat: torch.Tensor) -> float | torch.Tensor:
        """The step size of each update of ``flat`` (entries in application order)."""
        c = self.cfg
        if c.alpha_schedule == "constant":
            self.entry_updates.index_add_(0, flat, torch.ones_like(flat))
            return c.alpha
        return visit_step_sizes(self.entry_updates, flat, c.alpha, c.alpha_power, c.alpha_min)

    def set_progress(self, frames: int) -> dict[str, float]:
        """Set epsilon for ``frames`` env steps collected."""
        self.policy.epsilon = epsilon_at(self.cfg.epsilon, frames)
        return {"epsilon": self.policy.epsilon}

    def update(self, batch: TensorDictBase) -> dict[str, float]:
        """One Q-learning step per transition of a ``[B, T]`` batch, applied as sequential ones.

        ``Q(s, a) <- Q(s, a) + alpha * (r + gamma * max_{a' possible} Q(s', a') - Q(s, a))``
        """
        nxt = batch.get("next")
        s = time_major(batch.get("joint_index"))
        a = joint_action(time_major(batch.get(("agents", "action"))), self.n_actions)
        r = time_major(nxt.get("reward"))[:, 0].to(self.q.dtype)
        s2 = time_major(nxt.get("joint_index"))
        allowed2 = joint_mask(time_major(nxt.get(("agents", "action_mask"))))
        cont = (~time_major(nxt.get("terminated"))[:, 0]).to(self.q.dtype)
        target = r + self.cfg.gamma * cont * masked_max(self.q[s2], allowed2)
        flat = s * self.n_joint + a
        td_error = target - self.q.view(-1)[flat]
        apply_sequentially(self.q.view(-1), flat, target, self._step_sizes(flat))
        self.updates += flat.numel()
        return {"td_error_abs": td_error.abs().mean().item()}

    def greedy_policy(self) -> TensorDictModuleBase:
        """Greedy over the learned table."""
        return GreedyPolicy(self._greedy, _KEYS)

    def state_dict(self) -> dict[str, Any]:
        """Table, update count, exploration generator and epsilon."""
        return {
            "q": self.q.clone(),
            "updates": self.updates,
            "entry_updates": self.entry_updates.clone(),
            "generator": self.policy.generator.get_state(),
            "epsilon": self.policy.epsilon,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore ``state_dict()``."""
        self.q.copy_(state["q"])
        self.updates = state["updates"]
        self.entry_updates.copy_(state["entry_updates"])
        self.policy.generator.set_state(state["generator"])
        self.policy.epsilon = state["epsilon"]

    def tables(self) -> dict[str, torch.Tensor]:
        """``q`` ``[G^N, A^N]``: rows are joint states (``joint_index``), columns joint actions."""
        return {"q": self.q}

    def joint_q(self) -> torch.Tensor:
        """The table as a joint-state, joint-action matrix ``[G^N, A^N]`` (for oracle gaps)."""
        return self.q
