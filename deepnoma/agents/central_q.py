"""Centralized joint Q-learning, the paper's section II.

One table ``Q[(s_1, ..., s_N), (a_1, ..., a_N)]`` over the joint state (eq. 3) and the joint
action (eq. 4), trained on the centralized reward (eq. 7). The behaviour policy is epsilon-greedy
over the possible joint actions only, and the target's max runs over possible actions only.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import ClassVar

import torch
from pydantic import BaseModel
from tensordict import TensorDictBase

from deepnoma.actions import (
    joint_action_mask,
    joint_actions,
    joint_state_mask,
    split_joint_actions,
)
from deepnoma.agents.base import GreedyPolicy
from deepnoma.agents.q_table import QTableAgent, as_seeds, member_time_major
from deepnoma.agents.tabular_ops import (
    apply_sequentially,
    masked_argmax,
)
from deepnoma.config.schema import ScenarioConfig, TabularQConfig, TrainConfig
from deepnoma.envs.simulator import NomaSimulator

__all__ = ["CentralQ", "joint_greedy", "joint_table_policy"]

_KEYS = ["joint_index", ("agents", "action_mask")]


def joint_greedy(q: torch.Tensor, td: TensorDictBase, n_uavs: int, n_actions: int) -> torch.Tensor:
    """Greedy joint action of a ``[G^N, A^N]`` table among the possible ones: ``[..., N]``.

    Reads ``joint_index`` and ``("agents", "action_mask")``; ties go to the lowest joint action.
    """
    allowed = joint_action_mask(td.get(("agents", "action_mask")))
    best = masked_argmax(q[td.get("joint_index")], allowed)
    return split_joint_actions(best, n_uavs, n_actions)


def joint_table_policy(q: torch.Tensor, n_uavs: int, n_actions: int) -> GreedyPolicy:
    """The greedy policy of any joint table (a learner's, or the oracle's Q*)."""
    return GreedyPolicy(lambda td: joint_greedy(q, td, n_uavs, n_actions), _KEYS)


class CentralQ(QTableAgent):
    """Joint-state, joint-action Q-learning (paper, section II; Sutton & Barto, 6.5).

    Member k's table is ``q[k]`` ``[G^N, A^N]``; its rows are joint states
    (``joint_index``), its columns joint actions (``joint_action``).

    Args:
        cfg: Hyper-parameters.
        sim: The simulator the agent acts in (for sizes).
        seeds: One exploration seed per member (an int: one member).
    """

    name: ClassVar[str] = "central_q"
    label: ClassVar[str] = "Centralized Q-learning"
    config_class: ClassVar[type[BaseModel]] = TabularQConfig
    has_joint_q: ClassVar[bool] = True
    compiled_kernel: ClassVar[str] = "central"  # deepnoma.agents.compiled_loop.kernel_of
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

    def __init__(self, cfg: TabularQConfig, sim: NomaSimulator, seeds: int | Sequence[int]):
        if not sim.joint_fits:
            raise ValueError(f"{sim.n_cells}^{sim.n_uavs} joint states do not fit one table")
        self.n_uavs, self.n_actions = sim.n_uavs, sim.n_actions
        self.n_states = sim.n_cells**sim.n_uavs
        self.n_joint = sim.n_actions**sim.n_uavs
        allowed = joint_state_mask(sim.allowed, sim.n_uavs)  # [G^N, A^N]
        shape = (self.n_states, self.n_joint)
        self._init_table(cfg, shape, ~allowed, _KEYS, False, as_seeds(seeds), sim.device)
        self._offsets: dict[int, torch.Tensor] = {}  # B -> [K * B] row offsets (by B alone)

    def _member_offset(self, rows: int) -> torch.Tensor:
        """Table-row offset ``k G^N`` of each row of a ``[K * B]`` batch: ``[K * B]``."""
        offset = self._offsets.get(rows)
        if offset is None:
            k = self.n_members
            member = torch.arange(k, device=self.q.device).repeat_interleave(rows // k)
            offset = self._offsets[rows] = member * self.n_states
        return offset

    def _greedy(self, td: TensorDictBase, member: int | None) -> torch.Tensor:
        # Gathered from the greedy table by state: the same choice as ``joint_greedy`` (an
        # env's action mask is a function of the UAVs' cells, tested).
        s = td.get("joint_index")
        if member is None:
            rows = s if self.n_members == 1 else s + self._member_offset(s.shape[0])
        else:
            rows = s + member * self.n_states
        best = self.rows.argmax.index_select(0, rows.reshape(-1))
        return split_joint_actions(best, self.n_uavs, self.n_actions).view(*s.shape, self.n_uavs)

    def update(self, batch: TensorDictBase) -> list[dict[str, float]]:
        """One Q-learning step per transition of a ``[K * B, T]`` batch, as sequential ones.

        ``Q(s, a) <- Q(s, a) + alpha * (r + gamma * max_{a' possible} Q(s', a') - Q(s, a))``
        for each member's transitions, in its sequential order (``member_time_major``), every
        target from the table before the batch.
        """
        k, q = self.n_members, self.q
        nxt = batch.get("next")
        s = member_time_major(batch.get("joint_index"), k)  # [K, M]
        a = joint_actions(member_time_major(batch.get(("agents", "action")), k), self.n_actions)
        r = member_time_major(nxt.get("reward"), k)[..., 0].to(q.dtype)
        s2 = member_time_major(nxt.get("joint_index"), k)
        cont = (~member_time_major(nxt.get("terminated"), k)[..., 0]).to(q.dtype)
        member_rows = torch.arange(k, device=q.device).unsqueeze(-1) * self.n_states
        best_next = self.rows.max.index_select(0, (s2 + member_rows).view(-1)).view(s2.shape)
        target = r + self.cfg.gamma * cont * best_next
        flat = (s + member_rows) * self.n_joint + a  # [K, M] entries of the K tables
        td_error = target - q.view(-1).index_select(0, flat.view(-1)).view(flat.shape)
        steps = self._step_sizes(flat)
        written = apply_sequentially(q.view(-1), flat, target, steps, q[0].numel())
        self._wrote(written, flat.shape[1])
        errors = torch.stack([row.abs().mean() for row in td_error.unbind(0)]).tolist()
        return [{"td_error_abs": e} for e in errors]

    def tables(self, member: int = 0) -> dict[str, torch.Tensor]:
        """``q`` ``[G^N, A^N]``: rows are joint states (``joint_index``), columns joint actions."""
        return {"q": self.q[member]}

    def joint_q(self, member: int = 0) -> torch.Tensor:
        """Member's table as a joint-state, joint-action matrix ``[G^N, A^N]`` (oracle gaps)."""
        return self.q[member]
