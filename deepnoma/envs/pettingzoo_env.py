"""``UavNomaParallelEnv``: one copy of the simulator as a PettingZoo parallel env, one agent a UAV.

::

    from deepnoma.envs import UavNomaParallelEnv

    env = UavNomaParallelEnv("small_2uav")
    obs, infos = env.reset(seed=0)
    while env.agents:
        actions = {
            a: env.action_space(a).sample(mask=infos[a]["action_mask"]) for a in env.agents
        }
        obs, rewards, terminations, truncations, infos = env.step(actions)

The face holds no reward logic: ``step`` calls ``NomaSimulator.step`` and reads its outcome.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from pettingzoo import ParallelEnv

from deepnoma.actions import _short, check_actions, check_move, plain_moves
from deepnoma.config import ScenarioConfig
from deepnoma.envs.gym_env import reset_simulator
from deepnoma.envs.one_copy import OneCopy
from deepnoma.envs.rules import check_not_ended, check_seed
from deepnoma.envs.simulator import NomaSimulator, SlotOutcome, resolve_scenario
from deepnoma.errors import ActionError, EpisodeEndedError

__all__ = ["UavNomaParallelEnv"]

_WHAT = "UavNomaParallelEnv.step: actions"

_Step = tuple[
    dict[str, np.ndarray],
    dict[str, float],
    dict[str, bool],
    dict[str, bool],
    dict[str, dict[str, Any]],
]
"""What ``step`` returns: observations, rewards, terminations, truncations and infos."""


class UavNomaParallelEnv(ParallelEnv):
    """Multi-UAV uplink NOMA grid world with one decentralized agent per UAV (eq. 20 rewards).

    A thin face over ``deepnoma.envs.NomaSimulator`` (batch size 1), the same simulator as the
    TorchRL ``UavNomaEnv`` and the Gymnasium ``UavNomaGymEnv``.

    * Agents: ``"uav_0"`` .. ``"uav_{N-1}"``, all live until the episode ends.
    * Observation of agent i: ``Box(0, 1, (2 + 3N,), float32)``, its own normalized position
      (2), every UAV's normalized position in UAV order (2N) and a one-hot id (N); see
      ``NomaSimulator.agent_observations``.
    * Action: ``Discrete(A)``, ``0`` left, ``1`` up, ``2`` right, ``3`` down, ``4`` hover
      (when ``scenario.hover``): an integer (Python, numpy or 0-d tensor; floats such as
      ``2.0`` and bools are refused, as by every face). A masked (off-grid) move leaves the UAV
      in place, or raises ``ActionError`` (a ``ValueError``) with ``strict=True``.
    * Reward of agent i: eq. (20), its rate, or ``local_collision_penalty`` (-5) when it shares
      its cell (``outcome.rewards.per_uav``).
    * Episodes end by truncation after ``scenario.episode_length`` steps (all agents at once;
      terminations are always False); then ``agents`` is empty until ``reset``.
    * Infos of agent i: ``"action_mask"`` ``[A]`` int8 for its NEXT move, ``"rate"`` (float),
      ``"invalid_move"`` (bool) and ``"position"`` ``[2]`` int64 1-based cell.
    * ``state()``: ``[2N]`` float32 normalized positions, for centralized critics and mixers.

    Args:
        scenario: A ``ScenarioConfig`` or a preset name from ``configs/``.
        strict: Raise ``ValueError`` on a masked move instead of leaving the UAV in place.
        start_cells: ``[N, 2]`` fixed 1-based start cells overriding ``scenario.start``.

    ``reset(seed=...)`` reseeds the simulator (equal seeds, equal episodes); without a seed
    the simulator continues its stream, which starts from seed 0. A seed is a whole number in
    ``0 .. 2^63 - 1`` (the seed rule of every face: bools, floats, strings and negative seeds
    are refused). A ``step`` after the episode's end (or before the first ``reset``) raises
    ``EpisodeEndedError``. Options as for
    ``UavNomaGymEnv.reset``: ``"start_cells"`` (this episode only) and ``"user_draws"``.
    """

    metadata = {"name": "uav_noma_v0", "render_modes": []}  # noqa: RUF012

    def __init__(
        self,
        scenario: ScenarioConfig | str = "paper_2uav",
        strict: bool = False,
        start_cells: Any = None,
    ) -> None:
        scenario = resolve_scenario(scenario)
        self.scenario = scenario
        self.render_mode = None
        # One copy's own per-copy stream, so that the compiled step (OneCopy) can draw it.
        self.sim = NomaSimulator(
            scenario, batch_size=1, strict=strict, start_cells=start_cells, seeding="per_copy"
        )
        self._fast = OneCopy(self.sim) if not OneCopy.problems(self.sim) else None
        self._strict = strict
        n, dim = self.sim.n_uavs, self.sim.observation_dim
        self.possible_agents = [f"uav_{i}" for i in range(n)]
        self.agents: list[str] = []
        self._agent_index = {a: i for i, a in enumerate(self.possible_agents)}
        self._what = {a: f"{_WHAT}[{a!r}]" for a in self.possible_agents}  # for messages
        self._flags = {v: dict.fromkeys(self.possible_agents, v) for v in (False, True)}
        self.observation_spaces = {
            a: spaces.Box(0.0, 1.0, shape=(dim,), dtype=np.float32) for a in self.possible_agents
        }
        self.action_spaces = {a: spaces.Discrete(self.sim.n_actions) for a in self.possible_agents}
        self.state_space = spaces.Box(0.0, 1.0, shape=(2 * n,), dtype=np.float32)

    # ------------------------------------------------------------------ PettingZoo API
    def observation_space(self, agent: str) -> spaces.Box:
        """The observation space of ``agent`` (the same object on every call)."""
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Discrete:
        """The action space of ``agent`` (the same object on every call)."""
        return self.action_spaces[agent]

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Start a new episode with every agent live.

        Args:
            seed: Reseeds the simulator; None continues its random stream.
            options: ``"start_cells"`` and/or ``"user_draws"``; see ``UavNomaGymEnv``.

        Returns:
            ``(observations, infos)``, keyed by agent.

        Raises:
            ConfigError: For a seed that is not a whole number in ``0 .. 2^63 - 1``.
        """
        fast = self._fast
        if fast is not None and not options and self.sim.replay is None:
            seed = check_seed(seed, "UavNomaParallelEnv.reset")
            if seed is not None:
                self.sim.seed(seed)
            fast.reset()
            self.agents = list(self.possible_agents)
            return self._fast_observations(fast)
        reset_simulator(self.sim, seed, options, "UavNomaParallelEnv.reset")
        self.agents = list(self.possible_agents)
        return self._observations(), self._infos(None)

    def step(self, actions: dict[str, Any]) -> _Step:
        """Move every UAV one cell and score the slot.

        Args:
            actions: One integer move in ``0..A-1`` for every live agent.

        Returns:
            ``(observations, rewards, terminations, truncations, infos)`` keyed by agent;
            rewards are eq. (20).

        Raises:
            EpisodeEndedError: A ``RuntimeError``: if no agent is live (the episode ended, or
                ``reset`` was never called).
            ValueError: If an agent's action is missing or unknown.
            ActionError: A ``ValueError``: if an action is not an integer in ``0..A-1``
                (``check_actions``; the message names the agent), or, in strict mode, if a UAV
                chooses a masked move (the message names the UAV). Nothing moves.
        """
        check_not_ended(self.sim, "UavNomaParallelEnv.step", "call reset()")
        if not self.agents:
            raise EpisodeEndedError(
                "UavNomaParallelEnv.step: no live agents (reset() was not called); call reset() "
                "before stepping"
            )
        if type(actions) is not dict and not isinstance(actions, Mapping):
            raise ActionError(
                f"{_WHAT} = {_short(actions)} is not a dict: give one move for every live "
                f"agent, keyed by its name ({', '.join(self.agents)})"
            )
        # Every agent is live until the episode ends: the actions' keys are the agents'.
        if actions.keys() != self._agent_index.keys():
            missing = [a for a in self.agents if a not in actions]
            unknown = [a for a in actions if a not in self._agent_index]
            raise ValueError(
                f"actions must name every live agent: missing {missing}, unknown {unknown}"
            )
        fast = self._fast
        if fast is not None and self.sim.replay is None:
            agents = self.possible_agents
            values = [actions[a] for a in agents]
            plain = plain_moves(values, self.sim.n_actions)
            if plain is None:  # each agent's action checked alone: a message names the agent
                plain = np.array([self._move(v, a) for v, a in zip(values, agents, strict=True)])
            return self._fast_step(fast, plain)
        moves = [
            check_actions(actions[a], (), self.sim.n_actions, self._what[a]).cpu()
            for a in self.possible_agents
        ]
        joint = torch.stack(moves)
        outcome = self.sim.step(joint.reshape(1, -1), _WHAT)
        per_uav = outcome.rewards.per_uav[0].tolist()
        rewards = {a: float(per_uav[i]) for i, a in enumerate(self.possible_agents)}
        truncated = bool(outcome.truncated[0])
        terminations = dict.fromkeys(self.possible_agents, False)
        truncations = dict.fromkeys(self.possible_agents, truncated)
        obs, infos = self._observations(), self._infos(outcome)
        if truncated:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def _move(self, value: Any, agent: str) -> int:
        """One agent's move by the action rule (``check_actions``), as an int."""
        what = self._what[agent]
        if isinstance(value, torch.Tensor):
            return int(check_actions(value, (), self.sim.n_actions, what))
        return check_move(value, self.sim.n_actions, what)

    def _fast_step(self, fast: OneCopy, moves: np.ndarray) -> _Step:
        """``step`` through the compiled slot: the same values as the simulator's step."""
        _, _, _, truncated = fast.step(moves, self._strict, _WHAT)
        agents = self.possible_agents
        rewards = dict(zip(agents, fast.buffers.per_uav.tolist(), strict=True))
        terminations = self._flags[False].copy()  # a copy of a made dict: cheaper than fromkeys
        truncations = self._flags[truncated].copy()
        observations, infos = self._fast_observations(fast)
        if truncated:
            self.agents = []
        return observations, rewards, terminations, truncations, infos

    def _fast_observations(
        self, fast: OneCopy
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """``_observations`` and ``_infos``, from ``OneCopy``'s buffers.

        One new array per field, handed out by rows: no agent's row is another's, and none is
        a buffer (overwritten by the next slot).
        """
        out, agents = fast.buffers, self.possible_agents
        infos = {
            a: {"action_mask": m, "rate": r, "invalid_move": i, "position": p}
            for a, m, r, i, p in zip(
                agents,
                out.masks.copy(),
                out.rate.tolist(),
                out.invalid.tolist(),
                out.positions.copy(),
                strict=True,
            )
        }
        return dict(zip(agents, out.observations.copy(), strict=True)), infos

    def state(self) -> np.ndarray:
        """``[2N]`` float32 normalized positions ``(x_1, y_1, ..., x_N, y_N)``."""
        return self.sim.global_state()[0].cpu().numpy().astype(np.float32)

    # ------------------------------------------------------------------ extras
    def replay_users(self, draws: Any) -> None:
        """Evaluation mode with common random numbers; see ``NomaSimulator.replay_users``.

        Args:
            draws: ``[T, C]`` bool user draws, or None to return to sampling.
        """
        self.sim.replay_users(None if draws is None else torch.as_tensor(np.asarray(draws)))

    def _observations(self) -> dict[str, np.ndarray]:
        obs = self.sim.agent_observations()[0].cpu().numpy().astype(np.float32)
        return {a: obs[i].copy() for i, a in enumerate(self.possible_agents)}

    def _infos(self, outcome: SlotOutcome | None) -> dict[str, dict[str, Any]]:
        sim = self.sim
        mask = sim.action_mask()[0].cpu().numpy().astype(np.int8)
        pos = sim.positions()[0].cpu().numpy().astype(np.int64)
        n = sim.n_uavs
        rate = [0.0] * n if outcome is None else outcome.rewards.rate[0].tolist()
        invalid = [False] * n if outcome is None else outcome.invalid[0].tolist()
        infos = {
            a: {
                "action_mask": mask[i].copy(),
                "rate": float(rate[i]),
                "invalid_move": bool(invalid[i]),
                "position": pos[i].copy(),
            }
            for i, a in enumerate(self.possible_agents)
        }
        demand = sim.scenario.observation.demand
        if demand != "none":
            # The env's demand map [Nx, Ny] (see UavNomaEnv), the same for every agent.
            users = None if outcome is None else outcome.users
            grid = sim.demand_map(users, demand)[0].cpu().numpy()
            for info in infos.values():
                info["demand"] = grid.copy()
        return infos
