"""Centralized joint Q-learning, the paper's section II.

One table ``Q[(s_1, ..., s_N), (a_1, ..., a_N)]`` over the joint state (eq. 3) and the joint
action (eq. 4), trained on the centralized reward (eq. 7). The behaviour policy is epsilon-greedy
over the possible joint actions only, and the target's max runs over possible actions only.
"""

from __future__ import annotations

from typing import ClassVar

import torch
from pydantic import BaseModel
from tensordict import TensorDictBase

from deepnoma.agents.base import Agent, FusedLearners, GreedyPolicy, TabularAgent
from deepnoma.agents.tabular_ops import (
    ByState,
    GreedyByState,
    MaskedRowMax,
    apply_sequentially,
    joint_action,
    joint_mask,
    joint_state_mask,
    masked_argmax,
    masked_max,
    split_joint,
)
from deepnoma.config.schema import ScenarioConfig, TabularQConfig, TrainConfig
from deepnoma.envs.simulator import NomaSimulator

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


class CentralQ(TabularAgent):
    """Joint-state, joint-action Q-learning (paper, section II; Sutton & Barto, 6.5).

    Args:
        cfg: Hyper-parameters.
        sim: The simulator the agent acts in (for sizes).
        seed: Seed of the exploration generator.
    """

    name: ClassVar[str] = "central_q"
    label: ClassVar[str] = "Centralized Q-learning"
    config_class: ClassVar[type[BaseModel]] = TabularQConfig
    has_joint_q: ClassVar[bool] = True
    reads: ClassVar[tuple[tuple[str, ...], ...] | None] = (
        ("joint_index",),
        ("agents", "action_mask"),
    )

    @classmethod
    def check(cls, scenario: ScenarioConfig, cfg: BaseModel, train: TrainConfig) -> list[str]:
        """Refuse a joint table larger than ``train.max_table_mib``."""
        assert isinstance(cfg, TabularQConfig)
        s = scenario
        entries = s.grid.n_cells**s.n_uavs * s.n_actions**s.n_uavs
        mib = entries * (4 if cfg.dtype == "float32" else 8) / 2**20
        if mib <= train.max_table_mib:
            return []
        return [
            f"agent={cls.name} needs a joint table of {entries:.3g} entries ({mib:,.0f} "
            f"MiB) for {s.n_uavs} UAVs on {s.grid.nx}x{s.grid.ny}, above "
            f"train.max_table_mib={train.max_table_mib:g}: use agent=decentral_q"
        ]

    def __init__(self, cfg: TabularQConfig, sim: NomaSimulator, seed: int) -> None:
        if not sim.joint_fits:
            raise ValueError(f"{sim.n_cells}^{sim.n_uavs} joint states do not fit one table")
        self.n_uavs, self.n_actions = sim.n_uavs, sim.n_actions
        self.n_states = sim.n_cells**sim.n_uavs
        self.n_joint = sim.n_actions**sim.n_uavs
        self._allowed = joint_state_mask(sim.allowed, sim.n_uavs)  # [G^N, A^N]
        shape = (self.n_states, self.n_joint)
        self._init_table(cfg, shape, self._greedy, _KEYS, False, seed, sim.device)
        # Both tables by state below are made from the same masked max of the same rows.
        self._row_max = MaskedRowMax(lambda: self.q, ~self._allowed)
        self._by_state = GreedyByState(
            lambda: self.q, self._every_greedy, self.n_states, self._greedy_rows
        )
        # max_a' Q(s', a') of every state, for the bootstrap (see _best_next).
        self._max_by_state = ByState(
            lambda: self.q, lambda: self._row_max()[0], lambda s: self._row_max(s)[0]
        )

    @classmethod
    def fuse(
        cls, members: list[Agent], batch_size: int, exact: bool = True
    ) -> FusedLearners | None:
        """The seeds of a stack as one learner: ``deepnoma.agents.fused.FusedCentralQ``.

        Only ``CentralQ`` itself: a subclass may learn or act otherwise (it fuses by
        overriding this), so its seeds run one after another.
        """
        from deepnoma.agents.fused import FusedCentralQ

        if cls is not CentralQ or any(type(m) is not CentralQ for m in members):
            return None
        return FusedCentralQ(members, batch_size)

    def _every_greedy(self) -> torch.Tensor:
        """The greedy per-UAV actions of every joint state: ``[G^N, N]``."""
        return split_joint(self._row_max()[1], self.n_uavs, self.n_actions)

    def _greedy_rows(self, s: torch.Tensor) -> torch.Tensor:
        """``_every_greedy()`` of ``[U]`` joint states: ``[U, N]``."""
        return split_joint(self._row_max(s)[1], self.n_uavs, self.n_actions)

    def _max_rows(self, s: torch.Tensor) -> torch.Tensor:
        """``max_{a' possible} Q(s, a')`` of ``[U]`` joint states: ``[U]``."""
        return masked_max(self.q.index_select(0, s), self._allowed.index_select(0, s))

    def _greedy(self, td: TensorDictBase) -> torch.Tensor:
        # The same choice as joint_greedy, with the masks gathered by state: an env's action
        # mask is a function of the UAVs' cells (tested).
        s = td.get("joint_index")
        table = self._by_state.table(s.numel())
        if table is not None:
            return table.index_select(0, s.reshape(-1)).view(*s.shape, self.n_uavs)
        return self._greedy_rows(s)

    def update(self, batch: TensorDictBase) -> dict[str, float]:
        """One Q-learning step per transition of a ``[B, T]`` batch, applied as sequential ones.

        ``Q(s, a) <- Q(s, a) + alpha * (r + gamma * max_{a' possible} Q(s', a') - Q(s, a))``
        """
        nxt = batch.get("next")
        s = time_major(batch.get("joint_index"))
        a = joint_action(time_major(batch.get(("agents", "action"))), self.n_actions)
        r = time_major(nxt.get("reward"))[:, 0].to(self.q.dtype)
        s2 = time_major(nxt.get("joint_index"))
        cont = (~time_major(nxt.get("terminated"))[:, 0]).to(self.q.dtype)
        target = r + self.cfg.gamma * cont * self._best_next(s2)
        flat = s * self.n_joint + a
        td_error = target - self.q.view(-1).index_select(0, flat)
        steps = self._step_sizes(flat)
        version = self.q._version
        written = apply_sequentially(self.q.view(-1), flat, target, steps)
        # Only the rows of the states written changed: the tables by state remake those.
        states = torch.unique_consecutive(torch.div(written, self.n_joint, rounding_mode="floor"))
        self._by_state.wrote(states, version)
        self._max_by_state.wrote(states, version)
        self.updates += flat.numel()
        return {"td_error_abs": td_error.abs().mean().item()}

    def _best_next(self, s2: torch.Tensor) -> torch.Tensor:
        """``max_{a' possible} Q(s', a')`` of ``[M]`` next joint states: ``[M]``.

        With no more joint states than transitions, the max of every state gathered by state
        (the same values: a max is exact) instead of a masked max over M gathered rows.
        """
        if self.n_states <= s2.numel():
            return self._max_by_state.get().index_select(0, s2)
        return self._max_rows(s2)

    def tables(self) -> dict[str, torch.Tensor]:
        """``q`` ``[G^N, A^N]``: rows are joint states (``joint_index``), columns joint actions."""
        return {"q": self.q}

    def joint_q(self) -> torch.Tensor:
        """The table as a joint-state, joint-action matrix ``[G^N, A^N]`` (for oracle gaps)."""
        return self.q
