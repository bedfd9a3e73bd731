"""``UavNomaVectorEnv``: the batched simulator as a Gymnasium ``VectorEnv`` (B copies, one call).

The ``vector_entry_point`` of ``deepnoma/UavNoma-v0``::

    import gymnasium
    import deepnoma.envs  # noqa: F401  (registers the id)

    envs = gymnasium.make_vec(
        "deepnoma/UavNoma-v0", num_envs=64, vectorization_mode="vector_entry_point",
        scenario="small_2uav",
    )
    obs, info = envs.reset(seed=0)  # obs [64, 2N]
    obs, rewards, terminations, truncations, info = envs.step(envs.action_space.sample())

Each copy behaves as one ``UavNomaGymEnv`` would inside Gymnasium's ``SyncVectorEnv`` with the same
autoreset mode, but the B copies are stepped together by one ``NomaSimulator`` instead of one env
object each.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from gymnasium.envs.registration import EnvSpec
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from deepnoma.config import ScenarioConfig
from deepnoma.envs.gym_env import (
    ENTRY_POINT,
    ENV_ID,
    VECTOR_ENTRY_POINT,
    JointAction,
    action_mask_of,
    check_options,
    decode_actions,
    info_arrays,
    make_spaces,
)
from deepnoma.envs.rules import check_not_ended, check_seed
from deepnoma.envs.simulator import NomaSimulator, Seeding, resolve_scenario
from deepnoma.errors import ConfigError

__all__ = ["UavNomaVectorEnv"]

_WHAT = "UavNomaVectorEnv.step: actions"


def _autoreset_mode(value: AutoresetMode | str) -> AutoresetMode:
    """An ``AutoresetMode`` from itself or its value (``"NextStep"``, ``"SameStep"``, ...)."""
    if isinstance(value, AutoresetMode):
        return value
    try:
        return AutoresetMode(value)
    except ValueError:
        choices = [m.value for m in AutoresetMode]
        raise ConfigError(
            f"autoreset_mode={value!r} is not a Gymnasium autoreset mode: use one of {choices} "
            "or a gymnasium.vector.AutoresetMode"
        ) from None


class UavNomaVectorEnv(VectorEnv):
    """``num_envs`` copies of ``UavNomaGymEnv`` stepped together by one batched simulator.

    Spaces are those of ``UavNomaGymEnv`` batched (``gymnasium.vector.utils.batch_space``):
    observations ``[B, 2N]`` int64; actions ``[B, N]`` (multi-discrete) or ``[B]`` joint
    indices (``joint_action="discrete"``). Rewards are ``[B]`` float64 (eq. 7), terminations
    ``[B]`` bool (always False: the task is continuing) and truncations ``[B]`` bool (True at
    ``scenario.episode_length``). The info holds the keys of ``UavNomaGymEnv``'s info, each
    ``[B, ...]``, with Gymnasium's ``"_key"`` ``[B]`` bool masks of the copies that report them
    (all, except after a ``reset`` of some copies only).

    Autoreset (``metadata["autoreset_mode"]``), as Gymnasium's ``SyncVectorEnv`` does it:

    * ``NEXT_STEP`` (default): the step after a copy's episode ends resets that copy instead
      of stepping it (its action is ignored) and returns its first observation, reward 0,
      not terminated or truncated, and the info of a reset.
    * ``SAME_STEP``: a copy whose episode ends is reset in the same step; the step returns
      the new episode's first observation and info, with the last observation in
      ``info["final_obs"]`` (an object array, None for the other copies) and its info in
      ``info["final_info"]`` (masked by ``"_final_obs"`` and ``"_final_info"``).
    * ``DISABLED``: no autoreset; reset finished copies with
      ``reset(options={"reset_mask": mask})``: a step while a copy's episode has ended raises
      ``EpisodeEndedError``, as ``UavNomaGymEnv`` does.

    Args:
        num_envs: B, the number of copies.
        scenario: A ``ScenarioConfig`` or a preset name.
        strict: Raise ``ActionError`` on a masked move instead of leaving the UAV in place.
        start_cells: ``[N, 2]`` fixed 1-based start cells overriding ``scenario.start``.
        joint_action: ``"multi_discrete"`` or ``"discrete"``, as for ``UavNomaGymEnv``.
        autoreset_mode: An ``AutoresetMode`` or its value.
        seeding: The simulator's random-stream layout, ``"shared"`` or ``"per_copy"`` (see
            ``NomaSimulator``).
        device: torch device of the simulator.
        render_mode: None only (rendering is per copy: use ``UavNomaGymEnv``).

    ``reset(seed=s)`` reseeds the simulator (equal seeds, equal batches; per copy, copy b is a
    one-copy simulator seeded ``sim.copy_seeds[b]``); without a seed the random stream goes on.
    A seed is a whole number in ``0 .. 2^63 - 1`` (the seed rule of every face), one for all
    the copies.
    ``reset`` options: ``"start_cells"`` and ``"user_draws"`` (``[T, C]`` for every copy or
    ``[T, B, C]``) as for ``UavNomaGymEnv``, and ``"reset_mask"`` (``[B]`` bool: reset these
    copies only; the others keep their state and their entries of the returned observation).

    Raises:
        ConfigError: If ``num_envs`` is not a positive integer, ``autoreset_mode`` or
            ``joint_action`` is unknown, ``render_mode`` is not None, or the discrete joint
            action would enumerate more than ``MAX_DISCRETE_JOINT_ACTIONS``.
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}  # noqa: RUF012

    def __init__(
        self,
        num_envs: int = 1,
        scenario: ScenarioConfig | str = "paper_2uav",
        strict: bool = False,
        start_cells: Any = None,
        joint_action: JointAction = "multi_discrete",
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        seeding: Seeding = "shared",
        device: torch.device | str = "cpu",
        render_mode: str | None = None,
    ) -> None:
        check_options(render_mode, self.metadata["render_modes"], joint_action)
        if (
            isinstance(num_envs, bool)
            or not isinstance(num_envs, (int, np.integer))
            or num_envs < 1
        ):
            raise ConfigError(f"num_envs={num_envs!r} must be a positive integer (the copies B)")
        mode = _autoreset_mode(autoreset_mode)
        scenario = resolve_scenario(scenario)
        self.scenario = scenario
        self.joint_action: JointAction = joint_action
        self.autoreset_mode = mode
        self.metadata = {**type(self).metadata, "autoreset_mode": mode}
        self.render_mode = None
        self.num_envs = int(num_envs)
        self.sim = NomaSimulator(
            scenario, self.num_envs, device, strict=strict, start_cells=start_cells, seeding=seeding
        )
        self.single_observation_space, self.single_action_space = make_spaces(
            self.sim, joint_action
        )
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._finished = torch.zeros(self.num_envs, dtype=torch.bool, device=self.sim.device)
        # A spec that rebuilds this very env (``gymnasium.make_vec`` replaces it with its own).
        self.spec = EnvSpec(
            id=ENV_ID,
            entry_point=ENTRY_POINT,
            vector_entry_point=VECTOR_ENTRY_POINT,
            kwargs={
                "num_envs": self.num_envs,
                "scenario": scenario,
                "strict": strict,
                "start_cells": start_cells,
                "joint_action": joint_action,
                "autoreset_mode": mode,
                "seeding": seeding,
            },
        )

    # ------------------------------------------------------------------ Gymnasium API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start new episodes in every copy (or in ``options["reset_mask"]``).

        Args:
            seed: Reseeds the simulator; None continues the random stream.
            options: ``"start_cells"``, ``"user_draws"`` and/or ``"reset_mask"``; see the class.

        Returns:
            ``(observations [B, 2N], info)``.

        Raises:
            ConfigError: If the seed is not a whole number in ``0 .. 2^63 - 1`` or None (one
                seed for the B copies, which share one simulator; ``seeding='per_copy'`` gives
                each copy its own stream from it), or ``reset_mask`` is not ``[B]``.
        """
        seed = check_seed(seed, "UavNomaVectorEnv.reset")
        super().reset(seed=seed)
        options = options or {}
        rows = None
        if "reset_mask" in options:
            mask = np.asarray(options["reset_mask"])
            if mask.dtype != np.bool_ or mask.shape != (self.num_envs,) or not mask.any():
                raise ConfigError(
                    "UavNomaVectorEnv.reset: options['reset_mask'] must be a bool array of shape "
                    f"[{self.num_envs}] with at least one True, got {mask.dtype} of shape "
                    f"{list(mask.shape)}"
                )
            rows = torch.as_tensor(mask, device=self.sim.device)
        if seed is not None:
            self.sim.seed(int(seed))
        if "user_draws" in options:
            draws = options["user_draws"]
            self.sim.replay_users(None if draws is None else torch.as_tensor(np.asarray(draws)))
        self.sim.reset(rows, start_cells=options.get("start_cells"))
        info = info_arrays(self.sim, None, None, self.joint_action)
        if rows is None:
            self._finished = torch.zeros_like(self._finished)
            return self._observations(), self._batched(info, None)
        self._finished = self._finished & ~rows
        return self._observations(), self._batched(info, rows.cpu().numpy())

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Move every UAV of every copy one cell and score the slot (autoresetting as set).

        Args:
            actions: ``[B, N]`` integer moves, or ``[B]`` joint actions (discrete form).

        Returns:
            ``(observations, rewards, terminations, truncations, info)``, each ``[B, ...]``.

        Raises:
            ActionError: If the actions break the rule of every face, or, in strict mode, a copy
                that steps chooses a masked move. Nothing moves.
            EpisodeEndedError: A ``RuntimeError``: if a copy that would step has ended its
                episode (``DISABLED`` autoreset without a ``reset_mask`` reset of it).
        """
        moves = decode_actions(actions, self.sim, self.joint_action, _WHAT, batched=True)
        b = self.num_envs
        how = 'reset it (reset(options={"reset_mask": ...}))'
        if self.autoreset_mode == AutoresetMode.NEXT_STEP and bool(self._finished.any()):
            # The finished copies reset instead of stepping, as in SyncVectorEnv.
            fresh = self._finished
            check_not_ended(self.sim, "UavNomaVectorEnv.step", how, active=~fresh)
            outcome = self.sim.step(moves, _WHAT, active=~fresh)
            self.sim.reset(fresh)
        else:
            fresh = None
            check_not_ended(self.sim, "UavNomaVectorEnv.step", how)
            outcome = self.sim.step(moves, _WHAT)
        truncated = outcome.truncated if fresh is None else outcome.truncated & ~fresh
        rewards = (
            outcome.rewards.central
            if fresh is None
            else outcome.rewards.central.masked_fill(fresh, 0.0)
        )
        info = info_arrays(self.sim, outcome, fresh, self.joint_action)
        ended = truncated.cpu().numpy().astype(bool)
        extra: dict[str, Any] = {}
        if self.autoreset_mode == AutoresetMode.SAME_STEP and ended.any():
            # Keep the last observation and info of the finished copies, then reset them.
            final_obs = np.full(b, None, dtype=object)
            last = self._observations()
            for i in np.flatnonzero(ended):
                final_obs[i] = last[i]
            zeros = {k: np.zeros_like(v) for k, v in info.items()}
            extra = {
                "final_obs": final_obs,
                "_final_obs": ended.copy(),
                "final_info": self._batched(_rows(ended, info, zeros), ended),
                "_final_info": ended.copy(),
            }
            self.sim.reset(truncated)
            info = _rows(ended, info_arrays(self.sim, None, None, self.joint_action), info)
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            self._finished = truncated
        rew = rewards.detach().cpu().numpy().astype(np.float64)
        terminated = np.zeros(b, dtype=bool)
        return self._observations(), rew, terminated, ended, {**extra, **self._batched(info, None)}

    # ------------------------------------------------------------------ extras
    def action_masks(self) -> np.ndarray:
        """``[B, A^N]`` (discrete) or ``[B, N * A]`` (multi-discrete) bool allowed actions."""
        mask = action_mask_of(self.sim, self.joint_action)
        return mask.reshape(self.num_envs, -1).cpu().numpy().astype(bool)

    def replay_users(self, draws: Any) -> None:
        """Evaluation mode with common random numbers; see ``NomaSimulator.replay_users``.

        Args:
            draws: ``[T, C]`` or ``[T, B, C]`` bool user draws, or None to return to sampling.
        """
        self.sim.replay_users(None if draws is None else torch.as_tensor(np.asarray(draws)))

    # ------------------------------------------------------------------ helpers
    def _observations(self) -> np.ndarray:
        obs = (self.sim.positions() - 1).reshape(self.num_envs, -1)
        return obs.cpu().numpy().astype(np.int64)

    def _batched(self, info: dict[str, np.ndarray], rows: np.ndarray | None) -> dict[str, Any]:
        """Gymnasium's vector-info layout: every key with its ``"_key"`` ``[B]`` bool mask.

        Args:
            info: ``[B, ...]`` arrays.
            rows: ``[B]`` bool copies that report the info (the others are zeroed), or None
                for all.
        """
        if rows is not None:
            info = _rows(rows, info, {k: np.zeros_like(v) for k, v in info.items()})
        out: dict[str, Any] = {}
        for key, value in info.items():
            out[key] = value
            out[f"_{key}"] = np.ones(self.num_envs, dtype=bool) if rows is None else rows.copy()
        return out


def _rows(
    pick: np.ndarray, chosen: dict[str, np.ndarray], other: dict[str, np.ndarray]
) -> dict[str, np.ndarray]:
    """Per key, ``chosen``'s entries in the ``[B]`` rows ``pick`` and ``other``'s elsewhere."""
    out = {}
    for key, value in chosen.items():
        where = pick.reshape(-1, *([1] * (value.ndim - 1)))
        out[key] = np.where(where, value, other[key]).astype(value.dtype)
    return out
