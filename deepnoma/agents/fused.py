"""K tabular and linear learners of one kind trained as one: a stack's seeds in one set of tensors.

``StackedTrainer`` trains K seeds on the K slices of one ``[K * B]`` env batch. Learners that
fuse (``central_q``, ``decentral_q``, ``independent_q``, ``linear_sarsa``) then keep their
tables, weights and counters in tensors with a leading seed axis (each member's own tensors
become views of them), act on all ``K * B`` rows in one policy call and apply the K updates as
one: a batch costs each operation once instead of K times.

Each member stays exactly the learner it is alone. Its exploration numbers come from its own
generator, in the order it draws them alone; its updates touch its own slice (the seed axis
offsets every index); and every step that could round differently when the members' elements
sit side by side runs per member: transcendental functions (vectorized and scalar code can
round differently, so an element's position matters), means and running sums. The rest is
exact whatever the layout (integer work, maxima, gathers, element-wise arithmetic). The shared
pieces (``tabular_ops.apply_sequentially``, ``visit_step_sizes`` and ``count_in_order``) take
``[K, M]`` updates themselves; one learner is the case K = 1. On CPU
each member's tables, counters, generator states and metrics are bit-identical to its single
run (``tests/test_stacked.py``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from deepnoma.agents.base import EpsilonGreedy, FusedLearners, explore_or_exploit, step_sizes
from deepnoma.agents.tabular_ops import (
    ByState,
    GreedyByState,
    MaskedRowMax,
    apply_sequentially,
    count_in_order,
    from_digits,
    joint_action,
    joint_mask,
    masked_argmax,
    masked_max,
    repeat_gain,
    split_joint,
    to_digits,
    unique_counts,
)

__all__ = ["FusedCentralQ", "FusedDecentralQ", "FusedLinearSarsa"]


def per_member_time_major(x: torch.Tensor, k: int) -> torch.Tensor:
    """``[K * B, T, ...]`` to ``[K, T * B, ...]``: each member's ``time_major`` order."""
    b, t = x.shape[0] // k, x.shape[1]
    return x.view(k, b, t, *x.shape[2:]).transpose(1, 2).reshape(k, t * b, *x.shape[2:])


class FusedEpsilonGreedy(TensorDictModuleBase):
    """The K members' ``EpsilonGreedy`` policies in one call over ``[K * B]`` rows.

    Each member draws its numbers from its own generator as it does alone; the choice is made
    for all rows at once, with the members' one epsilon (a stack's members share their
    schedule and their progress).

    Args:
        policies: The members' policies.
        greedy: Greedy actions ``[K * B, N]`` of a ``[K * B]`` tensordict.
        batch_size: B.
    """

    def __init__(
        self,
        policies: list[EpsilonGreedy],
        greedy: Callable[[TensorDictBase], torch.Tensor],
        batch_size: int,
    ) -> None:
        super().__init__()
        self.policies = policies
        self.greedy = greedy
        self.batch_size = batch_size
        self.in_keys = list(policies[0].in_keys)
        self.out_keys = list(policies[0].out_keys)
        self.per_uav = policies[0].per_uav

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write ``("agents", "action")`` ``[K * B, N]``; returns the same tensordict."""
        epsilons = {p.epsilon for p in self.policies}
        if len(epsilons) > 1:
            raise RuntimeError(f"fused members explore with different epsilons {epsilons}")
        mask = tensordict.get(("agents", "action_mask"))
        greedy = self.greedy(tensordict)
        # Each member draws into its rows of one buffer: no per-member masks nor concatenation.
        uniform = torch.empty(mask.shape[:-1].numel(), device=mask.device)
        coin = torch.empty(mask.shape[:-1] if self.per_uav else mask.shape[:-2], device=mask.device)
        k = len(self.policies)
        for p, u, c in zip(
            self.policies, uniform.view(k, -1).unbind(0), coin.view(k, -1).unbind(0), strict=True
        ):
            p.draw_into(u, c)
        action = explore_or_exploit(mask, greedy, uniform, coin, epsilons.pop(), self.per_uav)
        tensordict.set(("agents", "action"), action)
        return tensordict


class _Stacked:
    """One tensor ``[K, ...]`` holding an attribute of every member, theirs being views of it.

    A member whose attribute is no longer its view (a restore that replaced the tensor) is
    copied back in and given its view again by ``sync``.
    """

    def __init__(self, owners: list[Any], get: Callable[[Any], torch.Tensor], name: str):
        self.owners, self.get, self.name = owners, get, name
        self.data = torch.stack([get(o) for o in owners])
        # The views given out: a member still holding its own view (the same object) is in
        # sync without a look at its storage.
        self._views = list(self.data.unbind(0))
        for owner, view in zip(owners, self._views, strict=True):
            setattr(owner, name, view)

    def sync(self) -> None:
        """Take back the members' tensors that are not views of ``data`` any more."""
        for i, owner in enumerate(self.owners):
            mine, view = self.get(owner), self._views[i]
            if mine is view:
                continue
            if mine.data_ptr() != view.data_ptr() or mine.shape != view.shape:
                view.copy_(mine)
            setattr(owner, self.name, view)


class FusedCentralQ(FusedLearners):
    """K ``CentralQ`` seeds as one: tables ``[K, G^N, A^N]``, one policy call, one update."""

    def __init__(self, members: list[Any], batch_size: int) -> None:
        super().__init__(members, batch_size)
        lead = members[0]
        self.n_states, self.n_joint = lead.n_states, lead.n_joint
        self.n_uavs, self.n_actions = lead.n_uavs, lead.n_actions
        self.allowed = lead._allowed  # [G^N, A^N], the same for every member
        self.q = _Stacked(members, lambda m: m.q, "q")
        self.entry_updates = _Stacked(members, lambda m: m.entry_updates, "entry_updates")
        device = self.q.data.device
        # Row offset of each copy's member in the stacked states: [K * B].
        self._state_offset = (
            torch.arange(self.k, device=device).repeat_interleave(batch_size) * self.n_states
        )
        # The members' tables as one [K * G^N, A^N] table (a view of q.data, which stays the
        # same tensor: sync copies into it), and its ruled-out entries.
        rows = self.k * self.n_states
        table = self.q.data.view(rows, self.n_joint)
        self._row_max = MaskedRowMax(lambda: table, (~self.allowed).repeat(self.k, 1))
        self._by_state = GreedyByState(
            lambda: self.q.data, self._every_greedy, rows, self._greedy_rows
        )
        self._max_by_state = ByState(  # [K * G^N], for the bootstrap
            lambda: self.q.data, lambda: self._row_max()[0], lambda r: self._row_max(r)[0]
        )
        self.policy = FusedEpsilonGreedy([m.policy for m in members], self._greedy, batch_size)

    def _every_greedy(self) -> torch.Tensor:
        return split_joint(self._row_max()[1], self.n_uavs, self.n_actions)  # [K * G^N, N]

    def _greedy_rows(self, rows: torch.Tensor) -> torch.Tensor:
        """``_every_greedy()`` of ``[U]`` stacked states ``k G^N + s``: ``[U, N]``."""
        return split_joint(self._row_max(rows)[1], self.n_uavs, self.n_actions)

    def _greedy(self, td: TensorDictBase) -> torch.Tensor:
        self.q.sync()
        s = td.get("joint_index")
        rows = s + self._state_offset
        table = self._by_state.table(s.numel())
        if table is not None:
            return table.index_select(0, rows).view(*s.shape, self.n_uavs)
        q = self.q.data.view(-1, self.n_joint).index_select(0, rows)
        best = masked_argmax(q, self.allowed.index_select(0, s))
        return split_joint(best, self.n_uavs, self.n_actions)

    def _best_next(self, s2: torch.Tensor) -> torch.Tensor:
        """``CentralQ._best_next`` of every member: ``[K, M]`` next states to ``[K, M]``."""
        q = self.q.data
        rows = (s2 + torch.arange(self.k, device=q.device).unsqueeze(-1) * self.n_states).view(-1)
        if self.n_states <= s2.shape[1]:
            return self._max_by_state.get().index_select(0, rows).view(s2.shape)
        q_rows = q.view(-1, self.n_joint).index_select(0, rows)
        return masked_max(q_rows, self.allowed.index_select(0, s2.view(-1))).view(s2.shape)

    def update(self, batch: TensorDictBase) -> list[dict[str, float]]:
        """``CentralQ.update`` of every member on its rows of a ``[K * B, T]`` batch."""
        self.q.sync()
        self.entry_updates.sync()
        lead, k = self.members[0], self.k
        cfg = lead.cfg
        tm = per_member_time_major
        nxt = batch.get("next")
        q = self.q.data
        s = tm(batch.get("joint_index"), k)  # [K, M]
        a = joint_action(tm(batch.get(("agents", "action")), k), self.n_actions)
        r = tm(nxt.get("reward"), k)[..., 0].to(q.dtype)
        s2 = tm(nxt.get("joint_index"), k)
        cont = (~tm(nxt.get("terminated"), k)[..., 0]).to(q.dtype)
        target = r + cfg.gamma * cont * self._best_next(s2)
        entries = self.n_states * self.n_joint
        offset = torch.arange(k, device=q.device).unsqueeze(-1) * entries
        flat = s * self.n_joint + a + offset  # [K, M]
        td_error = target - q.view(-1).index_select(0, flat.view(-1)).view(flat.shape)
        steps = step_sizes(cfg, self.entry_updates.data.view(-1), flat)
        version = q._version
        written = apply_sequentially(q.view(-1), flat, target, steps, entries)
        rows = torch.unique_consecutive(torch.div(written, self.n_joint, rounding_mode="floor"))
        self._by_state.wrote(rows, version)  # only these stacked states' rows changed
        self._max_by_state.wrote(rows, version)
        for member in self.members:
            member.updates += flat.shape[1]
        errors = torch.stack([row.abs().mean() for row in td_error.unbind(0)]).tolist()
        return [{"td_error_abs": e} for e in errors]


class FusedDecentralQ(FusedLearners):
    """K ``DecentralQ`` (or ``IndependentQ``) seeds as one: tables ``[K, N, G, A]``."""

    def __init__(self, members: list[Any], batch_size: int) -> None:
        super().__init__(members, batch_size)
        lead = members[0]
        self.n_uavs, self.n_cells, self.n_actions = lead.n_uavs, lead.n_cells, lead.n_actions
        self.scale_reward = lead.scale_reward
        self.cell_allowed = lead._cell_allowed  # [G, A]
        self.q = _Stacked(members, lambda m: m.q, "q")
        self.entry_updates = _Stacked(members, lambda m: m.entry_updates, "entry_updates")
        self.marginal = _Stacked(members, lambda m: m.marginal, "marginal")
        # Dense joint counts stack; sparse ones (more than 2^24 joint states) grow by merging
        # in new keys, so each member counts in its own (``JointVisitCounter.add``).
        self.dense = all(m.visits.dense for m in members)
        self.visits = (
            _Stacked([m.visits for m in members], lambda v: v.counts, "counts")
            if self.dense
            else None
        )
        device = self.q.data.device
        self._uav = torch.arange(self.n_uavs, device=device)
        self._members = torch.arange(self.k, device=device)
        pairs = self.n_uavs * self.n_cells
        # (member, UAV) row offset of each copy's UAVs in the stacked per-UAV tables: [K*B, N].
        self._pair_offset = (
            self._members.repeat_interleave(batch_size).unsqueeze(-1) * pairs
            + self._uav * self.n_cells
        )
        self._batch_pair_offsets: torch.Tensor | None = None  # [K, M, N], made by _pairs
        self._by_state = GreedyByState(lambda: self.q.data, self._every_greedy, self.k * pairs)
        self.policy = FusedEpsilonGreedy([m.policy for m in members], self._greedy, batch_size)

    def _every_greedy(self) -> torch.Tensor:
        return masked_argmax(self.q.data, self.cell_allowed).reshape(-1)  # [K * N * G]

    def _greedy(self, td: TensorDictBase) -> torch.Tensor:
        self.q.sync()
        cells = td.get(("agents", "info", "cell_index"))  # [K * B, N]
        rows = (cells + self._pair_offset).reshape(-1)
        table = self._by_state.table(cells.numel())
        if table is not None:
            return table.index_select(0, rows).view(cells.shape)
        q = self.q.data.view(-1, self.n_actions).index_select(0, rows).view(*cells.shape, -1)
        return masked_argmax(q, td.get(("agents", "action_mask")))

    def _pairs(self, cells: torch.Tensor) -> torch.Tensor:
        """Flat (member, UAV, cell) rows of ``[K, M, N]`` cells: ``[K, M, N]``."""
        # The offsets as a whole [K, M, N] tensor, kept for the batch shape: adding two
        # tensors of one shape runs several times faster on CPU than broadcasting an [N]
        # offset over the 2-wide last axis.
        offset = self._batch_pair_offsets
        if offset is None or offset.shape != cells.shape:
            pairs = self.n_uavs * self.n_cells
            rows = self._uav * self.n_cells + self._members.view(-1, 1, 1) * pairs
            offset = self._batch_pair_offsets = rows.expand(cells.shape).contiguous()
        return cells + offset

    def _scaled_rewards(
        self, r: torch.Tensor, s2: torch.Tensor, pairs: torch.Tensor
    ) -> torch.Tensor:
        """``DecentralQ._scaled_rewards`` of every member: ``[K, M, N]``.

        ``pairs`` is ``_pairs(s2)``, made once for this and the bootstrap.
        """
        k, m, _ = s2.shape
        if self.visits is not None:
            joint_states = self.n_cells**self.n_uavs
            keys = from_digits(s2, self.n_cells) + self._members.unsqueeze(-1) * joint_states
            joint = count_in_order(self.visits.data.view(-1), keys.view(-1)).view(k, m)
        else:
            joint = torch.stack([mb.visits.add(s2[i]) for i, mb in enumerate(self.members)])
        marginal = count_in_order(self.marginal.data.view(-1), pairs.view(-1)).view_as(s2)
        return r * (joint.unsqueeze(-1).to(r.dtype) / marginal.to(r.dtype))

    def _best_next(self, pairs: torch.Tensor, allowed2: torch.Tensor) -> torch.Tensor:
        """``DecentralQ._best_next`` of every member at ``_pairs(s2)``: ``[K, M, N]``."""
        rows = pairs.view(-1)
        if self.n_uavs * self.n_cells <= pairs[0].numel():
            best = masked_max(self.q.data, self.cell_allowed).reshape(-1)
            return best.index_select(0, rows).view(pairs.shape)
        q = self.q.data.view(-1, self.n_actions).index_select(0, rows).view(*pairs.shape, -1)
        return masked_max(q, allowed2)

    def update(self, batch: TensorDictBase) -> list[dict[str, float]]:
        """``DecentralQ.update`` of every member on its rows of a ``[K * B, T]`` batch."""
        for part in (self.q, self.entry_updates, self.marginal, self.visits):
            if part is not None:
                part.sync()
        lead, k = self.members[0], self.k
        cfg = lead.cfg
        tm = per_member_time_major
        nxt = batch.get("next")
        q = self.q.data
        s = tm(batch.get(("agents", "info", "cell_index")), k)  # [K, M, N]
        a = tm(batch.get(("agents", "action")), k)
        r = tm(nxt.get(("agents", "reward")), k)[..., 0].to(q.dtype)
        s2 = tm(nxt.get(("agents", "info", "cell_index")), k)
        allowed2 = tm(nxt.get(("agents", "action_mask")), k)  # [K, M, N, A]
        cont = (~tm(nxt.get("terminated"), k)).to(q.dtype)  # [K, M, 1]
        pairs2 = self._pairs(s2)
        if self.scale_reward:
            r = self._scaled_rewards(r, s2, pairs2)
        target = r + cfg.gamma * cont * self._best_next(pairs2, allowed2)
        entries = self.n_uavs * self.n_cells * self.n_actions
        flat = (self._pairs(s) * self.n_actions + a).reshape(k, -1)  # [K, M * N]
        target = target.reshape(k, -1)
        td_error = target - q.view(-1).index_select(0, flat.view(-1)).view(flat.shape)
        steps = step_sizes(cfg, self.entry_updates.data.view(-1), flat)
        apply_sequentially(q.view(-1), flat, target, steps, entries)
        for member in self.members:
            member.updates += flat.shape[1]
        means = [
            torch.stack([row.abs().mean() for row in td_error.unbind(0)]),
            torch.stack([row.mean() for row in r.unbind(0)]),
        ]
        errors, scaled = (v.tolist() for v in means)
        seen = (
            (self.visits.data > 0).sum(-1).tolist()
            if self.visits is not None
            else [len(mb.visits) for mb in self.members]
        )
        return [
            {"td_error_abs": e, "scaled_reward": sr, "joint_states_seen": float(n)}
            for e, sr, n in zip(errors, scaled, seen, strict=True)
        ]


class FusedLinearSarsa(FusedLearners):
    """K ``LinearSarsa`` seeds as one: weights ``[K, F, A^N]``, one policy call, one update.

    The two synchronous steps of a batch (the transitions carried from the previous batch,
    then the batch's own) each run once for all members; a member's transitions are the ones
    it steps alone, in its order, and its weights, average reward and pending transitions
    change exactly as alone.
    """

    def __init__(self, members: list[Any], batch_size: int) -> None:
        super().__init__(members, batch_size)
        lead = members[0]
        self.cfg = lead.cfg
        self.features = lead.features
        self.n_uavs, self.n_cells, self.n_actions = lead.n_uavs, lead.n_cells, lead.n_actions
        self.n_joint = lead.n_joint
        self.w = _Stacked(members, lambda m: m.w, "w")
        self.avg_reward = _Stacked(members, lambda m: m.avg_reward, "avg_reward")
        device = self.w.data.device
        self.n_features = self.w.data.shape[1]
        self._members = torch.arange(self.k, device=device)
        self._row_member = self._members.repeat_interleave(batch_size)  # [K * B]
        self.n_states = self.n_cells**self.n_uavs
        self.joint_allowed = lead._joint_allowed
        self._by_state = GreedyByState(
            lambda: self.w.data, self._every_greedy, self.k * self.n_states
        )
        self.policy = FusedEpsilonGreedy([m.policy for m in members], self._greedy, batch_size)

    # ------------------------------------------------------------------ values
    def _q_values(self, cells: torch.Tensor, member: torch.Tensor) -> torch.Tensor:
        """``q(s, .)`` ``[M, A^N]`` of ``[M, N]`` cells, each from its member's weights."""
        active = self.features.active(cells) + (member * self.n_features).unsqueeze(-1)
        return F.embedding_bag(active, self.w.data.view(-1, self.n_joint), mode="sum")

    def _q_taken(self, cells: torch.Tensor, action: torch.Tensor, member: torch.Tensor):
        """``LinearSarsa._q_taken`` per member: ``[M]`` float64."""
        return self.w.data.view(-1)[self._flat(cells, action, member)].to(torch.float64).sum(-1)

    def _flat(self, cells: torch.Tensor, action: torch.Tensor, member: torch.Tensor):
        """Flat weight indices ``[M, n_active]`` of the active features and actions."""
        offset = member * (self.n_features * self.n_joint) + action
        return self.features.active(cells) * self.n_joint + offset.unsqueeze(-1)

    def _expected_value(self, cells: torch.Tensor, mask: torch.Tensor, member: torch.Tensor):
        """``LinearSarsa._expected_value`` per member: ``[M]`` float64."""
        q = self._q_values(cells, member).to(torch.float64)
        allowed = joint_mask(mask)
        best = q.masked_fill(~allowed, float("-inf")).amax(-1)
        mean = (q * allowed).sum(-1) / allowed.sum(-1)
        eps = [m.policy.epsilon for m in self.members]
        keep = torch.tensor([1.0 - e for e in eps], dtype=torch.float64, device=q.device)
        explore = torch.tensor(eps, dtype=torch.float64, device=q.device)
        return keep[member] * best + explore[member] * mean

    # ------------------------------------------------------------------ policy
    def _every_greedy(self) -> torch.Tensor:
        assert self.joint_allowed is not None
        g, n = self.n_cells, self.n_uavs
        cells = to_digits(torch.arange(self.n_states, device=self.w.data.device), n, g)
        member = self._members.repeat_interleave(self.n_states)
        q = self._q_values(cells.repeat(self.k, 1), member)
        allowed = self.joint_allowed.repeat(self.k, 1)
        return split_joint(masked_argmax(q, allowed), n, self.n_actions)  # [K * G^N, N]

    def _greedy(self, td: TensorDictBase) -> torch.Tensor:
        self.w.sync()
        cells = td.get(("agents", "info", "cell_index"))  # [K * B, N]
        rows = cells.shape[0]
        table = None if self.joint_allowed is None else self._by_state.table(rows)
        if table is not None:
            joint = from_digits(cells, self.n_cells) + self._row_member * self.n_states
            return table.index_select(0, joint).view(rows, self.n_uavs)
        q = self._q_values(cells, self._row_member)
        best = masked_argmax(q, joint_mask(td.get(("agents", "action_mask"))))
        return split_joint(best, self.n_uavs, self.n_actions)

    # ------------------------------------------------------------------ learning
    def _step(
        self,
        cells: torch.Tensor,
        action: torch.Tensor,
        reward: torch.Tensor,
        next_value: torch.Tensor,
        member: torch.Tensor,
    ) -> torch.Tensor:
        """``LinearSarsa._step`` of every member's ``[M_k]`` transitions (member-major)."""
        if action.numel() == 0:
            return reward.new_zeros(0)
        cfg, n = self.cfg, self.features.n_active
        w, avg = self.w.data, self.avg_reward.data
        q = self._q_taken(cells, action, member)
        if cfg.variant == "differential":
            delta = reward - avg.index_select(0, member) + next_value - q
        else:
            delta = reward + cfg.gamma * next_value - q
        flat = self._flat(cells, action, member).reshape(-1)
        per_weight = (delta / n).repeat_interleave(n)
        sizes = torch.bincount(member, minlength=self.k).tolist()
        deltas = delta.split(sizes)
        if cfg.batch_step == "repeat_aware":
            unique, inverse, counts, _, _ = unique_counts(flat, w.numel())
            total = torch.zeros(unique.numel(), dtype=torch.float64, device=flat.device)
            total.index_add_(0, inverse, per_weight.to(torch.float64))
            c = counts.to(torch.float64)
            owner = torch.div(unique, w[0].numel(), rounding_mode="floor")
            parts = c.split(torch.bincount(owner, minlength=self.k).tolist())
            gain = torch.cat([repeat_gain(part, cfg.alpha) for part in parts])
            w.view(-1).index_add_(0, unique, (gain * total / c).to(w.dtype))
            if cfg.variant == "differential":
                for i, d in enumerate(deltas):
                    if d.numel():
                        m = torch.tensor(float(d.numel()), dtype=torch.float64, device=d.device)
                        avg[i] += repeat_gain(m, cfg.beta) * d.mean()
        else:
            w.view(-1).index_add_(0, flat, (cfg.alpha * per_weight).to(w.dtype))
            if cfg.variant == "differential":
                for i, d in enumerate(deltas):
                    if d.numel():
                        avg[i] += cfg.beta * d.sum()
        for m, size in zip(self.members, sizes, strict=True):
            m.updates += size
        return delta

    def _pending(self, cells: torch.Tensor, act: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """The members' carried transitions, stacked: cells, action, reward, bootstrap, member.

        A member with none carries no rows. Raises as ``LinearSarsa.update`` does when a
        batch does not continue the previous one.
        """
        b = self.batch_size
        rows = torch.zeros(self.k * b, dtype=torch.bool, device=cells.device)
        p_cells = torch.zeros_like(cells[:, 0])
        p_action = torch.zeros_like(act[:, 0])
        p_reward = torch.zeros(self.k * b, dtype=torch.float64, device=cells.device)
        for i, member in enumerate(self.members):
            p = member.pending
            if p is None:
                continue
            part = slice(i * b, (i + 1) * b)
            if not torch.equal(p["next_cells"], cells[part, 0]):
                raise RuntimeError(
                    "this batch does not continue the previous one: the pending transitions "
                    "need the same env copies, stepped on (one collector, B and T unchanged)"
                )
            rows[part], p_cells[part] = p["rows"], p["cells"]
            p_action[part], p_reward[part] = p["action"], p["reward"]
        nv = self._q_taken(cells[rows, 0], act[rows, 0], self._row_member[rows])
        return p_cells[rows], p_action[rows], p_reward[rows], nv, self._row_member[rows]

    def update(self, batch: TensorDictBase) -> list[dict[str, float]]:
        """``LinearSarsa.update`` of every member on its rows of a ``[K * B, T]`` batch."""
        self.w.sync()
        self.avg_reward.sync()
        k, b = self.k, self.batch_size
        nxt = batch.get("next")
        cells = batch.get(("agents", "info", "cell_index"))  # [K * B, T, N]
        act = joint_action(batch.get(("agents", "action")), self.n_actions)  # [K * B, T]
        reward = nxt.get("reward")[..., 0].to(torch.float64)
        cells2 = nxt.get(("agents", "info", "cell_index"))
        mask2 = nxt.get(("agents", "action_mask"))
        done = nxt.get("done")[..., 0]
        cont = (~nxt.get("terminated")[..., 0]).to(torch.float64)
        t = batch.shape[1]
        member = self._row_member.unsqueeze(-1).expand(-1, t)  # [K * B, T]
        pending = self._pending(cells, act)
        carried, carried_member = self._step(*pending), pending[-1]
        next_act = torch.roll(act, -1, dims=1)
        next_value = torch.zeros_like(reward)
        on = ~done
        on[:, -1] = False
        next_value[on] = self._q_taken(cells2[on], next_act[on], member[on])
        next_value[done] = self._expected_value(cells2[done], mask2[done], member[done])
        ready = done.clone()
        ready[:, : t - 1] = True
        tm = per_member_time_major
        rows = tm(ready, k)
        own_member = tm(member, k)[rows]
        own = self._step(
            tm(cells, k)[rows],
            tm(act, k)[rows],
            tm(reward, k)[rows],
            tm(next_value * cont, k)[rows],
            own_member,
        )
        last = ~done[:, -1]
        for i, m in enumerate(self.members):
            part = slice(i * b, (i + 1) * b)
            m.pending = {
                "cells": cells[part, -1].clone(),
                "action": act[part, -1].clone(),
                "reward": reward[part, -1].clone(),
                "next_cells": cells2[part, -1].clone(),
                "rows": last[part].clone(),
            }
            if not bool(last[part].any()):
                m.pending = None
        metrics = []
        for i in range(k):
            delta = torch.cat([carried[carried_member == i], own[own_member == i]])
            metrics.append(
                {
                    "td_error_abs": delta.abs().mean().item() if delta.numel() else 0.0,
                    "avg_reward": float(self.avg_reward.data[i]),
                }
            )
        return metrics
