"""Decentralized Q-learning, the paper's section III (steps 1 to 2.vii), and its ablation.

Each UAV i learns ``Q_i(s_i, a_i)`` (eq. 19) from its own reward (eq. 20) scaled by how often the
other UAVs have been where they now are, given where UAV i is (eq. 21), with the update eq. (22).
``independent_q`` is the same learner without the eq. (21) scaling.
"""

from __future__ import annotations

from typing import Any, ClassVar

import torch
from pydantic import BaseModel
from tensordict import TensorDictBase

from deepnoma.agents.base import Agent, FusedLearners, TabularAgent
from deepnoma.agents.central_q import time_major
from deepnoma.agents.tabular_ops import (
    GreedyByState,
    apply_sequentially,
    count_in_order,
    from_digits,
    masked_argmax,
    masked_max,
    occurrence_rank,
)
from deepnoma.config.schema import TabularQConfig
from deepnoma.envs.simulator import NomaSimulator

__all__ = ["DecentralQ", "IndependentQ", "JointVisitCounter"]

_KEYS = [("agents", "info", "cell_index"), ("agents", "action_mask")]
# Dense joint counts up to this many joint states (int64: 128 MiB); sparse beyond.
_DENSE_LIMIT = 2**24


class JointVisitCounter:
    """How often each joint state ``(s_1, ..., s_N)`` has been the next state: the F tables.

    Every UAV sees the same joint next states, so the N frequency tables ``F_i(s_i, s_bar)`` of
    the paper hold the same counts, indexed differently: ``F_i(s_i', s_bar') = count(s')``. One
    counter serves them all. It is dense for small joint spaces (N = 2 on the paper grid: 40,000
    entries) and sparse (sorted keys and counts) otherwise, so that its memory grows with the
    joint states visited, not with ``|G|^N``.

    Args:
        n_cells: Grid cells G.
        n_uavs: N.
        device: Device of the counts (the env's).
    """

    def __init__(self, n_cells: int, n_uavs: int, device: torch.device | str = "cpu") -> None:
        self.n_cells, self.n_uavs = n_cells, n_uavs
        size = n_cells**n_uavs
        self.dense = size <= _DENSE_LIMIT
        self.counts = torch.zeros(size if self.dense else 0, dtype=torch.long, device=device)
        # sparse: the sorted visited joint states
        self.keys = torch.zeros(0, dtype=torch.long, device=device)
        if size >= 2**63:
            raise ValueError(f"{n_cells}^{n_uavs} joint states do not fit int64 keys")

    def encode(self, cells: torch.Tensor) -> torch.Tensor:
        """Joint key of ``[..., N]`` per-UAV cells: ``[...]``."""
        return from_digits(cells, self.n_cells)

    def __len__(self) -> int:
        """Number of distinct joint states counted so far."""
        return int((self.counts > 0).sum()) if self.dense else self.keys.numel()

    def add(self, cells: torch.Tensor) -> torch.Tensor:
        """Count ``[M, N]`` joint states in order; return each one's count including itself.

        The m-th returned value is what a sequential learner would read right after its own
        increment (step 2.iii before 2.iv).
        """
        key = self.encode(cells)
        if self.dense:
            return count_in_order(self.counts, key)
        rank, unique, inverse = occurrence_rank(key, self.n_cells**self.n_uavs)
        batch_counts = torch.bincount(inverse, minlength=unique.numel())
        found = torch.zeros_like(unique, dtype=torch.bool)
        before = torch.zeros_like(unique)
        if self.keys.numel():
            pos = torch.searchsorted(self.keys, unique).clamp(max=self.keys.numel() - 1)
            found = self.keys[pos] == unique
            before = torch.where(found, self.counts[pos], 0)
            self.counts.index_add_(0, pos[found], batch_counts[found])
        if not found.all():
            keys = torch.cat([self.keys, unique[~found]])
            counts = torch.cat([self.counts, batch_counts[~found]])
            order = torch.argsort(keys)
            self.keys, self.counts = keys[order], counts[order]
        return before.index_select(0, inverse) + rank + 1

    def state_dict(self) -> dict[str, torch.Tensor]:
        """Counts (and keys when sparse)."""
        return {"counts": self.counts.clone(), "keys": self.keys.clone()}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        """Restore ``state_dict()``."""
        self.counts, self.keys = state["counts"].clone(), state["keys"].clone()


class DecentralQ(TabularAgent):
    """Per-UAV Q-learning with the frequency-scaled reward (paper, section III).

    Per slot, for each UAV i (steps 2.i-2.vii): act epsilon-greedily on ``Q_i(s_i, .)`` among the
    possible moves; observe ``r_i`` (eq. 20) at the next cells; add one to ``F_i(s_i', s_bar')``;
    scale ``r_i <- F_i(s_i', s_bar') / sum_{s_bar} F_i(s_i', s_bar) * r_i`` (eq. 21); update
    ``Q_i(s_i, a_i) += alpha * (r_i + gamma * max_{a'} Q_i(s_i', a') - Q_i(s_i, a_i))`` (eq. 22).

    In batched mode the counts are applied in exactly the sequential order (slot by slot, copy
    by copy) and repeated ``(s_i, a_i)`` pairs as sequential updates would be.

    Args:
        cfg: Hyper-parameters.
        sim: The simulator the agent acts in (for sizes).
        seed: Seed of the exploration generator.
    """

    name: ClassVar[str] = "decentral_q"
    label: ClassVar[str] = "Decentralized Q-learning"
    config_class: ClassVar[type[BaseModel]] = TabularQConfig
    has_joint_q: ClassVar[bool] = True
    reads: ClassVar[tuple[tuple[str, ...], ...] | None] = (
        ("agents", "info", "cell_index"),
        ("agents", "action_mask"),
    )
    scale_reward: ClassVar[bool] = True

    def __init__(self, cfg: TabularQConfig, sim: NomaSimulator, seed: int) -> None:
        self.n_uavs, self.n_actions, self.n_cells = sim.n_uavs, sim.n_actions, sim.n_cells
        dev = sim.device
        self._uav = torch.arange(self.n_uavs, device=dev)
        shape = (self.n_uavs, self.n_cells, self.n_actions)
        self._init_table(cfg, shape, self._greedy, _KEYS, True, seed, dev)
        self._cell_allowed = sim.allowed  # [G, A]: an env's action mask at each cell
        self._by_state = GreedyByState(
            lambda: self.q, self._every_greedy, self.n_uavs * self.n_cells
        )
        self.visits = JointVisitCounter(self.n_cells, self.n_uavs, dev)
        # sum over s_bar of F_i(s_i, s_bar): how often UAV i has been at each cell.
        self.marginal = torch.zeros(self.n_uavs, self.n_cells, dtype=torch.long, device=dev)

    @classmethod
    def fuse(
        cls, members: list[Agent], batch_size: int, exact: bool = True
    ) -> FusedLearners | None:
        """The seeds of a stack as one learner (``FusedDecentralQ``).

        Only ``DecentralQ`` and ``IndependentQ`` themselves (see ``CentralQ.fuse``).
        """
        from deepnoma.agents.fused import FusedDecentralQ

        if cls not in (DecentralQ, IndependentQ) or any(type(m) is not cls for m in members):
            return None
        return FusedDecentralQ(members, batch_size)

    def _every_greedy(self) -> torch.Tensor:
        """Each UAV's greedy move at every cell, flat: ``[N * G]`` (UAV-major)."""
        return masked_argmax(self.q, self._cell_allowed.unsqueeze(0)).reshape(-1)

    def _greedy(self, td: TensorDictBase) -> torch.Tensor:
        """Each UAV's greedy move among its possible ones: ``[..., N]``."""
        cells = td.get(("agents", "info", "cell_index"))
        table = self._by_state.table(cells.numel())
        if table is not None:
            flat = (self._uav * self.n_cells + cells).reshape(-1)
            return table.index_select(0, flat).view(cells.shape)
        return masked_argmax(self._rows(cells), td.get(("agents", "action_mask")))

    def _rows(self, cells: torch.Tensor) -> torch.Tensor:
        """``Q_i(s_i, .)`` of every UAV at ``[..., N]`` cells: ``[..., N, A]`` (one gather)."""
        flat = (self._uav * self.n_cells + cells).reshape(-1)
        return self.q.view(-1, self.n_actions).index_select(0, flat).view(*cells.shape, -1)

    def _best_next(self, s2: torch.Tensor, allowed2: torch.Tensor) -> torch.Tensor:
        """``max_{a' possible} Q_i(s_i', a')`` of ``[M, N]`` next cells (masks ``[M, N, A]``).

        With fewer (UAV, cell) pairs than next cells, each pair's max gathered by cell (the
        same values: a max is exact, and an env's mask is a function of the cell) instead of
        a masked max over the gathered rows.
        """
        if self.n_uavs * self.n_cells <= s2.numel():
            best = masked_max(self.q, self._cell_allowed.unsqueeze(0)).reshape(-1)  # [N * G]
            flat = (self._uav * self.n_cells + s2).reshape(-1)
            return best.index_select(0, flat).view(s2.shape)
        return masked_max(self._rows(s2), allowed2)

    def _scaled_rewards(self, r: torch.Tensor, s2: torch.Tensor) -> torch.Tensor:
        """Eq. (21) for ``[M, N]`` rewards at next cells ``[M, N]``, counts updated in order."""
        joint = self.visits.add(s2)  # F_i(s_i', s_bar') for every i: [M]
        flat = (self._uav * self.n_cells + s2).reshape(-1)  # per-UAV cell, row-major in order
        marginal = count_in_order(self.marginal.view(-1), flat).view_as(s2)
        return r * (joint.unsqueeze(-1).to(r.dtype) / marginal.to(r.dtype))

    def update(self, batch: TensorDictBase) -> dict[str, float]:
        """Steps 2.iii-2.v for every transition of a ``[B, T]`` batch, in sequential order."""
        nxt = batch.get("next")
        s = time_major(batch.get(("agents", "info", "cell_index")))  # [M, N]
        a = time_major(batch.get(("agents", "action")))
        r = time_major(nxt.get(("agents", "reward")))[..., 0].to(self.q.dtype)  # eq. 20
        s2 = time_major(nxt.get(("agents", "info", "cell_index")))
        allowed2 = time_major(nxt.get(("agents", "action_mask")))  # [M, N, A]
        cont = (~time_major(nxt.get("terminated"))).to(self.q.dtype)  # [M, 1]
        if self.scale_reward:
            r = self._scaled_rewards(r, s2)
        best_next = self._best_next(s2, allowed2)  # [M, N]
        target = r + self.cfg.gamma * cont * best_next
        flat = ((self._uav * self.n_cells + s) * self.n_actions + a).reshape(-1)
        td_error = target.reshape(-1) - self.q.view(-1).index_select(0, flat)
        apply_sequentially(self.q.view(-1), flat, target.reshape(-1), self._step_sizes(flat))
        self.updates += flat.numel()
        return {
            "td_error_abs": td_error.abs().mean().item(),
            "scaled_reward": r.mean().item(),
            "joint_states_seen": float(len(self.visits)),
        }

    def _extra_state(self) -> dict[str, Any]:
        return {"visits": self.visits.state_dict(), "marginal": self.marginal.clone()}

    def _load_extra_state(self, state: dict[str, Any]) -> None:
        self.visits.load_state_dict(state["visits"])
        self.marginal.copy_(state["marginal"])

    def tables(self) -> dict[str, torch.Tensor]:
        """``q`` ``[N, G, A]`` and the visit counts (``marginal`` ``[N, G]``, joint counts)."""
        return {"q": self.q, "marginal": self.marginal, **self.visits.state_dict()}

    def joint_q(self) -> torch.Tensor:
        """``sum_i Q_i(s_i, a_i)`` as ``[G^N, A^N]``: its masked argmax is the joint greedy action.

        Masks are products of per-UAV masks, so maximizing the sum is maximizing each term.
        """
        g, n, a = self.n_cells, self.n_uavs, self.n_actions
        total = torch.zeros((1,) * (2 * n), dtype=torch.float64, device=self.q.device)
        for i in range(n):
            shape = [1] * (2 * n)
            shape[i], shape[n + i] = g, a
            total = total + self.q[i].double().view(shape)
        return total.reshape(g**n, a**n)


class IndependentQ(DecentralQ):
    """Decentralized Q-learning on the plain eq. (20) reward: the eq. (21) ablation."""

    name: ClassVar[str] = "independent_q"
    label: ClassVar[str] = "Independent Q-learning (no eq. 21)"
    scale_reward: ClassVar[bool] = False
