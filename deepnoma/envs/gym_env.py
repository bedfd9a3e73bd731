"""``UavNomaGymEnv``: one copy of the simulator as a Gymnasium env with a joint (centralized) agent.

Registered as ``deepnoma/UavNoma-v0`` by ``import deepnoma.envs``, or on the fly by naming the
module in the id (Gymnasium 1.x imports it)::

    import gymnasium

    env = gymnasium.make("deepnoma.envs:deepnoma/UavNoma-v0", scenario="small_2uav")
    obs, info = env.reset(seed=0)
    action = env.action_space.sample(mask=tuple(info["action_mask"]))
    obs, reward, terminated, truncated, info = env.step(action)

``joint_action="discrete"`` gives one ``Discrete(A^N)`` action (for learners such as SB3's DQN),
``env.unwrapped.action_masks()`` the mask sb3-contrib's ``MaskablePPO`` reads, and
``gymnasium.make_vec(ENV_ID, num_envs=B, vectorization_mode="vector_entry_point")`` the batched
``UavNomaVectorEnv``. The face holds no reward logic: ``step`` calls ``NomaSimulator.step`` and
reads its outcome.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import gymnasium
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.envs.registration import EnvSpec

from deepnoma import physics
from deepnoma.actions import (
    check_actions,
    check_actions_numpy,
    check_joint_actions,
    joint_action_mask,
    split_joint_actions,
)
from deepnoma.config import ScenarioConfig
from deepnoma.envs.one_copy import OneCopy
from deepnoma.envs.rules import check_not_ended, check_seed
from deepnoma.envs.simulator import NomaSimulator, SlotOutcome, resolve_scenario
from deepnoma.errors import ConfigError

__all__ = [
    "ENTRY_POINT",
    "ENV_ID",
    "JOINT_ACTIONS",
    "MAX_DISCRETE_JOINT_ACTIONS",
    "VECTOR_ENTRY_POINT",
    "JointAction",
    "UavNomaGymEnv",
    "render_rgb",
]

ENV_ID = "deepnoma/UavNoma-v0"
"""The Gymnasium id of ``UavNomaGymEnv`` (and, vectorized, of ``UavNomaVectorEnv``)."""

ENTRY_POINT = "deepnoma.envs.gym_env:UavNomaGymEnv"
VECTOR_ENTRY_POINT = "deepnoma.envs.vector_env:UavNomaVectorEnv"

JOINT_ACTIONS = ("multi_discrete", "discrete")
"""The forms of the joint action: one move per UAV, or one flat index over all joint moves."""

JointAction = Literal["multi_discrete", "discrete"]

MAX_DISCRETE_JOINT_ACTIONS = 2**20
"""The most joint actions ``A^N`` that ``joint_action="discrete"`` enumerates (its mask is
``A^N`` entries a step)."""

_UAV_CHARS = "0123456789abcdefghijklmnopqrstuvwxyz#"
_WHAT = "UavNomaGymEnv.step: action"

# rgb_array colours: the UAVs cycle through a ten-colour palette (matplotlib's "tab10").
_PALETTE = np.array(
    [
        [31, 119, 180],
        [255, 127, 14],
        [44, 160, 44],
        [214, 39, 40],
        [148, 103, 189],
        [140, 86, 75],
        [227, 119, 194],
        [127, 127, 127],
        [188, 189, 34],
        [23, 190, 207],
    ],
    dtype=np.uint8,
)
_CELL_PX = 16
_EMPTY_CANDIDATE = 232  # grey level of a candidate user cell without a user
_GRID_LINE = 200
_SHARED_CELL = 0  # several UAVs in one cell (a collision): black


def _numpy(t: torch.Tensor) -> np.ndarray:
    """A fresh numpy copy of a tensor (never a view of simulator state)."""
    return t.detach().cpu().numpy().copy()


# ---------------------------------------------------------------------- shared with the vector env
def check_options(render_mode: str | None, render_modes: list[str], joint_action: str) -> None:
    """Refuse an unknown render mode or joint-action form, naming the choices.

    Args:
        render_mode: The mode asked for, or None.
        render_modes: The modes the face supports.
        joint_action: The joint-action form asked for (one of ``JOINT_ACTIONS``).

    Raises:
        ConfigError: If either is not one of its choices.
    """
    if render_mode is not None and render_mode not in render_modes:
        raise ConfigError(
            f"render_mode={render_mode!r} is not supported; use one of {render_modes} or None"
        )
    if joint_action not in JOINT_ACTIONS:
        raise ConfigError(
            f"joint_action={joint_action!r} is not a joint-action form: use 'multi_discrete' "
            "(one move per UAV, the default) or 'discrete' (one index over all joint moves)"
        )


def make_spaces(sim: NomaSimulator, joint_action: JointAction) -> tuple[spaces.Space, spaces.Space]:
    """The observation and action spaces of one copy: ``(observation_space, action_space)``.

    Args:
        sim: The simulator.
        joint_action: The joint-action form: ``MultiDiscrete([A] * N)`` or ``Discrete(A^N)``.

    Raises:
        ConfigError: If ``joint_action="discrete"`` and ``A^N`` exceeds
            ``MAX_DISCRETE_JOINT_ACTIONS``.
    """
    n, a = sim.n_uavs, sim.n_actions
    observation = spaces.MultiDiscrete(
        np.tile(np.array([sim.nx, sim.ny], dtype=np.int64), n), dtype=np.int64
    )
    if joint_action == "multi_discrete":
        return observation, spaces.MultiDiscrete(np.full(n, a, dtype=np.int64), dtype=np.int64)
    if a**n > MAX_DISCRETE_JOINT_ACTIONS:
        raise ConfigError(
            f"joint_action='discrete' enumerates A^N = {a}^{n} = {a**n} joint actions, more than "
            f"{MAX_DISCRETE_JOINT_ACTIONS}: use joint_action='multi_discrete' (one move per UAV) "
            "for this scenario"
        )
    return observation, spaces.Discrete(a**n)


def decode_actions(
    action: Any, sim: NomaSimulator, joint_action: JointAction, what: str, batched: bool
) -> torch.Tensor:
    """Check actions by the face's rule and turn them into per-UAV moves ``[B, N]`` int64.

    Args:
        action: ``[N]`` moves (``[B, N]`` batched), or with ``joint_action="discrete"`` one
            joint index (``[B]`` batched); see ``check_actions`` and ``check_joint_actions``.
        sim: The simulator.
        joint_action: The face's joint-action form.
        what: The face and argument, for messages.
        batched: Whether the action holds the batch dimension (vector env) or not (B = 1).

    Raises:
        ActionError: If the action breaks the rule.
    """
    b, n, a = sim.batch_size, sim.n_uavs, sim.n_actions
    if joint_action == "discrete":
        joint = check_joint_actions(action, (b,) if batched else (), n, a, what)
        return split_joint_actions(joint, n, a).reshape(b, n)
    return check_actions(action, (b, n) if batched else (n,), a, what).reshape(b, n)


def mask_of(mask: np.ndarray, joint_action: JointAction) -> np.ndarray:
    """``info["action_mask"]`` of one copy from its ``[N, A]`` int8 per-UAV masks.

    ``[N, A]`` as it is (multi-discrete), or the ``[A^N]`` joint mask (discrete), the outer
    product in the joint numbering (``deepnoma.actions.joint_action_mask``).
    """
    if joint_action != "discrete":
        return mask
    out = mask[0]
    for row in mask[1:]:
        out = (out[:, None] & row[None, :]).reshape(-1)
    return out


def action_mask_of(sim: NomaSimulator, joint_action: JointAction) -> torch.Tensor:
    """The allowed actions of every copy: ``[B, N, A]`` bool, or ``[B, A^N]`` (discrete form).

    Args:
        sim: The simulator.
        joint_action: The joint-action form.
    """
    mask = sim.action_mask()
    return joint_action_mask(mask) if joint_action == "discrete" else mask


def info_arrays(
    sim: NomaSimulator,
    outcome: SlotOutcome | None,
    fresh: torch.Tensor | None,
    joint_action: JointAction,
) -> dict[str, np.ndarray]:
    """The ``info`` entries of every copy, ``[B, ...]`` numpy arrays (fresh copies).

    Args:
        sim: The simulator, after the step or reset.
        outcome: The step's outcome, or None right after a reset of every row.
        fresh: ``[B]`` bool rows that were reset rather than stepped (their entries are those of
            a reset: zero rewards, no users); None for none. Ignored when ``outcome`` is None.
        joint_action: The face's joint-action form (the shape of ``"action_mask"``).

    Returns:
        The keys of ``UavNomaGymEnv``'s info, batched.
    """
    b, n, c = sim.batch_size, sim.n_uavs, sim.user_cells.shape[0]
    if outcome is None:
        per_uav = np.zeros((b, n), dtype=np.float32)
        rate = np.zeros((b, n), dtype=np.float32)
        users = np.zeros((b, c), dtype=bool)
        assoc = np.full((b, c), -1, dtype=np.int64)
        invalid = np.zeros((b, n), dtype=bool)
        collision = _numpy(physics.shared_cells(sim.index).any(-1)).astype(bool)
    else:
        r = outcome.rewards
        per_uav = _numpy(r.per_uav).astype(np.float32)
        rate = _numpy(r.rate).astype(np.float32)
        users = _numpy(outcome.users).astype(bool)
        assoc = _numpy(r.assoc).astype(np.int64)
        invalid = _numpy(outcome.invalid).astype(bool)
        collision = _numpy(r.collision).astype(bool)
        if fresh is not None and bool(fresh.any()):
            rows = _numpy(fresh).astype(bool)
            per_uav[rows] = 0.0
            rate[rows] = 0.0
            users[rows] = False
            assoc[rows] = -1
            invalid[rows] = False
            collision[rows] = _numpy(physics.shared_cells(sim.index[fresh]).any(-1))
    out: dict[str, np.ndarray] = {
        "action_mask": _numpy(action_mask_of(sim, joint_action)).astype(np.int8),
        "per_uav_reward": per_uav,
        "rate": rate,
        "users": users,
        "assoc": assoc,
        "collision": collision,
        "invalid_move": invalid,
        "positions": _numpy(sim.positions()).astype(np.int64),
        "slot": _numpy(sim.slot).astype(np.int64),
    }
    demand = sim.scenario.observation.demand
    if demand != "none":
        # The env's "demand" map [B, Nx, Ny] (see UavNomaEnv), with the users of this info.
        present = torch.as_tensor(users, device=sim.device)
        out["demand"] = _numpy(sim.demand_map(present, demand)).astype(np.float32)
    return out


def render_rgb(
    sim: NomaSimulator, row: int, users: np.ndarray, assoc: np.ndarray, cell_px: int = _CELL_PX
) -> np.ndarray:
    """One copy of the grid as an image, top row ``y = Ny``.

    Every cell is ``cell_px`` pixels square, with grey grid lines. A candidate user cell is light
    grey when it has no user, and when it has one, a light tint of the colour of the UAV that
    serves it. Each UAV is a square of its colour (the ten colours of matplotlib's "tab10", in
    UAV order, repeating); several UAVs in one cell are black.

    Args:
        sim: The simulator.
        row: The copy.
        users: ``[C]`` bool users present this slot.
        assoc: ``[C]`` serving UAV of each candidate cell (-1: none).
        cell_px: Pixels per cell side.

    Returns:
        ``[Ny * cell_px, Nx * cell_px, 3]`` uint8 RGB.
    """
    nx, ny = sim.nx, sim.ny
    cells = np.full((ny, nx, 3), 255, dtype=np.uint8)
    xy = sim.user_cells.cpu().numpy()
    served = (_PALETTE[np.maximum(assoc, 0) % len(_PALETTE)].astype(np.uint16) + 255) // 2
    # Every present user is served (eq. 9 gives each one a UAV), so assoc >= 0 where users.
    colour = np.where(users[:, None], served, _EMPTY_CANDIDATE)
    cells[ny - xy[:, 1], xy[:, 0] - 1] = colour.astype(np.uint8)
    img = cells.repeat(cell_px, axis=0).repeat(cell_px, axis=1)
    img[::cell_px] = _GRID_LINE
    img[:, ::cell_px] = _GRID_LINE
    img[-1] = _GRID_LINE
    img[:, -1] = _GRID_LINE
    here: dict[tuple[int, int], list[int]] = {}
    for i, (x, y) in enumerate(sim.positions()[row].tolist()):
        here.setdefault((x, y), []).append(i)
    m = cell_px // 4
    for (x, y), uavs in here.items():
        top, left = (ny - y) * cell_px, (x - 1) * cell_px
        fill = _SHARED_CELL if len(uavs) > 1 else _PALETTE[uavs[0] % len(_PALETTE)]
        img[top + m : top + cell_px - m, left + m : left + cell_px - m] = fill
    return img


def reset_simulator(
    sim: NomaSimulator, seed: int | None, options: dict[str, Any] | None, what: str
) -> None:
    """The reset shared by the Gymnasium and PettingZoo faces.

    Args:
        sim: The simulator (batch size 1).
        seed: When given, reseed the simulator's generator first (same seed, same episode);
            when None, continue its random stream. The seed rule of every face applies
            (``deepnoma.envs.rules.check_seed``: a whole number in ``0 .. 2^63 - 1``).
        options: Optional ``"start_cells"`` (``[N, 2]`` 1-based cells for this episode only) and
            ``"user_draws"`` (``[T, C]`` bool, for ``NomaSimulator.replay_users``; kept for later
            episodes until replaced; ``None`` returns to sampling). Other keys are ignored.
        what: The face's method, for messages.

    Raises:
        ConfigError: For a seed that breaks the seed rule, or bad start cells.
    """
    seed = check_seed(seed, what)
    options = options or {}
    if seed is not None:
        sim.seed(seed)
    if "user_draws" in options:
        draws = options["user_draws"]
        sim.replay_users(None if draws is None else torch.as_tensor(np.asarray(draws)))
    sim.reset(start_cells=options.get("start_cells"))


@dataclass(frozen=True)
class _Last:
    """What ``render`` shows besides the UAVs: the latest slot's users, association and reward."""

    users: np.ndarray
    assoc: np.ndarray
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
    ``UavNomaEnv``, the PettingZoo ``UavNomaParallelEnv`` and the Gymnasium vector env
    ``UavNomaVectorEnv``.

    ## Action Space
    ``MultiDiscrete([A] * N)`` (``joint_action="multi_discrete"``, the default): one move per
    UAV, ``0`` left (x - 1), ``1`` up (y + 1), ``2`` right (x + 1), ``3`` down (y - 1) and, when
    ``scenario.hover`` is set (``A = 5``), ``4`` hover. With ``joint_action="discrete"``,
    ``Discrete(A^N)``: one joint index ``j = sum_i a_i * A^(N-1-i)`` (UAV 0 the most
    significant digit; the numbering of the joint Q-tables and of the value-iteration oracle,
    ``deepnoma.actions.joint_actions``), for learners that take a single discrete action
    (SB3's DQN); ``A^N`` may be at most ``MAX_DISCRETE_JOINT_ACTIONS``.

    A move off the grid is masked (see ``info["action_mask"]`` and ``action_masks()``); if
    chosen anyway the UAV stays in place and ``info["invalid_move"]`` flags it, or, with
    ``strict=True``, ``step`` raises ``ActionError`` (a ``ValueError``). Actions must be
    integers (floats such as ``2.0`` and bools are refused, as by every face) in range. Sample a
    legal action with ``env.action_space.sample(mask=tuple(info["action_mask"]))``
    (multi-discrete) or ``env.action_space.sample(mask=info["action_mask"])`` (discrete).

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
    ``scenario.episode_length`` steps. Call ``reset`` then: a ``step`` after the episode's last
    slot raises ``EpisodeEndedError`` (a ``RuntimeError``), as on every face
    (``deepnoma.envs.rules.check_not_ended``).

    ## Information
    ``reset`` and ``step`` return an ``info`` dict (fresh arrays every call) with

    * ``"action_mask"`` int8, 1 for the actions allowed at the NEXT step: ``[N, A]`` per UAV
      (multi-discrete) or ``[A^N]`` over joint actions (discrete), the forms Gymnasium's
      ``sample(mask=...)`` takes.
    * ``"per_uav_reward"`` ``[N]`` float32: eq. (20) (zeros after ``reset``).
    * ``"rate"`` ``[N]`` float32: rate of every UAV (zeros after ``reset``).
    * ``"users"`` ``[C]`` bool: users present in the ``C`` candidate cells this slot, in the
      order of ``env.sim.user_cells``.
    * ``"assoc"`` ``[C]`` int64: the UAV serving each candidate cell, -1 where no user.
    * ``"collision"`` bool: two or more UAVs share a cell.
    * ``"invalid_move"`` ``[N]`` bool: the UAV chose a masked move and stayed in place.
    * ``"positions"`` ``[N, 2]`` int64: 1-based ``(x, y)`` cells.
    * ``"slot"`` int: steps taken in the episode.
    * ``"demand"`` ``[Nx, Ny]`` float32, only when ``scenario.observation.demand`` is not
      ``none``: the demand map of ``UavNomaEnv`` (the slot's users, or the presence probability
      of the coming slot). It stays out of the observation, which keeps its form.

    ## Arguments
    * ``scenario``: A ``ScenarioConfig`` or a preset name from ``configs/`` (default
      ``"paper_2uav"``).
    * ``render_mode``: None, ``"ansi"`` (a text grid from ``render``) or ``"rgb_array"`` (an
      image, see ``render_rgb``).
    * ``strict``: Raise ``ValueError`` on a masked move instead of leaving the UAV in place.
    * ``start_cells``: ``[N, 2]`` fixed 1-based start cells overriding ``scenario.start``.
    * ``joint_action``: ``"multi_discrete"`` (default) or ``"discrete"``, see Action Space.

    ``reset(seed=...)`` reseeds the simulator's own generator, so equal seeds give equal
    episodes; without a seed the simulator continues its stream, which starts from seed 0
    (as for ``UavNomaEnv(seed=None)``). A seed is a whole number in ``0 .. 2^63 - 1``: a
    bool, float, string or negative seed is refused (``ConfigError``), on every face.
    ``reset`` options: ``"start_cells"`` (this episode only; integers, a float is refused)
    and ``"user_draws"`` (``[T, C]`` bool from ``deepnoma.envs.draw_user_sequence``,
    replayed from slot 0 of every episode until replaced; ``None`` returns to sampling).

    ## Vector Version
    ``gymnasium.make_vec("deepnoma/UavNoma-v0", num_envs=B, vectorization_mode=
    "vector_entry_point", ...)`` makes ``UavNomaVectorEnv``: the B copies in one batched
    simulator, with the arguments above.

    ## Version History
    * v0: Initial version.
    """

    metadata = {"render_modes": ["ansi", "rgb_array"], "render_fps": 4}  # noqa: RUF012

    def __init__(
        self,
        scenario: ScenarioConfig | str = "paper_2uav",
        render_mode: str | None = None,
        strict: bool = False,
        start_cells: Any = None,
        joint_action: JointAction = "multi_discrete",
    ) -> None:
        check_options(render_mode, self.metadata["render_modes"], joint_action)
        scenario = resolve_scenario(scenario)
        self.scenario = scenario
        self.render_mode = render_mode
        self.joint_action: JointAction = joint_action
        # One copy's own per-copy stream, so that the compiled step (OneCopy) can draw it.
        self.sim = NomaSimulator(
            scenario, batch_size=1, strict=strict, start_cells=start_cells, seeding="per_copy"
        )
        self._fast = OneCopy(self.sim) if not OneCopy.problems(self.sim) else None
        self._strict = strict
        self.observation_space, self.action_space = make_spaces(self.sim, joint_action)
        # A spec that rebuilds this very env (``gymnasium.make`` replaces it with its own).
        self.spec = EnvSpec(
            id=ENV_ID,
            entry_point=ENTRY_POINT,
            vector_entry_point=VECTOR_ENTRY_POINT,
            kwargs={
                "scenario": scenario,
                "strict": strict,
                "start_cells": start_cells,
                "joint_action": joint_action,
            },
        )
        self._last = self._fresh_last()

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

        Raises:
            ConfigError: For a seed that is not a whole number in ``0 .. 2^63 - 1``.
        """
        seed = check_seed(seed, "UavNomaGymEnv.reset")
        super().reset(seed=seed)
        fast = self._fast
        if fast is not None and not options and self.sim.replay is None:
            if seed is not None:
                self.sim.seed(seed)
            return self._fast_reset(fast)
        reset_simulator(self.sim, seed, options, "UavNomaGymEnv.reset")
        self._last = self._fresh_last()
        return self._observation(), self._info(None)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Move every UAV one cell and score the slot.

        Args:
            action: ``[N]`` integer moves in ``0..A-1`` (array, list, tuple or tensor), or with
                ``joint_action="discrete"`` one integer joint action in ``0..A^N-1``.

        Returns:
            ``(observation, reward, terminated, truncated, info)``; reward is eq. (7).

        Raises:
            ActionError: A ``ValueError``: if the action is not integers, not of the action
                space's shape or out of range (``check_actions``, ``check_joint_actions``), or,
                in strict mode, if a UAV chooses a masked move (the message names the UAV).
                Nothing moves.
            EpisodeEndedError: A ``RuntimeError``: if the episode has ended (``truncated``)
                and ``reset`` was not called.
        """
        sim = self.sim
        check_not_ended(sim, "UavNomaGymEnv.step", "call reset()")
        fast = self._fast
        if fast is not None and sim.replay is None:
            if self.joint_action == "multi_discrete" and not isinstance(action, torch.Tensor):
                moves = check_actions_numpy(action, (sim.n_uavs,), sim.n_actions, _WHAT)
            else:
                moves = decode_actions(action, sim, self.joint_action, _WHAT, False)[0].numpy()
            return self._fast_step(fast, moves)
        joint = decode_actions(action, sim, self.joint_action, _WHAT, batched=False)
        outcome = sim.step(joint, _WHAT)
        reward = float(outcome.rewards.central[0])
        self._last = _Last(
            _numpy(outcome.users[0]), _numpy(outcome.rewards.assoc[0]).astype(np.int64), reward
        )
        truncated = bool(outcome.truncated[0])
        return self._observation(), reward, False, truncated, self._info(outcome)

    def _fast_step(
        self, fast: OneCopy, moves: np.ndarray
    ) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """``step`` through the compiled slot: the same values as the simulator's step."""
        central, _, collision, truncated = fast.step(moves, self._strict, _WHAT)
        observation, info = self._fast_observation(fast, collision)
        self._last = _Last(fast.buffers.users.copy(), fast.buffers.assoc.copy(), central)
        return observation, central, False, truncated, info

    def _fast_reset(self, fast: OneCopy) -> tuple[np.ndarray, dict[str, Any]]:
        """``reset`` through the compiled reset: the observation and ``info`` of ``_info(None)``."""
        collision = fast.reset()
        self._last = self._fresh_last()
        return self._fast_observation(fast, collision)

    def _fast_observation(
        self, fast: OneCopy, collision: bool
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """The observation and ``info`` of ``_info``, from ``OneCopy``'s buffers.

        Every array handed out is a new one: the buffers are overwritten by the next slot.
        """
        out = fast.buffers
        positions = out.positions.copy()
        info: dict[str, Any] = {
            "action_mask": mask_of(out.masks.copy(), self.joint_action),
            "per_uav_reward": out.per_uav.copy(),
            "rate": out.rate.copy(),
            "users": out.users.copy(),
            "assoc": out.assoc.copy(),
            "collision": collision,
            "invalid_move": out.invalid.copy(),
            "positions": positions,
            "slot": int(self.sim.host_state()[3][0]),
        }
        return (positions - 1).reshape(-1), info

    def render(self) -> str | np.ndarray | None:
        """The grid, top row ``y = Ny``: text (``"ansi"``) or an image (``"rgb_array"``).

        Text: ``0``-``9``, ``a``-``z``: the UAV of that index (``#`` beyond 36); ``X``: several
        UAVs; ``@``: a user present this slot; ``o``: a candidate user cell without a user;
        ``.``: other cells, below a line with the slot and the latest reward.

        Image: ``[Ny * 16, Nx * 16, 3]`` uint8 RGB, each UAV a square of its colour over the
        users tinted with the colour of the UAV serving them (see ``render_rgb``).

        Without a render mode it warns and returns None.
        """
        if self.render_mode is None:
            gymnasium.logger.warn(
                "render() called without a render_mode; create the env with "
                'render_mode="ansi" (a text grid) or "rgb_array" (an image).'
            )
            return None
        if self.render_mode == "rgb_array":
            return render_rgb(self.sim, 0, self._last.users, self._last.assoc)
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
    def action_masks(self) -> np.ndarray:
        """The actions allowed at the next step, flat, as sb3-contrib's ``MaskablePPO`` reads them.

        Returns:
            bool: ``[A^N]`` over joint actions (``joint_action="discrete"``), or ``[N * A]``, the
            per-UAV masks concatenated in UAV order (multi-discrete), True where allowed.
        """
        return _numpy(action_mask_of(self.sim, self.joint_action)[0]).reshape(-1).astype(bool)

    def replay_users(self, draws: Any) -> None:
        """Evaluation mode with common random numbers; see ``NomaSimulator.replay_users``.

        Args:
            draws: ``[T, C]`` bool user draws, or None to return to sampling.
        """
        self.sim.replay_users(None if draws is None else torch.as_tensor(np.asarray(draws)))

    def _fresh_last(self) -> _Last:
        c = self.sim.user_cells.shape[0]
        return _Last(np.zeros(c, dtype=bool), np.full(c, -1, dtype=np.int64), None)

    def _observation(self) -> np.ndarray:
        return _numpy(self.sim.positions()[0] - 1).reshape(-1).astype(np.int64)

    def _info(self, outcome: SlotOutcome | None) -> dict[str, Any]:
        info: dict[str, Any] = {
            k: v[0] for k, v in info_arrays(self.sim, outcome, None, self.joint_action).items()
        }
        info["collision"] = bool(info["collision"])
        info["slot"] = int(info["slot"])
        return info
