"""``UavNomaEnv``: the batched simulator as a TorchRL ``EnvBase`` (multi-agent key convention)."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any, Literal, cast

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase, is_non_tensor
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from deepnoma.actions import check_actions
from deepnoma.config import ScenarioConfig
from deepnoma.envs.one_copy import OneCopy
from deepnoma.envs.rules import check_not_ended, check_seed
from deepnoma.envs.simulator import NomaSimulator, Seeding, SlotOutcome, resolve_scenario

__all__ = ["DEMAND_KEY", "FULL_KEYS", "LEAN_KEYS", "UavNomaEnv", "resolve_keys"]

_ACTION = ("agents", "action")
_WHAT = "UavNomaEnv.step: ('agents', 'action')"
_RESET_HOW = (
    'reset them (reset(), or a "_reset" mask) or step with step_and_maybe_reset, as '
    "collectors and rollout do,"
)

_OBSERVATION = ("agents", "observation")
_MASK = ("agents", "action_mask")
_CELL = ("agents", "info", "cell_index")
_POSITION = ("agents", "info", "position")
_RATE = ("agents", "info", "rate")
_INVALID = ("agents", "info", "invalid_move")
DEMAND_KEY = ("demand",)
"""The demand map's key, emitted when ``scenario.observation.demand`` is not ``none``."""

FULL_KEYS: tuple[tuple[str, ...], ...] = (
    _OBSERVATION,
    _MASK,
    _CELL,
    _POSITION,
    _RATE,
    _INVALID,
    ("state",),
    ("users",),
    ("assoc",),
    ("sum_rate",),
    ("collision",),
    ("slot",),
    ("joint_index",),
    ("demand",),
)
"""Every observation key ``UavNomaEnv`` can emit (``joint_index`` only where it fits int64,
``demand`` only when ``scenario.observation.demand`` is not ``none``)."""

LEAN_KEYS: tuple[tuple[str, ...], ...] = (
    _OBSERVATION,
    _MASK,
    _CELL,
    ("state",),
    ("sum_rate",),
    ("collision",),
    ("joint_index",),
)
"""The observation keys some learner or the trainer reads (``keys="lean"``).

The learners read ``observation``, ``action_mask``, ``cell_index``, ``state`` and
``joint_index``; the training loop logs ``sum_rate`` and ``collision``. ``position`` (derived
from ``cell_index``), ``rate``, ``invalid_move``, ``users``, ``assoc`` and ``slot`` stay out.
When the scenario enables the demand map (``scenario.observation.demand``), ``keys="lean"``
adds ``demand`` (``DEMAND_KEY``).
"""

KeySet = Literal["full", "lean"] | Iterable[NestedKey]

_Producer = Callable[[SlotOutcome | None, torch.Tensor | None], torch.Tensor]


def _as_tuple(key: NestedKey) -> tuple[str, ...]:
    # NestedKey admits tuples of tuples; this env's keys are flat tuples of names (resolve_keys
    # refuses any other).
    return (key,) if isinstance(key, str) else cast("tuple[str, ...]", tuple(key))


def resolve_keys(keys: KeySet) -> tuple[tuple[str, ...], ...]:
    """The observation keys of a ``UavNomaEnv(keys=...)`` choice, in ``FULL_KEYS`` order.

    Args:
        keys: ``"full"`` (``FULL_KEYS``), ``"lean"`` (``LEAN_KEYS``) or an iterable of keys out
            of ``FULL_KEYS`` (strings or tuples). ``("agents", "action_mask")`` is always
            included: every policy reads it.

    Returns:
        The chosen keys as tuples, ordered as in ``FULL_KEYS``.

    Raises:
        ValueError: If ``keys`` is another string or names a key the env does not have.
    """
    if isinstance(keys, str):
        if keys == "full":
            return FULL_KEYS
        if keys == "lean":
            return LEAN_KEYS
        raise ValueError(f"keys={keys!r}: use 'full', 'lean' or a list of keys out of FULL_KEYS")
    chosen = {_as_tuple(k) for k in keys}
    unknown = chosen.difference(FULL_KEYS)
    if unknown:
        names = ", ".join(repr(k) for k in sorted(unknown))
        raise ValueError(f"UavNomaEnv has no observation key {names}; its keys are {FULL_KEYS}")
    chosen.add(_MASK)
    return tuple(k for k in FULL_KEYS if k in chosen)


_Drop = dict[str, Any]
"""A key tree: ``{name: None}`` drops an entry, ``{name: {...}}`` drops inside a sub-group."""


def _drop_tree(keys: Iterable[NestedKey]) -> _Drop:
    """The tree of ``keys`` (``("agents", "reward")`` gives ``{"agents": {"reward": None}}``)."""
    tree: _Drop = {}
    for key in keys:
        key = _as_tuple(key)
        level = tree
        for name in key[:-1]:
            level = level.setdefault(name, {})
        level[key[-1]] = None
    return tree


def _carry_over(
    root: TensorDictBase | None, nxt: TensorDictBase | None, drop_root: _Drop, drop_next: _Drop
) -> TensorDictBase:
    """The union of ``root`` and ``nxt`` (``nxt`` wins) without their ``drop_*`` trees.

    Sub-tensordicts merge level by level and keep their own batch sizes: ``step_mdp``'s
    result for a slot that ends no episode, when ``drop_root`` holds ``"next"``, the rewards
    and the done flags and ``drop_next`` the rewards.
    """
    base = nxt if nxt is not None else root
    assert base is not None
    entries: dict[str, Any] = {}
    groups: dict[str, list[TensorDictBase | None]] = {}
    for side, (source, drop) in enumerate(((root, drop_root), (nxt, drop_next))):
        if source is None:
            continue
        for name, value in source.items():
            rule = drop.get(name, False)
            if rule is None:
                continue
            if isinstance(value, TensorDictBase) and not is_non_tensor(value):
                groups.setdefault(name, [None, None])[side] = value
            else:
                entries[name] = value
    for name, (from_root, from_next) in groups.items():
        entries[name] = _carry_over(
            from_root, from_next, drop_root.get(name) or {}, drop_next.get(name) or {}
        )
    return _built(entries, base.batch_size, base.device)


def _built(
    entries: dict[str, Any], batch_size: torch.Size, device: torch.device | None
) -> TensorDict:
    """A TensorDict of entries the env made to its specs, without TensorDict's entry checks.

    The entries are tensors and TensorDicts of ``batch_size`` (leading dims) on ``device``.
    """
    # _new_unsafe types its source dict[NestedKey, ...], invariant in the key: a dict[str, ...]
    # is one.
    return TensorDict._new_unsafe(
        entries,  # type: ignore[arg-type]
        batch_size=batch_size,
        device=device,
        nested=False,
    )


class UavNomaEnv(EnvBase):
    """Multi-UAV uplink NOMA grid world, ``B`` copies stepped together.

    ## Description
    N UAVs fly over an ``Nx x Ny`` grid at a fixed altitude. Every slot each UAV moves one cell
    (left, up, right, down; optionally hover), users appear in the candidate cells at random,
    join the UAV of highest gain (eq. 9), and the team is rewarded with the sum-rate (eq. 7).

    ## Keys (batch size ``[B]``; ``N`` UAVs, ``A`` actions, ``C`` candidate user cells)
    * ``("agents", "action")`` ``[B, N]`` integers (any integer dtype) in ``0..A-1``. A float,
      bool or complex tensor, another shape or a value out of range raises ``ActionError``
      (the rule of every face, ``deepnoma.actions.check_actions``); a masked move is
      legal and leaves the UAV in place (or raises with ``strict=True``).
    * ``("agents", "observation")`` ``[B, N, 2 + 3N]`` own position, all positions, one-hot id:
      the one per-agent key a model should read.
    * ``("agents", "action_mask")`` ``[B, N, A]`` bool, False for moves off the grid.
    * ``("agents", "info", ...)``: per-UAV extras, kept in an ``info`` sub-group as TorchRL's
      VMAS and PettingZoo wrappers do, so that multi-agent consumers that feed every other key
      of the ``"agents"`` group to their models (BenchMARL, TorchRL's multi-agent examples) see
      ``observation`` alone:

      * ``("agents", "info", "cell_index")`` ``[B, N]`` int64 0-based flat cell (paper state
        number - 1).
      * ``("agents", "info", "position")`` ``[B, N, 2]`` int64 1-based ``(x, y)``.
      * ``("agents", "info", "rate")`` ``[B, N]`` per-UAV rate.
      * ``("agents", "info", "invalid_move")`` ``[B, N]`` bool, True where a masked move was
        chosen (the UAV stayed in place).
    * ``("agents", "reward")`` ``[B, N, 1]`` eq. (20); ``reward`` ``[B, 1]`` eq. (7).
    * ``state`` ``[B, 2N]`` normalized positions, for centralized and mixing learners.
    * ``joint_index`` ``[B]`` int64 joint tabular state (only when ``(Nx*Ny)^N`` fits int64).
    * ``users`` ``[B, C]`` bool drawn users, ``assoc`` ``[B, C]`` int8 serving UAV (-1: none),
      ``sum_rate`` ``[B]`` sum of rates even under collision, ``collision`` ``[B]`` bool,
      ``slot`` ``[B]`` int64 slots elapsed in the episode.
    * ``demand`` ``[B, Nx, Ny]`` float32, ``[b, x-1, y-1]`` for cell (x, y), only when
      ``scenario.observation.demand`` is ``"presence"`` (the users of the slot just played, 0/1;
      zeros after a reset) or ``"probability"`` (the presence probability of the coming slot).
    * ``done`` / ``terminated`` / ``truncated`` ``[B, 1]``: the task is continuing, so an
      episode ends by truncation at ``episode_length`` and never by termination.

    ## Key sets
    ``keys="full"`` (the default) emits every key above. ``keys="lean"`` emits ``LEAN_KEYS``,
    the keys a learner or the training loop reads (``observation``, ``action_mask``,
    ``cell_index``, ``state``, ``joint_index``, ``sum_rate``, ``collision``, and ``demand`` when
    the scenario enables it), besides rewards and done flags: fewer keys for a collector to
    stack and copy. An iterable of keys out of
    ``FULL_KEYS`` picks any other set (e.g. the lean set plus ``"users"``). Every key that is
    emitted holds the same values whatever the set, and the random streams do not depend on
    it; the specs list the emitted keys only.

    ## Starting state
    Random distinct cells (``scenario.start = None``) or the given cells.

    ## Episode end
    A copy's episode ends (``done``) after ``episode_length`` slots, and the copy must start a
    new one before it steps again: ``step_and_maybe_reset`` (what TorchRL's collectors and
    ``rollout`` call) resets the ended copies after the step that ends them; ``reset()``
    resets every copy, or those of a ``"_reset"`` mask. ``step`` on a copy whose episode has
    ended raises ``EpisodeEndedError``, the rule of every face
    (``deepnoma.envs.rules.check_not_ended``). A batch whose copies all end together, as in
    training, costs the check no device read.

    ## Seeding
    ``seeding="shared"`` (the default): the B copies draw users and random starts from one
    stream in turn, so a copy's draws depend on B: reproducibility is per ``(seed, B)``, and
    row 0 of a B = 8 env is not a B = 1 env with the same seed. ``seeding="per_copy"``: each
    copy has its own counter-based stream, and copy b equals a B = 1 env seeded
    ``env.sim.copy_seeds[b]`` (copy 0: the seed itself) bit for bit, whatever B. Both are saved
    by ``state_dict``. See ``NomaSimulator``. One copy (B = 1) with ``seeding="per_copy"``
    steps through the compiled slot of the Gymnasium and PettingZoo faces
    (``deepnoma.envs.one_copy``), the same TensorDicts bit for bit, where the scenario allows
    it (``OneCopy.problems``). A seed (``seed=``, ``set_seed``) is a whole
    number in ``0 .. 2^63 - 1``; a bool, float, string or negative seed is refused
    (``ConfigError``), as on every face.

    ## Arguments
    scenario: A ``ScenarioConfig`` or a preset name. batch_size: B. device: torch device.
    seed: Seed of the env's own random state. strict: Raise on a masked move. start_cells:
    Fixed start cells overriding the scenario's. dtype: Floating dtype of rewards and gains.
    seeding: ``"shared"`` or ``"per_copy"`` (see Seeding). keys: ``"full"``, ``"lean"`` or an
    iterable of keys (see Key sets).

    ## References
    The paper, sections II and III; TorchRL multi-agent conventions (VMAS, BenchMARL).
    """

    _batch_locked = True

    def __init__(
        self,
        scenario: ScenarioConfig | str = "paper_2uav",
        batch_size: int = 1,
        device: torch.device | str = "cpu",
        seed: int | None = None,
        strict: bool = False,
        start_cells: Any = None,
        dtype: torch.dtype = torch.float32,
        seeding: Seeding = "shared",
        keys: KeySet = "full",
    ) -> None:
        seed = check_seed(seed, "UavNomaEnv(seed=...)")
        scenario = resolve_scenario(scenario)
        super().__init__(device=device, batch_size=torch.Size([batch_size]))
        self.scenario = scenario
        self.sim = NomaSimulator(
            scenario, batch_size, self.device, dtype, seed, strict, start_cells, seeding
        )
        # One copy with its own per-copy stream steps through the compiled slot (OneCopy), as
        # the Gymnasium and PettingZoo faces do: the same values, without torch's per-op cost.
        self._one_copy = OneCopy(self.sim) if not OneCopy.problems(self.sim) else None
        chosen = resolve_keys(keys)
        if not self.sim.joint_fits:
            chosen = tuple(k for k in chosen if k != ("joint_index",))
        self.demand = scenario.observation.demand
        if self.demand == "none":
            chosen = tuple(k for k in chosen if k != DEMAND_KEY)
        elif keys == "lean":
            chosen = (*chosen, DEMAND_KEY)  # a learner of this scenario reads it
        self.key_set: tuple[tuple[str, ...], ...] = chosen
        """The observation keys this env emits, as tuples in ``FULL_KEYS`` order."""
        self._resume_pending = False
        self._make_specs(dtype)
        self._make_producers()
        # What step_mdp leaves behind: of the root "next", the rewards, the done flags and
        # _reset; of "next", the rewards (see step_and_maybe_reset).
        rewards = list(self.reward_keys)
        self._carry_drop = (
            _drop_tree(["next", *rewards, *self.done_keys, *self.reset_keys]),
            _drop_tree(rewards),
        )

    # ------------------------------------------------------------------ specs
    def _make_specs(self, dtype: torch.dtype) -> None:
        sim, dev = self.sim, self.device
        b, n, a, c = sim.batch_size, sim.n_uavs, sim.n_actions, sim.user_cells.shape[0]
        bn = (b, n)

        def flag(shape: tuple[int, ...]) -> Categorical:
            return Categorical(2, shape=shape, dtype=torch.bool, device=dev)

        info = Composite(
            cell_index=Categorical(sim.n_cells, shape=bn, dtype=torch.long, device=dev),
            position=Bounded(
                low=torch.ones(*bn, 2, dtype=torch.long, device=dev),
                high=torch.tensor([sim.nx, sim.ny], device=dev).expand(*bn, 2).clone(),
                shape=(*bn, 2),
                dtype=torch.long,
                device=dev,
            ),
            rate=Unbounded(shape=bn, dtype=dtype, device=dev),
            invalid_move=flag(bn),
            shape=bn,
            device=dev,
        )
        agents = Composite(
            observation=Bounded(
                0.0, 1.0, shape=(*bn, sim.observation_dim), dtype=torch.float32, device=dev
            ),
            action_mask=Binary(n=a, shape=(*bn, a), dtype=torch.bool, device=dev),
            info=info,
            shape=bn,
            device=dev,
        )
        obs = Composite(
            agents=agents,
            state=Bounded(0.0, 1.0, shape=(b, 2 * n), dtype=torch.float32, device=dev),
            users=flag((b, c)),
            assoc=Bounded(-1, n - 1, shape=(b, c), dtype=torch.int8, device=dev),
            sum_rate=Unbounded(shape=(b,), dtype=dtype, device=dev),
            collision=flag((b,)),
            slot=Bounded(0, sim.episode_length, shape=(b,), dtype=torch.long, device=dev),
            shape=(b,),
            device=dev,
        )
        if sim.joint_fits:
            obs["joint_index"] = Categorical(
                sim.n_cells**n, shape=(b,), dtype=torch.long, device=dev
            )
        if self.demand != "none":
            obs["demand"] = Bounded(
                0.0, 1.0, shape=(b, sim.nx, sim.ny), dtype=torch.float32, device=dev
            )
        emitted = set(self.key_set)
        for key in FULL_KEYS:
            if key not in emitted and key in obs.keys(True, True):
                del obs[key]
        if not any(k[:2] == ("agents", "info") for k in emitted):
            del obs["agents", "info"]
        self.observation_spec = obs
        self.action_spec = Composite(
            agents=Composite(
                action=Categorical(a, shape=bn, dtype=torch.long, device=dev), shape=bn, device=dev
            ),
            shape=(b,),
            device=dev,
        )
        self.reward_spec = Composite(
            reward=Unbounded(shape=(b, 1), dtype=dtype, device=dev),
            agents=Composite(
                reward=Unbounded(shape=(*bn, 1), dtype=dtype, device=dev), shape=bn, device=dev
            ),
            shape=(b,),
            device=dev,
        )
        self.done_spec = Composite(
            done=flag((b, 1)),
            terminated=flag((b, 1)),
            truncated=flag((b, 1)),
            shape=(b,),
            device=dev,
        )

    # ------------------------------------------------------------------ EnvBase hooks
    def _make_producers(self) -> None:
        """For each emitted key, the function computing it from a slot's outcome (None: reset).

        Built once, so a step runs only the producers of its key set.
        """
        sim, dev = self.sim, self.device
        b, n, c = sim.batch_size, sim.n_uavs, sim.user_cells.shape[0]

        def zeros(*shape: int, dtype: torch.dtype) -> torch.Tensor:
            return torch.zeros(*shape, dtype=dtype, device=dev)

        def observations(o: SlotOutcome | None, obs: torch.Tensor | None) -> torch.Tensor:
            assert obs is not None  # made whenever they are emitted (_needs_observations)
            return obs

        # The compiled one-copy step moves the simulator's cells and slots in place, so what
        # is handed out of them is a copy (a collector keeps earlier steps' outputs).
        live = (lambda t: t.clone()) if self._one_copy is not None else (lambda t: t)

        # Each producer takes the outcome (None after a reset) and the agents' observations
        # (made once per call when they are emitted; the state is then read off them).
        table: dict[tuple[str, ...], _Producer] = {
            _OBSERVATION: observations,
            _MASK: lambda o, obs: sim.action_mask(),
            _CELL: lambda o, obs: live(sim.index),
            _POSITION: lambda o, obs: sim.positions(),
            _RATE: lambda o, obs: zeros(b, n, dtype=sim.dtype) if o is None else o.rewards.rate,
            _INVALID: lambda o, obs: zeros(b, n, dtype=torch.bool) if o is None else o.invalid,
            ("state",): lambda o, obs: sim.global_state() if obs is None else sim.state_of(obs),
            ("users",): lambda o, obs: zeros(b, c, dtype=torch.bool) if o is None else o.users,
            ("assoc",): lambda o, obs: (
                torch.full((b, c), -1, dtype=torch.int8, device=dev)
                if o is None
                else o.rewards.assoc
            ),
            # The sum of the zero rates of a reset, as the full set always gave.
            ("sum_rate",): lambda o, obs: (
                zeros(b, n, dtype=sim.dtype).sum(-1) if o is None else o.rewards.sum_rate
            ),
            ("collision",): lambda o, obs: (
                zeros(b, dtype=torch.bool) if o is None else o.rewards.collision
            ),
            ("slot",): lambda o, obs: live(sim.slot),
            ("joint_index",): lambda o, obs: sim.joint_index(),
            ("demand",): lambda o, obs: sim.demand_map(None if o is None else o.users, self.demand),
        }
        self._producers = {
            group: [(k[-1], table[k]) for k in self.key_set if k[:-1] == group]
            for group in (("agents", "info"), ("agents",), ())
        }
        self._needs_observations = _OBSERVATION in self.key_set

    def _observation(
        self,
        outcome: SlotOutcome | None,
        extra: dict[str, torch.Tensor],
        agent_reward: torch.Tensor | None = None,
    ) -> TensorDict:
        """The emitted keys after ``outcome`` (after a reset when None), ``extra`` at the root.

        Args:
            outcome: The slot just played, or None after a reset.
            extra: Root entries to add (rewards, done flags), ``[B, ...]``.
            agent_reward: ``[B, N, 1]`` ``("agents", "reward")``, or None.

        Returns:
            A ``[B]`` TensorDict.
        """
        sim, dev, make = self.sim, self.device, self._producers
        bn = torch.Size((sim.batch_size, sim.n_uavs))
        obs = sim.agent_observations() if self._needs_observations else None
        agents: dict[str, Any] = {name: f(outcome, obs) for name, f in make[("agents",)]}
        if make[("agents", "info")]:
            info = {name: f(outcome, obs) for name, f in make[("agents", "info")]}
            agents["info"] = _built(info, bn, dev)
        if agent_reward is not None:
            agents["reward"] = agent_reward
        out: dict[str, Any] = {"agents": _built(agents, bn, dev)}
        out.update((name, f(outcome, obs)) for name, f in make[()])
        out.update(extra)
        return _built(out, bn[:1], dev)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        rows = None
        if tensordict is not None and "_reset" in tensordict.keys():
            rows = tensordict.get("_reset").reshape(self.sim.batch_size)
        if self._resume_pending and rows is None:
            # The first full reset after a restore continues the restored episodes, so that a
            # collector built around a restored env picks up exactly where the saved one was.
            self._resume_pending = False
        else:
            self.sim.reset(rows)
        false = torch.zeros(self.sim.batch_size, 1, dtype=torch.bool, device=self.device)
        return self._observation(
            None, {"done": false, "terminated": false.clone(), "truncated": false.clone()}
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        check_not_ended(self.sim, "UavNomaEnv.step", _RESET_HOW)
        sim, fast = self.sim, self._one_copy
        if fast is not None and sim.replay is None:
            moves = check_actions(tensordict.get(_ACTION), (1, sim.n_uavs), sim.n_actions, _WHAT)
            outcome = fast.slot_outcome(*fast.step(moves[0].numpy(), sim.strict, _WHAT))
        else:
            outcome = sim.step(tensordict.get(_ACTION), _WHAT)
        trunc = outcome.truncated.unsqueeze(-1)
        # One TensorDict build for observations, rewards and flags together.
        return self._observation(
            outcome,
            {
                "reward": outcome.rewards.central.unsqueeze(-1),
                "done": trunc,
                "terminated": torch.zeros_like(trunc),
                "truncated": trunc.clone(),
            },
            outcome.rewards.per_uav.unsqueeze(-1),
        )

    def step_and_maybe_reset(
        self, tensordict: TensorDictBase
    ) -> tuple[TensorDictBase, TensorDictBase]:
        """``EnvBase.step_and_maybe_reset`` with one TensorDict build per slot.

        Returns what TorchRL's generic path returns, key for key and bit for bit (tested
        against it): ``tensordict`` with ``"next"`` set, and the root of the coming step
        (``step_mdp``: the root's entries but rewards, done flags and ``"next"``, overlaid with
        ``"next"``'s observations and done flags). The generic path's shape and spec checks
        guard against envs whose ``_step`` may emit anything; this env's outputs are built to
        its specs, so a slot costs the simulator step and one dict merge. Slots that end an
        episode, inputs carrying ``"_step"`` or ``"next"``, another device, and envs with
        TorchRL step hooks or compilation take the generic path.
        """
        if not self._lean_step_applies(tensordict):
            return super().step_and_maybe_reset(tensordict)
        nxt = self._step(tensordict)
        tensordict.set("next", nxt)
        if nxt.get("done").any():  # the host read TorchRL's maybe_reset makes too
            return tensordict, self.maybe_reset(self._step_mdp(tensordict))
        return tensordict, _carry_over(tensordict, nxt, *self._carry_drop)

    def _lean_step_applies(self, tensordict: TensorDictBase) -> bool:
        """Whether ``step_and_maybe_reset`` may skip TorchRL's generic bookkeeping."""
        return (
            tensordict.device == self.device
            and "_step" not in tensordict.keys()
            and "next" not in tensordict.keys()
            and self._post_step_mdp_hooks is None
            and not self.run_type_checks
            and not self.__dict__.get("_torchrl_native_autoreset", False)
            and self.__dict__.get("_compiled_step_and_maybe_reset") is None
        )

    def _set_seed(self, seed: int | None) -> None:
        seed = check_seed(seed, "UavNomaEnv.set_seed")
        self.sim.seed(0 if seed is None else seed)

    # ------------------------------------------------------------------ extras
    def observe(self, index: torch.Tensor) -> TensorDictBase:
        """Place the UAVs at chosen cells and return the observation a policy would see there.

        For scoring a policy on states of one's choosing (e.g. every joint state, for the
        value-iteration oracle): the copies move to ``index`` at slot 0, as after a reset.

        Args:
            index: ``[B, N]`` 0-based flat cells (``grid.index_of_cell``); UAVs may share one.

        Returns:
            A ``[B]`` TensorDict with the observation keys of ``reset()`` (``key_set``).
        """
        sim = self.sim
        index = torch.as_tensor(index, dtype=torch.long, device=self.device)
        if index.shape != (sim.batch_size, sim.n_uavs):
            raise ValueError(
                f"index must be [{sim.batch_size}, {sim.n_uavs}], got {list(index.shape)}"
            )
        if ((index < 0) | (index >= sim.n_cells)).any():
            raise ValueError(f"cells must be in 0..{sim.n_cells - 1}")
        sim.index = index.clone()
        sim.slot = torch.zeros_like(sim.slot)
        return self._observation(None, {})

    def replay_users(
        self, draws: torch.Tensor | None, probability: torch.Tensor | None = None
    ) -> None:
        """Evaluation mode with common random numbers; see ``NomaSimulator.replay_users``."""
        self.sim.replay_users(draws, probability)

    def get_extra_state(self) -> dict[str, Any]:
        """The simulator state, so that ``env.state_dict()`` checkpoints the env fully."""
        return self.sim.get_state()

    def set_extra_state(self, state: dict[str, Any]) -> None:
        """Restore the simulator state saved by ``get_extra_state``.

        The next full ``reset()`` then returns the restored state instead of starting new
        episodes (a collector calls one when it is rebuilt or reset).
        """
        self.sim.set_state(state)
        self._resume_pending = True
