"""Decentralized Q-learning, the paper's section III (steps 1 to 2.vii), and its ablation.

Each UAV i learns ``Q_i(s_i, a_i)`` (eq. 19) from its own reward (eq. 20) scaled by how often the
other UAVs have been where they now are, given where UAV i is (eq. 21), with the update eq. (22).
``independent_q`` is the same learner without the eq. (21) scaling.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import torch
from pydantic import BaseModel
from tensordict import TensorDictBase

from deepnoma.actions import (
    from_digits,
)
from deepnoma.agents.q_table import QTableAgent, as_seeds, member_time_major
from deepnoma.agents.tabular_ops import (
    apply_sequentially,
    count_in_order,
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
    counter per member serves all its UAVs. It is dense for small joint spaces (N = 2 on the
    paper grid: 40,000 entries per member, the K members' in one ``[K * G^N]`` tensor) and
    sparse (sorted keys and counts, per member) otherwise, so that its memory grows with the
    joint states visited, not with ``|G|^N``.

    Args:
        n_cells: Grid cells G.
        n_uavs: N.
        members: K.
        device: Device of the counts (the env's).
    """

    def __init__(
        self, n_cells: int, n_uavs: int, members: int = 1, device: torch.device | str = "cpu"
    ) -> None:
        self.n_cells, self.n_uavs, self.members = n_cells, n_uavs, members
        self.size = size = n_cells**n_uavs
        if size >= 2**63:
            raise ValueError(f"{n_cells}^{n_uavs} joint states do not fit int64 keys")
        self.dense = size <= _DENSE_LIMIT
        empty = torch.zeros(0, dtype=torch.long, device=device)
        self.counts = torch.zeros(
            members * size if self.dense else 0, dtype=torch.long, device=device
        )
        # sparse: each member's sorted visited joint states and their counts
        self.keys = [empty.clone() for _ in range(members)]
        self.sparse_counts = [empty.clone() for _ in range(members)]

    def encode(self, cells: torch.Tensor) -> torch.Tensor:
        """Joint key of ``[..., N]`` per-UAV cells: ``[...]``."""
        return from_digits(cells, self.n_cells)

    def seen(self, member: int) -> int:
        """Number of distinct joint states member ``member`` has counted so far."""
        if self.dense:
            return int((self.counts.view(self.members, -1)[member] > 0).sum())
        return self.keys[member].numel()

    def add(self, cells: torch.Tensor) -> torch.Tensor:
        """Count ``[K, M, N]`` joint states in order, member by member; each one's count.

        The m-th returned value of member k is what a sequential learner would read right
        after its own increment (step 2.iii before 2.iv): ``[K, M]``.
        """
        k, m, _ = cells.shape
        key = self.encode(cells)  # [K, M]
        if self.dense:
            offset = torch.arange(k, device=cells.device).unsqueeze(-1) * self.size
            return count_in_order(self.counts, (key + offset).view(-1)).view(k, m)
        return torch.stack([self._add_sparse(i, key[i]) for i in range(k)])

    def _add_sparse(self, member: int, key: torch.Tensor) -> torch.Tensor:
        rank, unique, inverse = occurrence_rank(key, self.size)
        batch_counts = torch.bincount(inverse, minlength=unique.numel())
        keys, counts = self.keys[member], self.sparse_counts[member]
        found = torch.zeros_like(unique, dtype=torch.bool)
        before = torch.zeros_like(unique)
        if keys.numel():
            pos = torch.searchsorted(keys, unique).clamp(max=keys.numel() - 1)
            found = keys[pos] == unique
            before = torch.where(found, counts[pos], 0)
            counts.index_add_(0, pos[found], batch_counts[found])
        if not found.all():
            keys = torch.cat([keys, unique[~found]])
            counts = torch.cat([counts, batch_counts[~found]])
            order = torch.argsort(keys)
            self.keys[member], self.sparse_counts[member] = keys[order], counts[order]
        return before.index_select(0, inverse) + rank + 1

    def state_dict(self, member: int = 0) -> dict[str, torch.Tensor]:
        """Member's counts (dense ``[G^N]``, or the sparse counts and their keys)."""
        if self.dense:
            counts = self.counts.view(self.members, -1)[member].clone()
            return {"counts": counts, "keys": self.keys[member].clone()}
        return {"counts": self.sparse_counts[member].clone(), "keys": self.keys[member].clone()}

    def load_state_dict(self, state: dict[str, torch.Tensor], member: int = 0) -> None:
        """Restore ``state_dict(member)``."""
        if self.dense:
            self.counts.view(self.members, -1)[member].copy_(state["counts"])
            self.keys[member] = state["keys"].clone()
        else:
            self.sparse_counts[member] = state["counts"].clone()
            self.keys[member] = state["keys"].clone()


class DecentralQ(QTableAgent):
    """Per-UAV Q-learning with the frequency-scaled reward (paper, section III).

    Per slot, for each UAV i (steps 2.i-2.vii): act epsilon-greedily on ``Q_i(s_i, .)`` among the
    possible moves; observe ``r_i`` (eq. 20) at the next cells; add one to ``F_i(s_i', s_bar')``;
    scale ``r_i <- F_i(s_i', s_bar') / sum_{s_bar} F_i(s_i', s_bar) * r_i`` (eq. 21); update
    ``Q_i(s_i, a_i) += alpha * (r_i + gamma * max_{a'} Q_i(s_i', a') - Q_i(s_i, a_i))`` (eq. 22).

    In batched mode the counts are applied in exactly the sequential order (slot by slot, copy
    by copy) and repeated ``(s_i, a_i)`` pairs as sequential updates would be. Member k's
    tables are ``q[k]`` ``[N, G, A]`` (rows of the flat table: (member, UAV, cell)).

    Args:
        cfg: Hyper-parameters.
        sim: The simulator the agent acts in (for sizes).
        seeds: One exploration seed per member (an int: one member).
    """

    name: ClassVar[str] = "decentral_q"
    label: ClassVar[str] = "Decentralized Q-learning"
    config_class: ClassVar[type[BaseModel]] = TabularQConfig
    compiled_kernel: ClassVar[str] = "decentral"  # deepnoma.agents.compiled_loop.kernel_of
    has_joint_q: ClassVar[bool] = True
    reads: ClassVar[tuple[tuple[str, ...], ...] | None] = (
        ("agents", "info", "cell_index"),
        ("agents", "action_mask"),
    )
    scale_reward: ClassVar[bool] = True

    def __init__(self, cfg: TabularQConfig, sim: NomaSimulator, seeds: int | Sequence[int]):
        self.n_uavs, self.n_actions, self.n_cells = sim.n_uavs, sim.n_actions, sim.n_cells
        dev = sim.device
        seeds = as_seeds(seeds)
        k, n, g = len(seeds), self.n_uavs, self.n_cells
        forbidden = (~sim.allowed).repeat(n, 1)  # [N * G, A]: the env's mask at each cell
        self._init_table(cfg, (n * g, self.n_actions), forbidden, _KEYS, True, seeds, dev)
        self.q = self.q.view(k, n, g, self.n_actions)
        self.visits = JointVisitCounter(g, n, k, dev)
        # sum over s_bar of F_i(s_i, s_bar): how often UAV i has been at each cell.
        self.marginal = torch.zeros(k, n, g, dtype=torch.long, device=dev)
        self._uav = torch.arange(n, device=dev)
        self._row_offsets: dict[tuple[int, ...], torch.Tensor] = {}  # by shape alone

    def _pair_rows(self, shape: tuple[int, ...], leading_members: bool) -> torch.Tensor:
        """Flat (member, UAV, cell) row offsets for cells of ``shape`` ``[..., N]``.

        ``leading_members``: the cells are ``[K, M, N]`` (member first); else ``[K * B, N]``
        (member k's rows its k-th block). Kept per shape: adding two tensors of one shape runs
        several times faster on CPU than broadcasting an ``[N]`` offset over a 2-wide axis.
        """
        key = (*shape, leading_members)
        offset = self._row_offsets.get(key)
        if offset is None:
            k, n, g = self.n_members, self.n_uavs, self.n_cells
            member = torch.arange(k, device=self.q.device)
            if leading_members:
                rows = self._uav * g + member.view(-1, 1, 1) * (n * g)
            else:
                rows = member.repeat_interleave(shape[0] // k).unsqueeze(-1) * (n * g)
                rows = rows + self._uav * g
            offset = self._row_offsets[key] = rows.expand(shape).contiguous()
        return offset

    def _greedy(self, td: TensorDictBase, member: int | None) -> torch.Tensor:
        """Each UAV's greedy move among its possible ones: ``[..., N]``."""
        cells = td.get(("agents", "info", "cell_index"))
        if member is None:
            rows = cells + self._pair_rows(tuple(cells.shape), False)
        else:
            rows = cells + (self._uav * self.n_cells + member * self.n_uavs * self.n_cells)
        return self.rows.argmax.index_select(0, rows.reshape(-1)).view(cells.shape)

    def _scaled_rewards(
        self, r: torch.Tensor, s2: torch.Tensor, pairs: torch.Tensor
    ) -> torch.Tensor:
        """Eq. (21) for ``[K, M, N]`` rewards at next cells ``[K, M, N]``, counts in order.

        ``pairs`` is the (member, UAV, cell) row of each next cell.
        """
        joint = self.visits.add(s2)  # F_i(s_i', s_bar') for every i: [K, M]
        marginal = count_in_order(self.marginal.view(-1), pairs.view(-1)).view_as(s2)
        return r * (joint.unsqueeze(-1).to(r.dtype) / marginal.to(r.dtype))

    def update(self, batch: TensorDictBase) -> list[dict[str, float]]:
        """Steps 2.iii-2.v for every transition of a ``[K * B, T]`` batch, in sequential order."""
        k, q = self.n_members, self.q
        tm = member_time_major
        nxt = batch.get("next")
        s = tm(batch.get(("agents", "info", "cell_index")), k)  # [K, M, N]
        a = tm(batch.get(("agents", "action")), k)
        r = tm(nxt.get(("agents", "reward")), k)[..., 0].to(q.dtype)  # eq. 20
        s2 = tm(nxt.get(("agents", "info", "cell_index")), k)
        cont = (~tm(nxt.get("terminated"), k)).to(q.dtype)  # [K, M, 1]
        offset = self._pair_rows(tuple(s2.shape), True)
        pairs2 = s2 + offset  # (member, UAV, cell) rows of the next cells
        if self.scale_reward:
            r = self._scaled_rewards(r, s2, pairs2)
        best_next = self.rows.max.index_select(0, pairs2.view(-1)).view(pairs2.shape)
        target = (r + self.cfg.gamma * cont * best_next).reshape(k, -1)
        flat = ((s + offset) * self.n_actions + a).reshape(k, -1)  # [K, M * N]
        td_error = target - q.view(-1).index_select(0, flat.view(-1)).view(flat.shape)
        steps = self._step_sizes(flat)
        entries = self.n_uavs * self.n_cells * self.n_actions
        written = apply_sequentially(q.view(-1), flat, target, steps, entries)
        self._wrote(written, flat.shape[1])
        errors = torch.stack([row.abs().mean() for row in td_error.unbind(0)]).tolist()
        scaled = torch.stack([row.mean() for row in r.unbind(0)]).tolist()
        return [
            {
                "td_error_abs": e,
                "scaled_reward": sr,
                "joint_states_seen": float(self.visits.seen(i)),
            }
            for i, (e, sr) in enumerate(zip(errors, scaled, strict=True))
        ]

    def _extra_state(self, member: int) -> dict[str, Any]:
        return {"visits": self.visits.state_dict(member), "marginal": self.marginal[member].clone()}

    def _load_extra_state(self, state: dict[str, Any], member: int) -> None:
        self.visits.load_state_dict(state["visits"], member)
        self.marginal[member].copy_(state["marginal"])

    def tables(self, member: int = 0) -> dict[str, torch.Tensor]:
        """``q`` ``[N, G, A]`` and the visit counts (``marginal`` ``[N, G]``, joint counts)."""
        return {
            "q": self.q[member],
            "marginal": self.marginal[member],
            **self.visits.state_dict(member),
        }

    def joint_q(self, member: int = 0) -> torch.Tensor:
        """``sum_i Q_i(s_i, a_i)`` as ``[G^N, A^N]``: its masked argmax is the joint greedy action.

        Masks are products of per-UAV masks, so maximizing the sum is maximizing each term.
        """
        g, n, a = self.n_cells, self.n_uavs, self.n_actions
        total = torch.zeros((1,) * (2 * n), dtype=torch.float64, device=self.q.device)
        for i in range(n):
            shape = [1] * (2 * n)
            shape[i], shape[n + i] = g, a
            total = total + self.q[member, i].double().view(shape)
        return total.reshape(g**n, a**n)


class IndependentQ(DecentralQ):
    """Decentralized Q-learning on the plain eq. (20) reward: the eq. (21) ablation."""

    name: ClassVar[str] = "independent_q"
    label: ClassVar[str] = "Independent Q-learning (no eq. 21)"
    scale_reward: ClassVar[bool] = False
