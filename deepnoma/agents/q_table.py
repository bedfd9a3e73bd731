"""What the Q-table learners share: K members' tables, step sizes, exploration and state.

``central_q``, ``decentral_q`` and ``independent_q`` keep their members' tables in one tensor
with a leading member axis (``q [K, ...]``), explore with one ``EpsilonGreedy`` whose K
generators each serve their member's rows, and keep every state's greedy action and max in
``RowMaxTables`` that they patch after each update.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from deepnoma.agents.base import Agent, EpsilonGreedy, GreedyPolicy
from deepnoma.agents.tabular_ops import RowMaxTables, visit_step_sizes
from deepnoma.config.schema import TabularQConfig
from deepnoma.schedules import epsilon_at

__all__ = ["QTableAgent", "as_seeds", "member_time_major", "step_sizes"]


def as_seeds(seeds: int | Sequence[int]) -> list[int]:
    """One seed per member: an int is one member."""
    return [int(seeds)] if isinstance(seeds, int) else [int(s) for s in seeds]


def member_time_major(x: torch.Tensor, k: int) -> torch.Tensor:
    """``[K * B, T, ...]`` to ``[K, T * B, ...]``: each member's transitions in sequential order.

    Slot by slot, and copy by copy within a slot: the order a sequential learner would see
    them in (member k's rows of the batch are ``k B .. (k + 1) B - 1``).
    """
    b, t = x.shape[0] // k, x.shape[1]
    return x.view(k, b, t, *x.shape[2:]).transpose(1, 2).reshape(k, t * b, *x.shape[2:])


def step_sizes(
    cfg: TabularQConfig, visits: torch.Tensor, flat: torch.Tensor
) -> float | torch.Tensor:
    """The step size of each update of ``flat`` under ``cfg``'s schedule; counts the updates.

    Args:
        cfg: The learner's hyper-parameters (``alpha`` and its schedule).
        visits: ``[K * E]`` int64 update counts per table entry, updated in place.
        flat: ``[K, M]`` entries (member k's offset by ``k E``), in application order.

    Returns:
        ``alpha`` for a constant schedule, else float64 step sizes shaped as ``flat``.
    """
    if cfg.alpha_schedule == "constant":
        index = flat.reshape(-1)
        visits.index_add_(0, index, torch.ones_like(index))
        return cfg.alpha
    return visit_step_sizes(visits, flat, cfg.alpha, cfg.alpha_power, cfg.alpha_min)


class QTableAgent(Agent):
    """K members' Q tables ``q [K, R, A]`` (R rows of A actions), with everything around them.

    Subclasses call ``_init_table`` and implement ``update`` (which calls ``_wrote`` with the
    flat entries it wrote) and the greedy choice; ``_extra_state`` and ``_load_extra_state``
    carry their own per-member counters.
    """

    cfg: TabularQConfig
    q: torch.Tensor
    policy: EpsilonGreedy

    def _init_table(
        self,
        cfg: TabularQConfig,
        shape: tuple[int, int],
        forbidden: torch.Tensor,
        in_keys: list[Any],
        per_uav: bool,
        seeds: list[int],
        device: torch.device | str = "cpu",
    ) -> None:
        """Make the tables, counters, policy and row tables.

        Args:
            cfg: Hyper-parameters.
            shape: ``(R, A)`` of one member's table.
            forbidden: ``[R, A]`` bool entries no policy may choose (not allowed).
            in_keys: Keys the greedy choice reads.
            per_uav: Whether each UAV explores on its own coin.
            seeds: One exploration seed per member.
            device: The env's device.
        """
        self.cfg = cfg
        self.n_members = k = len(seeds)
        dtype = torch.float32 if cfg.dtype == "float32" else torch.float64
        self.q = torch.full((k, *shape), cfg.init_q, dtype=dtype, device=device)
        self.entry_updates = torch.zeros(self.q.numel(), dtype=torch.long, device=device)
        self.updates = [0] * k
        # A sequential learner explores on counter streams, which its compiled loop draws too.
        streams: Literal["torch", "counter"] = "counter" if cfg.sequential else "torch"
        self.policy = EpsilonGreedy(
            self._explore_greedy, in_keys, per_uav, seeds, device, streams=streams
        )
        self._in_keys = list(in_keys)
        self.rows = RowMaxTables(forbidden.repeat(k, 1))  # [K * R, A]
        self.rows.rebuild(self.q.view(-1, shape[1]))

    @property
    def _flat_rows(self) -> torch.Tensor:
        """The K tables as one ``[K * R, A]`` view."""
        return self.q.view(-1, self.q.shape[-1])

    def _step_sizes(self, flat: torch.Tensor) -> float | torch.Tensor:
        """The step size of each update of ``[K, M]`` entries (in application order)."""
        return step_sizes(self.cfg, self.entry_updates, flat)

    def _wrote(self, entries: torch.Tensor, n_updates: int) -> None:
        """After an update: patch the row tables for the ``[U]`` sorted entries written."""
        rows = torch.unique_consecutive(torch.div(entries, self.q.shape[-1], rounding_mode="floor"))
        self.rows.patch(self._flat_rows, rows)
        self.updates = [u + n_updates for u in self.updates]

    def _explore_greedy(self, td: TensorDictBase) -> torch.Tensor:
        """Greedy actions of a ``[K * B]`` batch (member k's rows are its k-th block)."""
        return self._greedy(td, None)

    def _greedy(self, td: TensorDictBase, member: int | None) -> torch.Tensor:
        """Greedy actions ``[..., N]`` of a batch of member ``member``'s (None: K blocks)."""
        raise NotImplementedError

    def compiled_loop(self, env: Any, steps: int, frames: int) -> Any:
        """This learner's sequential loop compiled (``deepnoma.compiled``), or None.

        None when the scenario or the learner is beyond it (``compiled_loop_problems``); the
        trainer then uses the torch loop, which draws and learns the same.
        """
        from deepnoma.agents.compiled_loop import CompiledQLoop, compiled_loop_problems

        if compiled_loop_problems(self, env.sim):
            return None
        return CompiledQLoop(env, self, steps, frames)

    def set_progress(self, frames: int) -> dict[str, float]:
        """Set epsilon for ``frames`` env steps collected."""
        self.policy.epsilon = epsilon_at(self.cfg.epsilon, frames)
        return {"epsilon": self.policy.epsilon}

    def greedy_policy(self, member: int = 0) -> TensorDictModuleBase:
        """Greedy over member ``member``'s table."""
        return GreedyPolicy(lambda td: self._greedy(td, member), self._in_keys)

    def _extra_state(self, member: int) -> dict[str, Any]:
        return {}

    def _load_extra_state(self, state: dict[str, Any], member: int) -> None:
        pass

    def state_dict(self, member: int = 0) -> dict[str, Any]:
        """Member's table, update counts, exploration generator and epsilon, and its extras."""
        return {
            "q": self.q[member].clone(),
            "updates": self.updates[member],
            "entry_updates": self.entry_updates.view(self.n_members, -1)[member].clone(),
            "generator": self.policy.generators[member].get_state(),
            "epsilon": self.policy.epsilon,
            **self._extra_state(member),
        }

    def load_state_dict(self, state: dict[str, Any], member: int = 0) -> None:
        """Restore ``state_dict(member)`` into member ``member``; remakes the row tables."""
        self.q[member].copy_(state["q"])
        self.updates[member] = state["updates"]
        self.entry_updates.view(self.n_members, -1)[member].copy_(state["entry_updates"])
        self.policy.generators[member].set_state(state["generator"])
        self.policy.epsilon = state["epsilon"]
        self._load_extra_state(state, member)
        self.rows.rebuild(self._flat_rows)

    def tables(self, member: int = 0) -> dict[str, torch.Tensor]:
        """``q`` of member ``member``."""
        return {"q": self.q[member]}
