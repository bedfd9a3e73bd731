"""Centralized semi-gradient Sarsa with linear action values over sparse binary features.

The paper (section II-C) points to Sutton & Barto's chapters 9-11 for more UAVs than a joint table
can hold. This learner keeps the centralized control of section II (one controller, the joint
action of eq. 4, the team reward of eq. 7) and replaces the table by a linear function of a few
active binary features of the joint state.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import torch
import torch.nn.functional as F
from pydantic import BaseModel
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from deepnoma.actions import (
    from_digits,
    joint_action_mask,
    joint_actions,
    joint_state_mask,
    split_joint_actions,
    to_digits,
)
from deepnoma.agents.base import Agent, EpsilonGreedy, GreedyPolicy
from deepnoma.agents.q_table import as_seeds, member_time_major
from deepnoma.agents.tabular_ops import (
    masked_argmax,
    repeat_gain,
    unique_counts,
)
from deepnoma.config.schema import LinearSarsaConfig, ScenarioConfig, TrainConfig
from deepnoma.envs.simulator import NomaSimulator
from deepnoma.schedules import epsilon_at

__all__ = ["LinearSarsa", "StateFeatures", "repeat_aware_increments"]

_KEYS = [("agents", "info", "cell_index"), ("agents", "action_mask")]
_FEATURE_TABLE_MAX = 2**22  # active-feature indices tabulated by joint state (32 MiB at most)
# joint_q() builds a dense [G^N, A^N] table: the size value iteration accepts.
_GREEDY_TABLE_MAX = 2**24  # joint-state masks kept for the greedy table (16 MiB at most)
_MAX_JOINT_Q = 50_000_000


class StateFeatures:
    """Sparse binary features ``x(s)`` of a joint state, given by the indices of the active ones.

    Layout of the ``F`` features (every block is one-hot, so exactly ``n_active`` are 1):

    * **Cells**, ``N * K_cell`` active out of ``N * per_uav``: for UAV ``i`` at 0-based flat cell
      ``c``, ``i * per_uav + cell_table[c, k]`` for ``k < K_cell``.

      - ``onehot``: ``per_uav = G`` and ``cell_table[c] = [c]`` (``K_cell = 1``): a table of each
        UAV's cell.
      - ``tiles``: ``n_tilings`` grid tilings of square tiles ``tile_width`` cells wide, tiling
        ``t`` shifted by ``(t, 3t) mod tile_width`` cells (Sutton & Barto 9.5.4's asymmetric
        ``(1, 3)`` displacement; on a grid of whole cells only whole-cell shifts differ). A tile
        is active when it holds the UAV's cell: nearby cells share tiles (generalization),
        and with ``n_tilings = tile_width`` every cell still has its own set of tiles.

    * **Pairs**, 1 active per pair ``i < j`` (pairs in lexicographic order) when
      ``relative_clip = K > 0``: the one-hot of the clipped offset
      ``dx = clip(x_j - x_i, -K, K)``, ``dy = clip(y_j - y_i, -K, K)``, at
      ``pair_base + p * (2K + 1)^2 + (dx + K) * (2K + 1) + (dy + K)``. With ``K >= 2`` every
      configuration from which one joint move can put two UAVs in one cell (``|dx| + |dy| <= 2``)
      has its own feature, so with per-joint-action weights the immediate collision penalty is
      a function of this feature alone: that is how the centralized learner sees collisions.
    * **Pair regions**, 1 active per pair when ``pair_regions = R > 0``: the grid is cut into
      ``R x R``-cell regions (``ceil(Nx / R) * ceil(Ny / R) = Q`` of them, region
      ``(x // R) * ceil(Ny / R) + y // R`` of 0-based ``(x, y)``) and the feature is the one-hot
      of the pair's regions, at ``region_base + p * Q^2 + region_i * Q + region_j``. A coarse
      conjunction (Sutton & Barto 9.5): additive per-UAV cell terms cannot make one UAV's best
      move depend on where another UAV is (which cluster is already served); this block can,
      at a coarse scale.
    * **Bias**, always active, the last feature ``F - 1``.

    Args:
        nx: Cells along x.
        ny: Cells along y.
        n_uavs: N.
        features: ``"onehot"`` or ``"tiles"``.
        relative_clip: K (0: no pair features).
        tile_width: Tile side in cells (``tiles`` only).
        n_tilings: Number of tilings (``tiles`` only).
        pair_regions: Region side R of the pair-region block (0: no such block).
        device: Device of the index tables.
    """

    def __init__(
        self,
        nx: int,
        ny: int,
        n_uavs: int,
        features: str = "onehot",
        relative_clip: int = 2,
        tile_width: int = 4,
        n_tilings: int = 4,
        pair_regions: int = 0,
        device: torch.device | str = "cpu",
    ) -> None:
        self.nx, self.ny, self.n_uavs = nx, ny, n_uavs
        cells = torch.arange(nx * ny, device=device)
        self.xy = torch.stack([cells // ny, cells % ny], dim=-1)  # [G, 2] 0-based (x-1, y-1)
        if features == "onehot":
            self.cell_table = cells.unsqueeze(-1)  # [G, 1]
            self.per_uav = nx * ny
        elif features == "tiles":
            w = tile_width
            t = torch.arange(n_tilings, device=device)
            shift = torch.stack([t % w, (3 * t) % w], dim=-1)  # [T, 2] whole cells
            tiles_x, tiles_y = nx // w + 2, ny // w + 2  # covers every shift
            tile = (self.xy.unsqueeze(1) + shift) // w  # [G, T, 2]
            per_tiling = tiles_x * tiles_y
            self.cell_table = t * per_tiling + tile[..., 0] * tiles_y + tile[..., 1]  # [G, T]
            self.per_uav = n_tilings * per_tiling
        else:
            raise ValueError(f"features must be 'onehot' or 'tiles', got {features!r}")
        self.k = relative_clip
        pairs = torch.combinations(torch.arange(n_uavs, device=device), r=2)
        if relative_clip == 0 or n_uavs < 2:
            pairs = pairs[:0]
        self.pair_i, self.pair_j = pairs[:, 0], pairs[:, 1]  # [P]
        self.pair_size = (2 * relative_clip + 1) ** 2
        self.pair_base = n_uavs * self.per_uav
        self.region_base = self.pair_base + pairs.shape[0] * self.pair_size
        all_pairs = torch.combinations(torch.arange(n_uavs, device=device), r=2)
        if pair_regions == 0:
            all_pairs = all_pairs[:0]
        self.region_i, self.region_j = all_pairs[:, 0], all_pairs[:, 1]  # [P']
        r = max(pair_regions, 1)
        ry = -(-ny // r)
        self.n_regions = -(-nx // r) * ry
        self.region = (self.xy[:, 0] // r) * ry + self.xy[:, 1] // r  # [G]
        self.bias = self.region_base + all_pairs.shape[0] * self.n_regions**2
        self.n_features = self.bias + 1
        self.n_active = n_uavs * self.cell_table.shape[1] + pairs.shape[0] + all_pairs.shape[0] + 1
        self._region_offset = self.region_base + torch.arange(all_pairs.shape[0], device=device) * (
            self.n_regions**2
        )
        self._uav_offset = (torch.arange(n_uavs, device=device) * self.per_uav).view(-1, 1)
        self._pair_offset = self.pair_base + torch.arange(pairs.shape[0], device=device) * (
            self.pair_size
        )
        # The active features of every joint state, when few enough: one gather per call.
        g = nx * ny
        self._table: torch.Tensor | None = None
        if g**n_uavs * self.n_active <= _FEATURE_TABLE_MAX:
            every = torch.arange(g**n_uavs, device=device)
            self._table = self._active(to_digits(every, n_uavs, g))

    def active(self, cells: torch.Tensor) -> torch.Tensor:
        """Indices of the active features of joint states.

        Args:
            cells: ``[..., N]`` int64 0-based flat cells, ``(x - 1) * Ny + (y - 1)``.

        Returns:
            ``[..., n_active]`` int64 distinct feature indices in ``0..F-1``: cells (UAV by
            UAV), pair offsets, pair regions, bias.
        """
        if self._table is None:
            return self._active(cells)
        joint = from_digits(cells, self.nx * self.ny)
        return self._table.index_select(0, joint.reshape(-1)).view(*joint.shape, self.n_active)

    def _active(self, cells: torch.Tensor) -> torch.Tensor:
        """``active`` computed from the cells (what the table holds, and the large-grid path)."""
        lead = cells.shape[:-1]
        per_cell = self.cell_table[cells] + self._uav_offset  # [..., N, K_cell]
        per_cell = per_cell.reshape(*lead, per_cell.shape[-2] * per_cell.shape[-1])
        parts = [per_cell]
        if self.pair_i.numel():
            xy = self.xy[cells]  # [..., N, 2]
            d = (xy[..., self.pair_j, :] - xy[..., self.pair_i, :]).clamp(-self.k, self.k)
            d = d + self.k
            parts.append(self._pair_offset + d[..., 0] * (2 * self.k + 1) + d[..., 1])
        if self.region_i.numel():
            reg = self.region[cells]  # [..., N]
            parts.append(
                self._region_offset
                + reg[..., self.region_i] * self.n_regions
                + reg[..., self.region_j]
            )
        parts.append(torch.full((*lead, 1), self.bias, dtype=torch.long, device=cells.device))
        return torch.cat(parts, dim=-1)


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


class LinearSarsa(Agent):
    """Centralized semi-gradient Sarsa with linear joint-action values (Sutton & Barto, ch. 10).

    **Value function.** ``q(s, a) = w_a . x(s)``: one weight vector per joint action ``a`` (eq. 4,
    ``A^N <= 256`` for ``N <= 4``) over the sparse binary state features ``x(s)`` of
    ``StateFeatures`` (each UAV's cell or tiles, the clipped offset and the coarse regions of
    each pair, a bias). This is the "stacked" state-action feature ``x(s, a) = e_a (x) x(s)`` of
    Sutton & Barto 10.1. It is chosen over factored state-action features (e.g. UAV i's cell
    with its own move) because the value of a joint move depends on all the moves together:
    collision avoidance needs the pair offset crossed with both UAVs' moves, which the stacked
    form has and a factored one does not. The weights are stored feature-major, ``W``
    ``[F, A^N]`` per member (``w [K, F, A^N]``), so that ``q(s, .) = sum_{k active} W[k]`` sums
    ``n_active`` rows and ``q(s, a)`` gathers ``n_active`` entries: no dense product with the
    ``F``-long one-hot vector (n4_uav with the defaults: ``F = 9495``, ``n_active = 17``, ``W``
    2.4M floats). With one UAV and one-hot features the learner is tabular Sarsa (plus a
    per-action bias).

    Why these features: the cells give each UAV's position exactly (``tiles`` trade some of that
    for generalization to nearby cells, which helps on the 40x20 grid where most cells are
    rarely visited); the clipped pair offset resolves every collision one joint move away; the
    pair regions let one UAV's move depend coarsely on where the others are (on paper_2uav they
    send the second UAV to the other cluster instead of both sitting between the clusters); the
    bias carries the common part of each joint action's value. All are binary with a fixed
    number active, so an update touches ``n_active`` weights.

    **Updates** (``delta`` from the weights before the step; ``grad q(s, a) = x(s, a)``):

    * ``variant=differential`` (the default; 10.3, the task is continuing):
      ``delta = r - avg_r + q(s', a') - q(s, a)``, ``avg_r += beta * delta``.
    * ``variant=discounted`` (10.1's episodic semi-gradient Sarsa with a discount for the
      continuing task): ``delta = r + gamma * q(s', a') - q(s, a)``.

    and ``W[k, a] += (alpha / n_active) * delta`` for every active ``k``: the usual step for
    binary features with a fixed number active (9.5.4, ``alpha = 1 / (tau E[x^T x])``), so that
    ``q(s, a)`` itself moves by ``alpha * delta``. Episodes end by truncation only: the update
    bootstraps through it, and never through a (nonexistent) termination.

    **The next action** ``a'`` is the one the behaviour policy took next: for slot ``t < T - 1``
    of a ``[B, T]`` batch, ``a_{t+1}`` of the same copy. The last slot's update is deferred to the
    next batch, whose first slot holds its ``a'``: the pending transitions are part of each
    member's state, so the result is exact and a resumed run continues it bit for bit. At a
    truncation no action is ever taken at ``s'`` (the env resets): there the target uses the
    expected Sarsa value ``(1 - eps) max_a q(s', a) + eps mean_a q(s', a)`` over the allowed joint
    actions, the expectation of the action the epsilon-greedy policy would have drawn.

    **Batched step.** One ``update`` applies two synchronous steps: first the transitions carried
    from the previous batch, then this batch's ready ones (in sequential order, see
    ``member_time_major``), each with every ``delta`` computed from the weights (and ``avg_r``)
    before that step. A weight or ``avg_r`` touched by ``c`` transitions of a step moves as in
    ``repeat_aware_increments`` (``batch_step=repeat_aware``, the default): by the plain
    semi-gradient step when ``c = 1``, by ``(1 - (1 - step)^c)`` times the mean of its ``c``
    corrections otherwise, never past that mean. The plain sum (``batch_step=sum``, the literal
    synchronous semi-gradient step) adds ``c`` full steps, which overshoots once
    ``c * alpha / n_active`` exceeds 2: the bias weight of a joint action is touched by every
    transition that takes it (thousands per batch with 256 copies), and ``avg_r`` by all of
    them. The rule weighs the ``c`` transitions alike: an order-weighted mix (what a sequential
    pass with fixed targets gives) let ``avg_r`` follow the last ~``1 / beta`` transitions of
    the batch, the truncated ones of its final slot, and drifted far from the true average
    reward on tiny_1uav. With many copies ``avg_r`` thus moves to the batch's mean correction
    each batch, whatever ``beta``; ``beta`` matters in small batches and sequential mode.
    ``mode=sequential`` (``train.envs=1``, one slot per batch) makes every step hold one
    transition, which is the textbook algorithm step for step, except that a truncated
    transition's target is the expected Sarsa value above.

    **Exploration.** Epsilon-greedy over the allowed joint actions only (``EpsilonGreedy``), with
    the greedy action the masked argmax of ``q(s, .)`` (ties to the lowest joint action).

    **Reward scale.** None is applied, and none is needed: from zero weights and ``avg_r = 0``
    every iterate is linear in the rewards (the targets, the max of expected Sarsa and the steps
    are all positively homogeneous), so scaling the rewards would scale ``q`` and change no
    action. The step sizes are relative (``alpha`` moves ``q`` by a fraction of ``delta``), so
    the ~45-per-slot sum-rates and the -50 collision penalty need no normalization.

    Args:
        cfg: Hyper-parameters.
        sim: The simulator the agent acts in (grid size, N, A).
        seeds: One exploration seed per member (an int: one member).
    """

    name: ClassVar[str] = "linear_sarsa"
    label: ClassVar[str] = "Linear Sarsa"
    config_class: ClassVar[type[BaseModel]] = LinearSarsaConfig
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

    def __init__(
        self, cfg: LinearSarsaConfig, sim: NomaSimulator, seeds: int | Sequence[int]
    ) -> None:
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
        dtype = torch.float32 if cfg.dtype == "float32" else torch.float64
        dev = sim.device
        self.n_features = self.features.n_features
        self.w = torch.zeros(k, self.n_features, self.n_joint, dtype=dtype, device=dev)
        self.avg_reward = torch.zeros(k, dtype=torch.float64, device=dev)
        streams = "counter" if cfg.sequential else "torch"  # as the tabular learners'
        self.policy = EpsilonGreedy(self._explore_greedy, _KEYS, False, seeds, dev, streams)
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
        # Per member, the transitions of the previous batch's last slot awaiting their next
        # action.
        self.pending: list[dict[str, torch.Tensor] | None] = [None] * k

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

    def _q_taken(self, cells: torch.Tensor, action: torch.Tensor, member: torch.Tensor):
        """``q(s, a)`` ``[M]`` float64 of cells ``[M, N]``, joint actions and members ``[M]``."""
        return self.w.view(-1)[self._flat(cells, action, member)].to(torch.float64).sum(-1)

    def _expected_value(self, cells: torch.Tensor, mask: torch.Tensor, member: torch.Tensor):
        """Expected Sarsa value ``[M]`` float64 of the epsilon-greedy policy at ``[M, N]`` cells."""
        q = self._q_values(cells, member).to(torch.float64)
        allowed = joint_action_mask(mask)
        best = q.masked_fill(~allowed, float("-inf")).amax(-1)
        mean = (q * allowed).sum(-1) / allowed.sum(-1)
        eps = self.policy.epsilon
        return (1.0 - eps) * best + eps * mean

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

    # ------------------------------------------------------------------ learning
    def set_progress(self, frames: int) -> dict[str, float]:
        """Set epsilon for ``frames`` env steps collected."""
        self.policy.epsilon = epsilon_at(self.cfg.epsilon, frames)
        return {"epsilon": self.policy.epsilon}

    def _step(
        self,
        cells: torch.Tensor,
        action: torch.Tensor,
        reward: torch.Tensor,
        next_value: torch.Tensor,
        member: torch.Tensor,
    ) -> torch.Tensor:
        """One synchronous semi-gradient Sarsa step on ``M`` transitions (member-major).

        Args:
            cells: ``[M, N]`` cells of ``s``.
            action: ``[M]`` joint actions ``a``.
            reward: ``[M]`` float64 rewards.
            next_value: ``[M]`` float64 bootstrap ``q(s', a')`` (or its expectation), computed
                from the current weights.
            member: ``[M]`` each transition's member (non-decreasing).

        Returns:
            ``[M]`` float64 TD errors.
        """
        if action.numel() == 0:
            return reward.new_zeros(0)
        cfg, n = self.cfg, self.features.n_active
        w, avg = self.w, self.avg_reward
        q = self._q_taken(cells, action, member)
        if cfg.variant == "differential":
            delta = reward - avg.index_select(0, member) + next_value - q
        else:
            delta = reward + cfg.gamma * next_value - q
        flat = self._flat(cells, action, member).reshape(-1)
        per_weight = (delta / n).repeat_interleave(n)
        sizes = torch.bincount(member, minlength=self.n_members).tolist()
        deltas = delta.split(sizes)
        if cfg.batch_step == "repeat_aware":
            unique, inc = repeat_aware_increments(
                flat, per_weight, cfg.alpha, w.numel(), w[0].numel()
            )
            w.view(-1).index_add_(0, unique, inc.to(w.dtype))
            if cfg.variant == "differential":  # one parameter touched by all its transitions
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
        self.updates = [u + size for u, size in zip(self.updates, sizes, strict=True)]
        return delta

    def _carried(self, cells: torch.Tensor, act: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """The members' carried transitions, stacked: cells, action, reward, bootstrap, member.

        A member with none carries no rows.

        Raises:
            RuntimeError: If a batch does not continue the previous one.
        """
        k = self.n_members
        b = cells.shape[0] // k
        rows = torch.zeros(k * b, dtype=torch.bool, device=cells.device)
        p_cells = torch.zeros_like(cells[:, 0])
        p_action = torch.zeros_like(act[:, 0])
        p_reward = torch.zeros(k * b, dtype=torch.float64, device=cells.device)
        for i, p in enumerate(self.pending):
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
        owner = self._members.repeat_interleave(b)
        nv = self._q_taken(cells[rows, 0], act[rows, 0], owner[rows])
        return p_cells[rows], p_action[rows], p_reward[rows], nv, owner[rows]

    def update(self, batch: TensorDictBase) -> list[dict[str, float]]:
        """Learn from a ``[K * B, T]`` collector batch (see the class docstring for the order).

        Steps the transitions carried from the previous batch (their ``a'`` is this batch's
        first action), then every transition of slots ``t < T - 1`` (``a' = a_{t+1}``) and every
        truncated one (expected Sarsa), and carries the rest (slot ``T - 1``, not truncated).
        """
        k = self.n_members
        nxt = batch.get("next")
        cells = batch.get(("agents", "info", "cell_index"))  # [K * B, T, N]
        act = joint_actions(batch.get(("agents", "action")), self.n_actions)  # [K * B, T]
        reward = nxt.get("reward")[..., 0].to(torch.float64)  # eq. 7
        cells2 = nxt.get(("agents", "info", "cell_index"))
        mask2 = nxt.get(("agents", "action_mask"))  # [K * B, T, N, A]
        done = nxt.get("done")[..., 0]
        cont = (~nxt.get("terminated")[..., 0]).to(torch.float64)
        b, t = cells.shape[0] // k, batch.shape[1]
        member = self._members.repeat_interleave(b).unsqueeze(-1).expand(-1, t)  # [K * B, T]
        carried = self._carried(cells, act)
        carried_delta, carried_member = self._step(*carried), carried[-1]
        # Bootstrap of every slot from the current weights: the next slot's action where the
        # copy went on, the expected Sarsa value where it was truncated.
        next_act = torch.roll(act, -1, dims=1)
        next_value = torch.zeros_like(reward)
        on = ~done
        on[:, -1] = False
        next_value[on] = self._q_taken(cells2[on], next_act[on], member[on])
        next_value[done] = self._expected_value(cells2[done], mask2[done], member[done])
        ready = done.clone()
        ready[:, : t - 1] = True
        tm = member_time_major
        rows = tm(ready, k)
        own_member = tm(member, k)[rows]
        own_delta = self._step(
            tm(cells, k)[rows],
            tm(act, k)[rows],
            tm(reward, k)[rows],
            tm(next_value * cont, k)[rows],
            own_member,
        )
        last = ~done[:, -1]
        for i in range(k):
            part = slice(i * b, (i + 1) * b)
            self.pending[i] = (
                {
                    "cells": cells[part, -1].clone(),
                    "action": act[part, -1].clone(),
                    "reward": reward[part, -1].clone(),
                    "next_cells": cells2[part, -1].clone(),
                    "rows": last[part].clone(),
                }
                if bool(last[part].any())
                else None
            )
        self._changed()
        metrics = []
        for i in range(k):
            delta = torch.cat([carried_delta[carried_member == i], own_delta[own_member == i]])
            metrics.append(
                {
                    "td_error_abs": delta.abs().mean().item() if delta.numel() else 0.0,
                    "avg_reward": float(self.avg_reward[i]),
                }
            )
        return metrics

    # ------------------------------------------------------------------ policies, state
    def greedy_policy(self, member: int = 0) -> TensorDictModuleBase:
        """Greedy over member's ``q(s, .)`` among the allowed joint actions."""
        return GreedyPolicy(lambda td: self._greedy(td, member), _KEYS)

    def state_dict(self, member: int = 0) -> dict[str, Any]:
        """Weights, average reward, pending transitions, counts, exploration generator, epsilon."""
        p = self.pending[member]
        return {
            "w": self.w[member].clone(),
            "avg_reward": self.avg_reward[member].clone(),
            "pending": None if p is None else {key: v.clone() for key, v in p.items()},
            "updates": self.updates[member],
            "generator": self.policy.generators[member].get_state(),
            "epsilon": self.policy.epsilon,
        }

    def load_state_dict(self, state: dict[str, Any], member: int = 0) -> None:
        """Restore ``state_dict(member)`` into member ``member``."""
        self.w[member].copy_(state["w"])
        self.avg_reward[member].copy_(state["avg_reward"])
        p = state["pending"]
        self.pending[member] = None if p is None else {key: v.clone() for key, v in p.items()}
        self.updates[member] = state["updates"]
        self.policy.generators[member].set_state(state["generator"])
        self.policy.epsilon = state["epsilon"]
        self._changed()

    def tables(self, member: int = 0) -> dict[str, torch.Tensor]:
        """``w`` ``[F, A^N]`` (rows: ``StateFeatures`` indices) and ``avg_reward`` ``[]``."""
        return {"w": self.w[member], "avg_reward": self.avg_reward[member]}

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
