"""Centralized semi-gradient n-step Sarsa with linear action values over sparse binary features.

The paper (section II-C) points to Sutton & Barto's chapters 9-11 for more UAVs than a joint table
can hold. This learner keeps the centralized control of section II (one controller, the joint
action of eq. 4, the team reward of eq. 7) and replaces the table by a linear function of a few
active binary features of the joint state (``deepnoma.agents.linear_common``): chapter 10's
episodic and differential semi-gradient Sarsa, one-step (10.1, 10.3) or n-step (10.2, 10.5).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import torch
from pydantic import BaseModel
from tensordict import TensorDictBase

from deepnoma.actions import joint_action_mask, joint_actions
from deepnoma.agents.linear_common import (
    LinearJointLearner,
    StateFeatures,
    repeat_aware_increments,
)
from deepnoma.agents.q_table import member_time_major
from deepnoma.agents.tabular_ops import repeat_gain
from deepnoma.approx.rules import n_step_return
from deepnoma.config.schema import LinearSarsaConfig
from deepnoma.envs.simulator import NomaSimulator

__all__ = ["LinearSarsa", "StateFeatures", "repeat_aware_increments"]


class _Extended:
    """Each copy's pending transitions followed by a batch's: ``[K * B, L = n + T]`` slots.

    Position ``p < n`` is the ``p``-th of the ``n`` pending slots (right-aligned: the valid ones
    end at ``n - 1``), position ``n + t`` the batch's slot ``t``.
    """

    def __init__(self, **parts: torch.Tensor) -> None:
        self.cells: torch.Tensor = parts["cells"]  # [KB, L, N]
        self.act: torch.Tensor = parts["act"]  # [KB, L] joint actions
        self.reward: torch.Tensor = parts["reward"]  # [KB, L] float64
        self.next_cells: torch.Tensor = parts["next_cells"]  # [KB, L, N] cells of S_{t+1}
        self.done: torch.Tensor = parts["done"]  # [KB, L] the episode ends after the slot
        self.cont: torch.Tensor = parts["cont"]  # [KB, L] float64, 0 where S_{t+1} terminal
        self.valid: torch.Tensor = parts["valid"]  # [KB, L] a transition awaits its update
        self.mask2: torch.Tensor = parts["mask2"]  # [KB, T, N, A] the batch's next masks


class LinearSarsa(LinearJointLearner):
    """Centralized semi-gradient n-step Sarsa, linear in joint actions (Sutton & Barto, ch. 10).

    The values, features, step size, batched step and exploration are
    ``LinearJointLearner``'s. With one UAV and one-hot features the learner is tabular Sarsa
    (plus a per-action bias).

    **Updates** (``G`` and ``delta`` from the weights before the step; ``grad q(s, a) = x(s,
    a)``), for ``n = n_steps``:

    * ``variant=differential`` (the default; 10.3 for ``n = 1``, 10.5's differential
      semi-gradient n-step Sarsa otherwise; the task is continuing):
      ``delta = sum_{i=1..h} (R_{t+i} - avg_r) + q(S_{t+h}, A_{t+h}) - q(S_t, A_t)``,
      ``avg_r += beta * delta``.
    * ``variant=discounted`` (10.1's episodic semi-gradient Sarsa, 10.2's n-step form, with a
      discount for the continuing task): ``delta = G_{t:t+h} - q(S_t, A_t)`` with
      ``G_{t:t+h} = R_{t+1} + ... + gamma^{h-1} R_{t+h} + gamma^h q(S_{t+h}, A_{t+h})``.

    and ``W[k, A_t] += (alpha / n_active) * delta`` for every active ``k``. ``h = n``, or fewer
    where the episode ends inside the window: the returns are
    ``deepnoma.approx.rules.n_step_return`` (for the differential one, of the rewards less
    ``avg_r``, undiscounted), so ``n_steps=1`` is the one-step rule, bit for bit as it was before
    ``n_steps`` existed. Episodes end by truncation only: the update bootstraps through it, and
    never through a (nonexistent) termination.

    **The bootstrap action** ``A_{t+h}`` is the one the behaviour policy took: a transition's
    update waits until its window is complete, which for the last ``n`` slots of a ``[B, T]``
    batch is in a later batch. These pending transitions (at most ``n`` per copy) are part of
    each member's state, so the result is exact and a resumed run continues it bit for bit. At a
    truncation inside the window no action is ever taken at the state the episode was cut at
    (the env resets): there the target bootstraps from the expected Sarsa value
    ``(1 - eps) max_a q(s, a) + eps mean_a q(s, a)`` over the allowed joint actions, the
    expectation of the action the epsilon-greedy policy would have drawn.

    **Batched step.** One ``update`` applies its synchronous steps in order: first the pending
    transitions whose windows this batch completes, oldest first (one step per window position,
    every copy's together: ``n_steps=1`` has one), then this batch's own ready ones (in
    sequential order, see ``member_time_major``), each with every ``delta`` computed from the
    weights (and ``avg_r``) before that step. Weights move as ``LinearJointLearner._apply`` says;
    ``avg_r``, a parameter touched by every transition of a step, moves with
    ``batch_step=repeat_aware`` by ``repeat_gain(c, beta h)`` times the mean of its ``c``
    corrections ``delta / h`` (``h`` a window's length, ``h`` its mean over the step): a window's
    ``delta`` falls by ``h`` where ``avg_r`` rises by one, so ``c`` sequential steps of
    ``beta delta`` on a fixed target shrink the remaining correction by ``1 - beta h`` each, and
    this is their total, never past the mean correction (with ``n_steps=1`` it is
    ``repeat_gain(c, beta)`` times the mean error; moving ``avg_r`` by the mean ``delta``
    instead would overshoot ``h``-fold and diverge for ``h > 2`` with many copies). With
    ``batch_step=sum`` it moves by ``beta`` times the sum of the errors. The rule weighs the
    ``c`` transitions alike: an
    order-weighted mix (what a sequential pass with fixed targets gives) let ``avg_r`` follow
    the last ~``1 / beta`` transitions of the batch, the truncated ones of its final slot, and
    drifted far from the true average reward on tiny_1uav. With many copies ``avg_r`` thus moves
    to the batch's mean correction each batch, whatever ``beta``; ``beta`` matters in small
    batches and sequential mode. ``mode=sequential`` (``train.envs=1``, one slot per batch) makes
    every step hold one transition, which is the textbook algorithm step for step (at an
    episode's end, the window's last updates one after another), except that a truncated
    window's target is the expected Sarsa value above.

    Args:
        cfg: Hyper-parameters.
        sim: The simulator the agent acts in (grid size, N, A).
        seeds: One exploration seed per member (an int: one member).
    """

    name: ClassVar[str] = "linear_sarsa"
    label: ClassVar[str] = "Linear Sarsa"
    config_class: ClassVar[type[BaseModel]] = LinearSarsaConfig

    def __init__(
        self, cfg: LinearSarsaConfig, sim: NomaSimulator, seeds: int | Sequence[int]
    ) -> None:
        super().__init__(cfg, sim, seeds)
        self.avg_reward = torch.zeros(self.n_members, dtype=torch.float64, device=sim.device)
        # Per member, the transitions awaiting the rest of their window (see ``state_dict``).
        self.pending: list[dict[str, torch.Tensor] | None] = [None] * self.n_members

    # ------------------------------------------------------------------ values
    def _expected_value(self, cells: torch.Tensor, mask: torch.Tensor, member: torch.Tensor):
        """Expected Sarsa value ``[M]`` float64 of the epsilon-greedy policy at ``[M, N]`` cells."""
        q = self._q_values(cells, member).to(torch.float64)
        allowed = joint_action_mask(mask)
        best = q.masked_fill(~allowed, float("-inf")).amax(-1)
        mean = (q * allowed).sum(-1) / allowed.sum(-1)
        eps = self.policy.epsilon
        return (1.0 - eps) * best + eps * mean

    # ------------------------------------------------------------------ learning
    def _step(
        self,
        cells: torch.Tensor,
        action: torch.Tensor,
        rewards: torch.Tensor,
        next_values: torch.Tensor,
        stops: torch.Tensor,
        member: torch.Tensor,
    ) -> torch.Tensor:
        """One synchronous semi-gradient n-step Sarsa step on ``M`` transitions (member-major).

        Args:
            cells: ``[M, N]`` cells of ``S_t``.
            action: ``[M]`` joint actions ``A_t``.
            rewards: ``[M, n]`` float64 ``R_{t+1} .. R_{t+n}`` (any finite value after a stop).
            next_values: ``[M, n]`` float64: the bootstrap ``q(S_{t+h}, A_{t+h})`` (or its
                expectation) at the window's end ``h - 1``, computed from the current weights
                (the other entries are not read).
            stops: ``[M, n]`` bool, True at the window's end (``n_step_return``'s ``stops``).
            member: ``[M]`` each transition's member (non-decreasing).

        Returns:
            ``[M]`` float64 errors ``delta``.
        """
        if action.numel() == 0:
            return rewards.new_zeros(0)
        cfg, n = self.cfg, self.features.n_active
        w, avg = self.w, self.avg_reward
        active = self._flat(cells, action, member)  # [M, n]
        q = self._q_at(active)
        if cfg.variant == "differential":
            excess = rewards - avg.index_select(0, member).unsqueeze(-1)
            delta = n_step_return(excess, next_values, 1.0, stops) - q
        else:
            delta = n_step_return(rewards, next_values, cfg.gamma, stops) - q
        flat = active.reshape(-1)
        per_weight = (delta / n).repeat_interleave(n)
        sizes = torch.bincount(member, minlength=self.n_members).tolist()
        deltas = delta.split(sizes)
        self._apply(w, flat, per_weight, cfg.alpha)
        if cfg.variant == "differential":  # one parameter touched by all its transitions
            # Each window's length h: delta falls by h where avg_r rises by 1.
            length = (stops.to(torch.int8).argmax(-1) + 1).to(torch.float64).split(sizes)
            for i, (d, h) in enumerate(zip(deltas, length, strict=True)):
                if not d.numel():
                    continue
                if cfg.batch_step == "repeat_aware":
                    m = torch.tensor(float(d.numel()), dtype=torch.float64, device=d.device)
                    avg[i] += repeat_gain(m, cfg.beta * float(h.mean())) * (d / h).mean()
                else:
                    avg[i] += cfg.beta * d.sum()
        self.updates = [u + size for u, size in zip(self.updates, sizes, strict=True)]
        return delta

    def _extend(self, batch: TensorDictBase) -> _Extended:
        """The pending slots of every copy, then the batch's: ``_Extended``.

        Raises:
            RuntimeError: If a batch does not continue the previous one.
        """
        n = self.cfg.n_steps
        nxt = batch.get("next")
        cells = batch.get(("agents", "info", "cell_index"))  # [K * B, T, N]
        act = joint_actions(batch.get(("agents", "action")), self.n_actions)  # [K * B, T]
        kb = cells.shape[0]
        b = kb // self.n_members
        p_cells = cells.new_zeros(kb, n, cells.shape[-1])
        p_next = torch.zeros_like(p_cells)
        p_act = act.new_zeros(kb, n)
        p_reward = torch.zeros(kb, n, dtype=torch.float64, device=cells.device)
        p_valid = torch.zeros(kb, n, dtype=torch.bool, device=cells.device)
        for i, p in enumerate(self.pending):
            if p is None:
                continue
            part = slice(i * b, (i + 1) * b)
            window = self._window(p)
            rows = window["rows"].any(-1)
            if not torch.equal(window["next_cells"][rows, -1], cells[part][rows, 0]):
                raise RuntimeError(
                    "this batch does not continue the previous one: the pending transitions "
                    "need the same env copies, stepped on (one collector, B and T unchanged)"
                )
            p_cells[part], p_next[part] = window["cells"], window["next_cells"]
            p_act[part], p_reward[part] = window["action"], window["reward"]
            p_valid[part] = window["rows"]
        done = nxt.get("done")[..., 0]
        return _Extended(
            cells=torch.cat([p_cells, cells], 1),
            act=torch.cat([p_act, act], 1),
            reward=torch.cat([p_reward, nxt.get("reward")[..., 0].to(torch.float64)], 1),  # eq. 7
            next_cells=torch.cat([p_next, nxt.get(("agents", "info", "cell_index"))], 1),
            done=torch.cat([torch.zeros_like(p_valid), done], 1),
            cont=torch.cat(
                [torch.ones_like(p_reward), (~nxt.get("terminated")[..., 0]).to(torch.float64)], 1
            ),
            valid=torch.cat([p_valid, torch.ones_like(done)], 1),
            mask2=nxt.get(("agents", "action_mask")),
        )

    def _window(self, p: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """A member's pending slots with their window axis ``[B, n, ...]`` (see ``state_dict``)."""
        if self.cfg.n_steps > 1:
            return p
        return {key: v.unsqueeze(1) for key, v in p.items()}

    def _targets(
        self, ext: _Extended, end: torch.Tensor, at: torch.Tensor
    ) -> tuple[torch.Tensor, ...]:
        """``_step``'s arguments for the windows starting at the slots ``at`` ``[M]``.

        ``at`` indexes ``ext``'s ``[K * B, L]`` slots flat (``row * L + position``): one
        ``index_select`` per field, where a pair of index tensors costs several times more. The
        bootstrap at each window's end ``at + end`` is computed here, from the current weights:
        the expected Sarsa value where the episode was cut there, else ``q`` of the next slot's
        state and action.
        """
        n = self.cfg.n_steps
        kb, length = ext.act.shape
        member = at // (kb // self.n_members * length)
        off = end.view(-1).index_select(0, at)  # [M] the window's last step
        last = at + off
        cut = ext.done.view(-1).index_select(0, last)
        next_cells = ext.next_cells.view(kb * length, -1)
        boot = torch.zeros(at.shape[0], dtype=torch.float64, device=at.device)
        if bool(cut.any()):
            e = last[cut]
            # mask2 holds the batch's slots only: row r's position p is its slot p - n.
            masks = ext.mask2.flatten(0, 1).index_select(0, e - n * (e // length + 1))
            boot[cut] = self._expected_value(next_cells.index_select(0, e), masks, member[cut])
        on = ~cut
        if bool(on.any()):
            e = last[on]  # a window that is not cut ends before its row's last slot
            act = ext.act.view(-1).index_select(0, e + 1)
            boot[on] = self._q_taken(next_cells.index_select(0, e), act, member[on])
        boot = boot * ext.cont.view(-1).index_select(0, last)
        steps = torch.arange(n, device=at.device)
        # Slots past a window's end are read (in range) but replaced by 0 below.
        position = (at.unsqueeze(-1) + steps).clamp(max=kb * length - 1)  # [M, n]
        rewards = ext.reward.view(-1).index_select(0, position.view(-1)).view(position.shape)
        rewards = torch.where(steps <= off.unsqueeze(-1), rewards, 0.0)  # finite after the end
        at_end = steps == off.unsqueeze(-1)  # [M, n]
        next_values = torch.where(at_end, boot.unsqueeze(-1), 0.0)
        return (
            ext.cells.view(kb * length, -1).index_select(0, at),
            ext.act.view(-1).index_select(0, at),
            rewards,
            next_values,
            at_end,
            member,
        )

    def update(self, batch: TensorDictBase) -> list[dict[str, float]]:
        """Learn from a ``[K * B, T]`` collector batch (see the class docstring for the order).

        Steps the pending transitions whose windows this batch completes (position by
        position, oldest first), then every transition of this batch whose window is complete
        (it reaches ``n`` slots further within the batch, or the episode ends inside it), and
        keeps the rest pending.
        """
        k, n = self.n_members, self.cfg.n_steps
        ext = self._extend(batch)
        kb, length = ext.act.shape
        # Each window's end: its first stop, else its n-th step; complete when that is known.
        pad = ext.done.new_zeros(kb, n)
        stops = torch.cat([ext.done, pad], 1).unfold(1, n, 1)[:, :length]  # [KB, L, n]
        stopped = stops.any(-1)
        end = torch.where(stopped, stops.to(torch.int8).argmax(-1), n - 1)  # [KB, L]
        position = torch.arange(length, device=ext.act.device)
        ready = ext.valid & (stopped | (position + n <= length - 1))
        carried: list[tuple[torch.Tensor, torch.Tensor]] = []
        for j in range(n):  # the pending windows, oldest first
            rows = ready[:, j].nonzero().squeeze(-1)
            args = self._targets(ext, end, rows * length + j)
            carried.append((self._step(*args), args[-1]))
        # The batch's own, in sequential order (slot by slot, copy by copy, per member).
        slots = torch.arange(kb * length, device=ext.act.device).view(kb, length)[:, n:]
        sel = member_time_major(ready[:, n:].contiguous(), k)
        args = self._targets(ext, end, member_time_major(slots, k)[sel])
        own_delta, own_member = self._step(*args), args[-1]
        waiting = ext.valid & ~ready
        b = kb // k
        for i in range(k):
            part = slice(i * b, (i + 1) * b)
            keep = waiting[part, length - n :]
            if not bool(keep.any()):
                self.pending[i] = None
                continue
            window = {
                "cells": ext.cells[part, length - n :].clone(),
                "action": ext.act[part, length - n :].clone(),
                "reward": ext.reward[part, length - n :].clone(),
                "next_cells": ext.next_cells[part, length - n :].clone(),
                "rows": keep.clone(),
            }
            self.pending[i] = window if n > 1 else {key: v[:, 0] for key, v in window.items()}
        self._changed()
        metrics = []
        for i in range(k):
            parts = [d[m == i] for d, m in carried] + [own_delta[own_member == i]]
            delta = torch.cat(parts)
            metrics.append(
                {
                    "td_error_abs": delta.abs().mean().item() if delta.numel() else 0.0,
                    "avg_reward": float(self.avg_reward[i]),
                }
            )
        return metrics

    # ------------------------------------------------------------------ state
    def state_dict(self, member: int = 0) -> dict[str, Any]:
        """Weights, average reward, pending transitions, counts, exploration generator, epsilon.

        ``pending`` is None or the copies' last ``n_steps`` slots: ``cells`` and ``next_cells``
        ``[B, n, N]``, ``action`` and ``reward`` ``[B, n]`` and ``rows`` ``[B, n]`` (which of
        them await their update), without the window axis when ``n_steps=1``.
        """
        p = self.pending[member]
        return {
            **self._common_state(member),
            "avg_reward": self.avg_reward[member].clone(),
            "pending": None if p is None else {key: v.clone() for key, v in p.items()},
        }

    def load_state_dict(self, state: dict[str, Any], member: int = 0) -> None:
        """Restore ``state_dict(member)`` into member ``member``."""
        self.avg_reward[member].copy_(state["avg_reward"])
        p = state["pending"]
        self.pending[member] = None if p is None else {key: v.clone() for key, v in p.items()}
        self._load_common(state, member)

    def tables(self, member: int = 0) -> dict[str, torch.Tensor]:
        """``w`` ``[F, A^N]`` (rows: ``StateFeatures`` indices) and ``avg_reward`` ``[]``."""
        return {"w": self.w[member], "avg_reward": self.avg_reward[member]}
