"""``UavNomaGymEnv``: one copy of the simulator as a Gymnasium env with a joint (centralized) agent.

Registered as ``deepnoma/UavNoma-v0`` by ``import deepnoma.envs``::

    import gymnasium
    import deepnoma.envs  # noqa: F401  (registers the id)

    env = gymnasium.make("deepnoma/UavNoma-v0", scenario="small_2uav")
    obs, info = env.reset(seed=0)
    action = env.action_space.sample(mask=tuple(info["action_mask"]))
    obs, reward, terminated, truncated, info = env.step(action)

The face holds no reward logic: ``step`` calls ``NomaSimulator.step`` and reads its outcome.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.envs.registration import EnvSpec

from deepnoma import physics
from deepnoma.config import ScenarioConfig
from deepnoma.envs.simulator import NomaSimulator, SlotOutcome, resolve_scenario

__all__ = ["ENV_ID", "UavNomaGymEnv"]

ENV_ID = "deepnoma/UavNoma-v0"
"""The Gymnasium id of ``UavNomaGymEnv``."""

_ENTRY_POINT = "deepnoma.envs.gym_env:UavNomaGymEnv"
_UAV_CHARS = "0123456789abcdefghijklmnopqrstuvwxyz#"


def _numpy(t: torch.Tensor) -> np.ndarray:
    """A fresh numpy copy of a tensor (never a view of simulator state)."""
    return t.detach().cpu().numpy().copy()


def reset_simulator(sim: NomaSimulator, seed: int | None, options: dict[str, Any] | None) -> None:
    """The reset shared by the Gymnasium and PettingZoo faces.

    Args:
        sim: The simulator (batch size 1).
        seed: When given, reseed the simulator's generator first (same seed, same episode);
            when None, continue its random stream.
        options: Optional ``"start_cells"`` (``[N, 2]`` 1-based cells for this episode only) and
            ``"user_draws"`` (``[T, C]`` bool, for ``NomaSimulator.replay_users``; kept for later
            episodes until replaced; ``None`` returns to sampling). Other keys are ignored.
    """
    options = options or {}
    if seed is not None:
        sim.seed(seed)
    if "user_draws" in options:
        draws = options["user_draws"]
        sim.replay_users(None if draws is None else torch.as_tensor(np.asarray(draws)))
    sim.reset(start_cells=options.get("start_cells"))


@dataclass(frozen=True)
class _Last:
    """What ``render`` shows besides the UAVs: the latest slot's users and reward."""

    users: np.ndarray
    reward: float | None


class UavNomaGymEnv(gymnasium.Env):
    """Multi-UAV uplink NOMA grid world as one centralized Gymnasium agent.

    ## Description
    N UAVs fly over an ``Nx x Ny`` grid at a fixed altitude, serving ground users by uplink
    NOMA. Every slot each UAV moves one cell (left, up, right, down; optionally hover), users
    appear at random in the candidate cells of the scenario, each joins the UAV of highest
    gain (eq. 9), and the team earns the sum of the UAV rates (eq. 7), or a penalty when two
    UAVs share a cell. One agent chooses the joint move of all UAVs. This is a thin face over
    ``deepnoma.envs.NomaSimulator`` (batch size 1), the same simulator as the TorchRL
    ``UavNomaEnv`` and the PettingZoo ``UavNomaParallelEnv``.

    ## Action Space
    ``MultiDiscrete([A] * N)``: one move per UAV, ``0`` left (x - 1), ``1`` up (y + 1),
    ``2`` right (x + 1), ``3`` down (y - 1) and, when ``scenario.hover`` is set (``A = 5``),
    ``4`` hover. A move off the grid is masked (see ``info["action_mask"]``); if chosen anyway
    the UAV stays in place and ``info["invalid_move"]`` flags it, or, with ``strict=True``,
    ``step`` raises ``ValueError``. Sample a legal joint move with
    ``env.action_space.sample(mask=tuple(info["action_mask"]))``.

    ## Observation Space
    ``MultiDiscrete([Nx, Ny] * N)``, int64, flattened: ``(x_1 - 1, y_1 - 1, ..., x_N - 1,
    y_N - 1)``, the 0-based cell of every UAV in UAV order (1-based cells are in
    ``info["positions"]``).

    ## Starting State
    The ``start_cells`` argument or, failing it, ``scenario.start``; when both are None,
    uniformly random distinct cells drawn from the simulator's generator. ``reset`` may
    override the start cells for one episode (``options["start_cells"]``).

    ## Rewards
    Eq. (7): the sum of the UAV rates ``log2(1 + P / sigma^2 * sum of served gains)`` when all
    UAVs are in distinct cells, else ``scenario.channel.collision_penalty`` (-50). The
    per-UAV reward of eq. (20) is in ``info["per_uav_reward"]``. All rewards come from
    ``deepnoma.physics``.

    ## Episode End
    The task is continuing: ``terminated`` is always False and ``truncated`` becomes True after
    ``scenario.episode_length`` steps. Call ``reset`` then; stepping on keeps ``truncated``
    True (and fails once replayed user draws run out).

    ## Information
    ``reset`` and ``step`` return an ``info`` dict (fresh arrays every call) with

    * ``"action_mask"`` ``[N, A]`` int8: 1 for the moves allowed at the NEXT step.
    * ``"per_uav_reward"`` ``[N]`` float32: eq. (20) (zeros after ``reset``).
    * ``"rate"`` ``[N]`` float32: rate of every UAV (zeros after ``reset``).
    * ``"users"`` ``[C]`` bool: users present in the ``C`` candidate cells this slot, in the
      order of ``env.sim.user_cells``.
    * ``"assoc"`` ``[C]`` int64: the UAV serving each candidate cell, -1 where no user.
    * ``"collision"`` bool: two or more UAVs share a cell.
    * ``"invalid_move"`` ``[N]`` bool: the UAV chose a masked move and stayed in place.
    * ``"positions"`` ``[N, 2]`` int64: 1-based ``(x, y)`` cells.
    * ``"slot"`` int: steps taken in the episode.

    ## Arguments
    * ``scenario``: A ``ScenarioConfig`` or a preset name from ``configs/`` (default
      ``"paper_2uav"``).
    * ``render_mode``: None or ``"ansi"`` (a text grid from ``render``).
    * ``strict``: Raise ``ValueError`` on a masked move instead of leaving the UAV in place.
    * ``start_cells``: ``[N, 2]`` fixed 1-based start cells overriding ``scenario.start``.

    ``reset(seed=...)`` reseeds the simulator's own generator, so equal seeds give equal
    episodes; without a seed the simulator continues its stream, which starts from seed 0
    (as for ``UavNomaEnv(seed=None)``). ``reset`` options: ``"start_cells"`` (this episode
    only) and ``"user_draws"`` (``[T, C]`` bool from ``deepnoma.envs.draw_user_sequence``,
    replayed from slot 0 of every episode until replaced; ``None`` returns to sampling).

    ## Version History
    * v0: Initial version.
    """

    metadata = {"render_modes": ["ansi"], "render_fps": 4}  # noqa: RUF012

    def __init__(
        self,
        scenario: ScenarioConfig | str = "paper_2uav",
        render_mode: str | None = None,
        strict: bool = False,
        start_cells: Any = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode={render_mode!r} is not supported; use one of "
                f"{self.metadata['render_modes']} or None"
            )
        scenario = resolve_scenario(scenario)
        self.scenario = scenario
        self.render_mode = render_mode
        self.sim = NomaSimulator(scenario, batch_size=1, strict=strict, start_cells=start_cells)
        n, a = self.sim.n_uavs, self.sim.n_actions
        self.action_space = spaces.MultiDiscrete(np.full(n, a, dtype=np.int64), dtype=np.int64)
        self.observation_space = spaces.MultiDiscrete(
            np.tile(np.array([self.sim.nx, self.sim.ny], dtype=np.int64), n), dtype=np.int64
        )
        # A spec that rebuilds this very env (``gymnasium.make`` replaces it with its own).
        self.spec = EnvSpec(
            id=ENV_ID,
            entry_point=_ENTRY_POINT,
            kwargs={"scenario": scenario, "strict": strict, "start_cells": start_cells},
        )
        self._last = _Last(np.zeros(self.sim.user_cells.shape[0], dtype=bool), None)

    # ------------------------------------------------------------------ Gymnasium API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start a new episode.

        Args:
            seed: Reseeds the simulator (and ``np_random``); None continues the random stream.
            options: ``"start_cells"`` and/or ``"user_draws"``; see the class docstring.

        Returns:
            ``(observation, info)``.
        """
        super().reset(seed=seed)
        reset_simulator(self.sim, seed, options)
        self._last = _Last(np.zeros(self.sim.user_cells.shape[0], dtype=bool), None)
        return self._observation(), self._info(None)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Move every UAV one cell and score the slot.

        Args:
            action: ``[N]`` integer moves in ``0..A-1`` (array, list or tuple).

        Returns:
            ``(observation, reward, terminated, truncated, info)``; reward is eq. (7).

        Raises:
            ValueError: If the action has the wrong shape or values, or, in strict mode, if a
                UAV chooses a masked move (the message names the UAV).
        """
        arr = np.asarray(action)
        if arr.shape != (self.sim.n_uavs,) or not np.issubdtype(arr.dtype, np.integer):
            raise ValueError(
                f"action must be {self.sim.n_uavs} integers (one move per UAV), got {action!r}"
            )
        outcome = self.sim.step(torch.as_tensor(arr, dtype=torch.long).view(1, -1))
        reward = float(outcome.rewards.central[0])
        self._last = _Last(_numpy(outcome.users[0]), reward)
        truncated = bool(outcome.truncated[0])
        return self._observation(), reward, False, truncated, self._info(outcome)

    def render(self) -> str | None:
        """The grid as text (``render_mode="ansi"``), top row ``y = Ny``.

        ``0``-``9``, ``a``-``z``: the UAV of that index (``#`` beyond 36); ``X``: several
        UAVs; ``@``: a user present this slot; ``o``: a candidate user cell without a user;
        ``.``: other cells. Without a render mode it warns and returns None.
        """
        if self.render_mode is None:
            gymnasium.logger.warn(
                "render() called without a render_mode; create the env with "
                'render_mode="ansi" to get a text grid.'
            )
            return None
        sim = self.sim
        board = [["."] * sim.nx for _ in range(sim.ny)]
        for (x, y), present in zip(sim.user_cells.tolist(), self._last.users, strict=True):
            board[sim.ny - y][x - 1] = "@" if present else "o"
        here: dict[tuple[int, int], list[int]] = {}
        for i, (x, y) in enumerate(sim.positions()[0].tolist()):
            here.setdefault((x, y), []).append(i)
        for (x, y), uavs in here.items():
            board[sim.ny - y][x - 1] = "X" if len(uavs) > 1 else _UAV_CHARS[min(uavs[0], 36)]
        reward = "-" if self._last.reward is None else f"{self._last.reward:.4f}"
        head = f"slot {int(sim.slot[0])}/{sim.episode_length}  reward {reward}"
        return "\n".join([head, *("".join(row) for row in board)]) + "\n"

    # ------------------------------------------------------------------ extras
    def replay_users(self, draws: Any) -> None:
        """Evaluation mode with common random numbers; see ``NomaSimulator.replay_users``.

        Args:
            draws: ``[T, C]`` bool user draws, or None to return to sampling.
        """
        self.sim.replay_users(None if draws is None else torch.as_tensor(np.asarray(draws)))

    def _observation(self) -> np.ndarray:
        return _numpy(self.sim.positions()[0] - 1).reshape(-1).astype(np.int64)

    def _info(self, outcome: SlotOutcome | None) -> dict[str, Any]:
        sim = self.sim
        n, c = sim.n_uavs, sim.user_cells.shape[0]
        if outcome is None:
            per_uav = np.zeros(n, dtype=np.float32)
            rate = np.zeros(n, dtype=np.float32)
            users = np.zeros(c, dtype=bool)
            assoc = np.full(c, -1, dtype=np.int64)
            invalid = np.zeros(n, dtype=bool)
            collision = bool(physics.shared_cells(sim.index[0]).any())
        else:
            r = outcome.rewards
            per_uav = _numpy(r.per_uav[0]).astype(np.float32)
            rate = _numpy(r.rate[0]).astype(np.float32)
            users = _numpy(outcome.users[0]).astype(bool)
            assoc = _numpy(r.assoc[0]).astype(np.int64)
            invalid = _numpy(outcome.invalid[0]).astype(bool)
            collision = bool(r.shared[0].any())
        return {
            "action_mask": _numpy(sim.action_mask()[0]).astype(np.int8),
            "per_uav_reward": per_uav,
            "rate": rate,
            "users": users,
            "assoc": assoc,
            "collision": collision,
            "invalid_move": invalid,
            "positions": _numpy(sim.positions()[0]).astype(np.int64),
            "slot": int(sim.slot[0]),
        }
