"""What the centralized linear joint-action learners share: features, values, policy, steps.

The paper (section II-C) points to Sutton & Barto's chapters 9-11 for more UAVs than a joint table
can hold. Its centralized control (one controller, the joint action of eq. 4, the team reward of
eq. 7) with a linear function of a few active binary features of the joint state in place of the
table is what ``linear_sarsa`` (chapter 10, on-policy), ``linear_q`` (semi-gradient Q-learning,
off-policy) and ``greedy_gq`` (Greedy-GQ, off-policy with a gradient correction) learn. This
module holds what they share: the features (``StateFeatures``), the batched step of sparse
weights (``repeat_aware_increments``) and ``LinearJointLearner``, the K-member learner that
holds the weights, acts epsilon-greedily on them, and gives its greedy policy and joint table.
Each learner adds its own rule (``update``) and state.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar, Literal

import torch
import torch.nn.functional as F
from pydantic import BaseModel
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from deepnoma.actions import (
    from_digits,
    joint_action_mask,
    joint_state_mask,
    split_joint_actions,
    to_digits,
)
from deepnoma.agents.base import Agent, EpsilonGreedy, GreedyPolicy
from deepnoma.agents.q_table import as_seeds
from deepnoma.agents.tabular_ops import masked_argmax, repeat_gain, unique_counts
from deepnoma.approx.features import StateFeatures
from deepnoma.config.schema import ScenarioConfig, TrainConfig
from deepnoma.envs.simulator import NomaSimulator
from deepnoma.schedules import epsilon_at

__all__ = ["LinearJointLearner", "StateFeatures", "repeat_aware_increments"]

KEYS = [("agents", "info", "cell_index"), ("agents", "action_mask")]
"""What the linear learners' policies read."""
_GREEDY_TABLE_MAX = 2**24  # joint-state masks kept for the greedy table (16 MiB at most)
# joint_q() builds a dense [G^N, A^N] table: the size value iteration accepts.
_MAX_JOINT_Q = 50_000_000


def repeat_aware_increments(
    index: torch.Tensor,
    value: torch.Tensor,
    step: float,
    bound: int | None = None,
    entries_per_member: int | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Increments of parameters that several transitions of one synchronous step touch.

    Parameter ``j``, touched ``c_j`` times with corrections ``v_m``, moves by
    ``(1 - (1 - step)^c_j) * mean_m v_m``. For ``c_j = 1`` that is the plain ``step * v``. For
    ``c_j`` equal corrections it is what ``c_j`` sequential steps give when each step shrinks
    the remaining correction by ``(1 - step)``, as it does for a transition repeated with a
    fixed target (its ``q(s, a)`` moves by ``alpha`` of the error per step). Unlike the plain sum
    (``c_j * step * mean v``) it never moves a parameter past its mean correction, however many
    copies the batch holds, and it weighs every transition alike (no bias toward the copies
    that come last in the batch).

    Args:
        index: ``[M]`` int64 parameter indices (K members' disjoint, member k's in
            ``k E .. (k + 1) E - 1`` with ``E = entries_per_member``).
        value: ``[M]`` corrections (float).
        step: Per-occurrence step in (0, 1].
        bound: The number of parameters, when known (a faster sort; see ``stable_sort``).
        entries_per_member: E, when the parameters are K members': the gains are computed per
            member, as each member alone computes them (a transcendental function's vectorized
            and scalar code can round differently, so an element's position matters).

    Returns:
        ``(unique [U], increment [U])``: the distinct parameters and their float64 increments.
    """
    unique, inverse, counts, _, _ = unique_counts(index, bound)
    total = torch.zeros(unique.numel(), dtype=torch.float64, device=index.device)
    total.index_add_(0, inverse, value.to(torch.float64))
    c = counts.to(torch.float64)
    if entries_per_member is None:
        gain = repeat_gain(c, step)
    else:
        owner = torch.div(unique, entries_per_member, rounding_mode="floor")
        parts = c.split(torch.bincount(owner).tolist())
        gain = torch.cat([repeat_gain(part, step) for part in parts])
    return unique, gain * total / c


class LinearJointLearner(Agent):
    """K members' linear joint-action values ``q(s, a) = w_a . x(s)``, acting epsilon-greedily.

    The base of the centralized linear learners (``LinearSarsa``, ``LinearQLearning``,
    ``GreedyGQ``): each adds its ``update`` and its own state; everything else is here.

    **Value function.** ``q(s, a) = w_a . x(s)``: one weight vector per joint action ``a`` (eq. 4,
    ``A^N <= 625`` for ``N <= 4``) over the sparse binary state features ``x(s)`` of
    ``StateFeatures`` (each UAV's cell or tiles, the clipped offset and the coarse regions of
    each pair, a bias). This is the "stacked" state-action feature ``x(s, a) = e_a (x) x(s)`` of
    Sutton & Barto 10.1. It is chosen over factored state-action features (e.g. UAV i's cell
    with its own move) because the value of a joint move depends on all the moves together:
    collision avoidance needs the pair offset crossed with both UAVs' moves, which the stacked
    form has and a factored one does not. The weights are stored feature-major, ``W``
    ``[F, A^N]`` per member (``w [K, F, A^N]``), so that ``q(s, .) = sum_{k active} W[k]`` sums
    ``n_active`` rows and ``q(s, a)`` gathers ``n_active`` entries: no dense product with the
    ``F``-long one-hot vector (n4_uav with the defaults: ``F = 9495``, ``n_active = 17``, ``W``
    2.4M floats). With one UAV and one-hot features the values are a table (plus a per-action
    bias).

    Why these features: the cells give each UAV's position exactly (``tiles`` trade some of that
    for generalization to nearby cells, which helps on the 40x20 grid where most cells are
    rarely visited); the clipped pair offset resolves every collision one joint move away; the
    pair regions let one UAV's move depend coarsely on where the others are (on paper_2uav they
    send the second UAV to the other cluster instead of both sitting between the clusters); the
    bias carries the common part of each joint action's value. All are binary with a fixed
    number active, so an update touches ``n_active`` weights per feature vector.

    **Step size.** A rule's step on ``q(s, a)`` is applied as ``alpha / n_active`` to each of its
    ``n_active`` active weights: the usual step for binary features with a fixed number active
    (9.5.4, ``alpha = 1 / (tau E[x^T x])``), so that ``q(s, a)`` itself moves by ``alpha`` times
    the rule's correction. In the dense form of ``deepnoma.approx.rules`` (binary ``x``) that is
    the rule with step ``alpha / n_active``.

    **Batched step** (``_apply``). A weight touched by ``c`` transitions of one synchronous step
    moves as in ``repeat_aware_increments`` (``batch_step=repeat_aware``): by the plain step when
    ``c = 1``, by ``(1 - (1 - step)^c)`` times the mean of its ``c`` corrections otherwise, never
    past that mean; ``batch_step=sum`` adds the ``c`` plain steps (the literal synchronous
    semi-gradient step, which overshoots once ``c * alpha / n_active`` exceeds 2). In sequential
    mode every step holds one transition, so both are the textbook step.

    **Exploration.** Epsilon-greedy over the allowed joint actions only (``EpsilonGreedy``), with
    the greedy action the masked argmax of ``q(s, .)`` (ties to the lowest joint action); in
    sequential mode from counter streams, as the tabular learners' sequential runs.

    **Reward scale.** None is applied, and none is needed: from zero weights every iterate of
    these rules is linear in the rewards (targets, maxima, expectations and steps are all
    positively homogeneous), so scaling the rewards would scale ``q`` and change no action.

    Args:
        cfg: Hyper-parameters (the feature keys, ``epsilon``, ``alpha``, ``batch_step``,
            ``mode`` and ``dtype`` are read here).
        sim: The simulator the agent acts in (grid size, N, A).
        seeds: One exploration seed per member (an int: one member).
    """

    policy: EpsilonGreedy
    has_joint_q: ClassVar[bool] = True
    reads: ClassVar[tuple[tuple[str, ...], ...] | None] = (
        ("agents", "info", "cell_index"),
        ("agents", "action_mask"),
    )
    max_joint_actions: ClassVar[int] = 5**4
    """Most joint actions ``A^N`` it accepts (N <= 4, hover included): one weight row each."""

    @classmethod
    def check(cls, scenario: ScenarioConfig, cfg: BaseModel, train: TrainConfig) -> list[str]:
        """Refuse more than ``max_joint_actions`` joint actions."""
        a, n = scenario.n_actions, scenario.n_uavs
        if a**n <= cls.max_joint_actions:
            return []
        return [
            f"agent={cls.name} keeps one weight vector per joint action: "
            f"{a}^{n} = {a**n}, above {cls.max_joint_actions} "
            "(N <= 4): use agent=decentral_q, idqn, vdn or qmix"
        ]

    def __init__(self, cfg: Any, sim: NomaSimulator, seeds: int | Sequence[int]) -> None:
        seeds = as_seeds(seeds)
        self.cfg = cfg
        self.n_members = k = len(seeds)
        self.n_uavs, self.n_actions, self.n_cells = sim.n_uavs, sim.n_actions, sim.n_cells
        self.n_joint = sim.n_actions**sim.n_uavs
        self.features = StateFeatures(
            sim.nx,
            sim.ny,
            sim.n_uavs,
            cfg.features,
            cfg.relative_clip,
            cfg.tile_width,
            cfg.n_tilings,
            cfg.pair_regions,
            sim.device,
        )
        self.dtype = torch.float32 if cfg.dtype == "float32" else torch.float64
        dev = sim.device
        self.n_features = self.features.n_features
        self.w = torch.zeros(k, self.n_features, self.n_joint, dtype=self.dtype, device=dev)
        # As the tabular learners'.
        streams: Literal["torch", "counter"] = "counter" if cfg.sequential else "torch"
        self.policy = EpsilonGreedy(self._explore_greedy, KEYS, False, seeds, dev, streams)
        self.n_states = self.n_cells**self.n_uavs
        self._joint_allowed: torch.Tensor | None = None
        if self.n_states * self.n_joint <= _GREEDY_TABLE_MAX:
            self._joint_allowed = joint_state_mask(sim.allowed, self.n_uavs)  # [G^N, A^N]
        self._members = torch.arange(k, device=dev)
        # The greedy action of every (member, joint state), when it pays: made again after
        # every change of the weights (``update``, ``load_state_dict`` drop it) once the
        # states asked since the change reach half the states, or at once when the ones asked
        # between the previous two changes did. Only speed depends on this: a state's greedy
        # action is the same computed alone or among every state.
        self._greedy_table: torch.Tensor | None = None
        self._asked = 0  # states asked since the weights last changed
        self._asked_before = 0  # states asked between the previous two changes
        self.updates = [0] * k

    # ------------------------------------------------------------------ values
    def _q_values(self, cells: torch.Tensor, member: torch.Tensor) -> torch.Tensor:
        """``q(s, .)`` ``[M, A^N]`` of ``[M, N]`` cells, each from its member's weights."""
        active = self.features.active(cells)
        if self.n_members > 1:
            active = active + (member * self.n_features).unsqueeze(-1)
        # Sum of the active weight rows without materializing [M, n_active, A^N] (4x faster
        # than gather-and-sum on CPU for n4_uav).
        return F.embedding_bag(active, self.w.view(-1, self.n_joint), mode="sum")

    def q_values(self, cells: torch.Tensor, member: int = 0) -> torch.Tensor:
        """``q(s, .)`` of member's joint states: ``[..., N]`` cells to ``[..., A^N]``."""
        lead = cells.shape[:-1]
        flat = cells.reshape(-1, self.n_uavs)
        owner = torch.full((flat.shape[0],), member, dtype=torch.long, device=cells.device)
        return self._q_values(flat, owner).view(*lead, self.n_joint)

    def _flat(self, cells: torch.Tensor, action: torch.Tensor, member: torch.Tensor):
        """Flat weight indices ``[M, n_active]`` of the active features and actions."""
        offset = member * (self.n_features * self.n_joint) + action
        return self.features.active(cells) * self.n_joint + offset.unsqueeze(-1)

    def _q_taken(
        self,
        cells: torch.Tensor,
        action: torch.Tensor,
        member: torch.Tensor,
        w: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``q(s, a)`` ``[M]`` float64 of cells ``[M, N]``, joint actions and members ``[M]``."""
        return self._q_at(self._flat(cells, action, member), w)

    def _q_at(self, flat: torch.Tensor, w: torch.Tensor | None = None) -> torch.Tensor:
        """``q(s, a)`` ``[M]`` float64 from ``_flat``'s ``[M, n_active]`` indices (of ``w``)."""
        w = self.w if w is None else w
        taken = w.view(-1).index_select(0, flat.reshape(-1)).view(flat.shape)
        return taken.to(torch.float64).sum(-1)

    def _best(
        self, cells: torch.Tensor, mask: torch.Tensor, member: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(max_a q(s, a), argmax_a)`` ``[M]`` over the allowed joint actions of ``[M, N]`` cells.

        The max in float64; ties go to the lowest joint action (``masked_argmax``'s choice).
        """
        q = self._q_values(cells, member).to(torch.float64)
        best, arg = q.masked_fill(~joint_action_mask(mask), float("-inf")).max(-1)
        return best, arg

    # ------------------------------------------------------------------ policy
    def _every_greedy(self) -> torch.Tensor:
        """Greedy per-UAV actions of every (member, joint state): ``[K * G^N, N]``."""
        assert self._joint_allowed is not None
        g, n, k = self.n_cells, self.n_uavs, self.n_members
        cells = to_digits(torch.arange(self.n_states, device=self.w.device), n, g)
        member = self._members.repeat_interleave(self.n_states)
        q = self._q_values(cells.repeat(k, 1), member)
        allowed = self._joint_allowed.repeat(k, 1)
        return split_joint_actions(masked_argmax(q, allowed), n, self.n_actions)

    def _table(self, n_asked: int) -> torch.Tensor | None:
        """The greedy table, made when it pays (see ``__init__``), else None."""
        if self._joint_allowed is None:
            return None
        self._asked += n_asked
        if self._greedy_table is None:
            every = self.n_members * self.n_states
            if max(self._asked, self._asked_before) < every // 2:
                return None
            self._greedy_table = self._every_greedy()
        return self._greedy_table

    def _changed(self) -> None:
        """The weights changed: the greedy table is made again when next it pays."""
        self._greedy_table = None
        self._asked_before, self._asked = self._asked, 0

    def _greedy(self, td: TensorDictBase, member: int | None) -> torch.Tensor:
        """Greedy joint action among the allowed ones, as per-UAV actions ``[..., N]``."""
        cells = td.get(("agents", "info", "cell_index"))
        lead = cells.shape[:-1]
        flat = cells.reshape(-1, self.n_uavs)
        rows = flat.shape[0]
        if member is None:
            owner = self._members.repeat_interleave(rows // self.n_members)
        else:
            owner = torch.full((rows,), member, dtype=torch.long, device=cells.device)
        table = self._table(rows)
        if table is not None:
            # The env's masks are functions of the cells (as central_q's; tested).
            joint = from_digits(flat, self.n_cells) + owner * self.n_states
            return table.index_select(0, joint).view(*lead, self.n_uavs)
        q = self._q_values(flat, owner)
        mask = td.get(("agents", "action_mask")).reshape(rows, self.n_uavs, -1)
        best = masked_argmax(q, joint_action_mask(mask))
        return split_joint_actions(best, self.n_uavs, self.n_actions).view(*lead, self.n_uavs)

    def _explore_greedy(self, td: TensorDictBase) -> torch.Tensor:
        return self._greedy(td, None)

    def set_progress(self, frames: int) -> dict[str, float]:
        """Set epsilon for ``frames`` env steps collected."""
        self.policy.epsilon = epsilon_at(self.cfg.epsilon, frames)
        return {"epsilon": self.policy.epsilon}

    # ------------------------------------------------------------------ learning
    def _apply(
        self, w: torch.Tensor, flat: torch.Tensor, per_weight: torch.Tensor, step: float
    ) -> None:
        """Add one synchronous step's increments to ``w`` in place (see the class docstring).

        Args:
            w: ``[K, F, A^N]`` weights (``self.w`` or a learner's secondary weights).
            flat: ``[E]`` flat indices into ``w`` (``_flat``), member-major.
            per_weight: ``[E]`` float64 corrections per occurrence (each multiplied by
                ``step``; with ``repeat_aware`` a repeated index moves by its geometric mix).
            step: The per-occurrence step size.
        """
        if self.cfg.batch_step == "repeat_aware":
            unique, inc = repeat_aware_increments(flat, per_weight, step, w.numel(), w[0].numel())
            w.view(-1).index_add_(0, unique, inc.to(w.dtype))
        else:
            w.view(-1).index_add_(0, flat, (step * per_weight).to(w.dtype))

    def _count(self, member: torch.Tensor) -> list[int]:
        """Count each member's transitions of a step (``member`` ``[M]``) in ``updates``."""
        sizes = torch.bincount(member, minlength=self.n_members).tolist()
        self.updates = [u + size for u, size in zip(self.updates, sizes, strict=True)]
        return sizes

    # ------------------------------------------------------------------ policies, state
    def greedy_policy(self, member: int = 0) -> TensorDictModuleBase:
        """Greedy over member's ``q(s, .)`` among the allowed joint actions."""
        return GreedyPolicy(lambda td: self._greedy(td, member), KEYS)

    def _common_state(self, member: int) -> dict[str, Any]:
        """The state every linear learner has: weights, counts, generator, epsilon."""
        return {
            "w": self.w[member].clone(),
            "updates": self.updates[member],
            "generator": self.policy.generators[member].get_state(),
            "epsilon": self.policy.epsilon,
        }

    def _load_common(self, state: dict[str, Any], member: int) -> None:
        """Restore ``_common_state(member)`` (the greedy table is made again)."""
        self.w[member].copy_(state["w"])
        self.updates[member] = state["updates"]
        self.policy.generators[member].set_state(state["generator"])
        self.policy.epsilon = state["epsilon"]
        self._changed()

    def joint_q(self, member: int = 0) -> torch.Tensor:
        """``q(s, a)`` of every joint state, ``[G^N, A^N]`` float64 (for oracle gaps).

        Rows are joint states ``sum_i c_i G^(N-1-i)`` as in ``oracle_vi``.

        Raises:
            ValueError: If the table would exceed 5e7 entries (n4_uav).
        """
        g, n = self.n_cells, self.n_uavs
        if g**n * self.n_joint > _MAX_JOINT_Q:
            raise ValueError(f"{g}^{n} x {self.n_joint} joint entries are too many for a table")
        cells = to_digits(torch.arange(g**n, device=self.w.device), n, g)
        return self.q_values(cells, member).to(torch.float64)
