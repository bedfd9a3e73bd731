"""The tabular learners' compiled sequential loops, as the trainer sees them.

``CompiledQLoop`` has ``SequentialLoop``'s interface (``deepnoma.training.sequential``): it
yields ``[K, T]`` batches of the keys the trainer's bookkeeping reads and leaves each member's
metrics in ``metrics``, while the learner's tables, counters and exploration streams and the
env's cells, slots and streams move on in place. ``compiled_loop_problems`` says why a
learner or scenario has no compiled loop (it then trains through the torch loop).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from deepnoma.agents.tabular_ops import apply_sequentially
from deepnoma.schedules import epsilon_at

__all__ = ["CompiledQLoop", "compiled_loop_problems", "keep_factors", "kernel_of"]

# The vectorized code of torch's elementwise functions starts at 8 float64 entries on AVX2
# (2 vectors of 4): below it, one copy's N entries go through the scalar functions the
# compiled code calls. The rates' sum is left to right up to 4 UAVs whatever the CPU.
_MAX_UAVS = 4


def keep_factors(alpha: float, n: int) -> np.ndarray:
    """``apply_sequentially``'s kept fraction of each of ``n`` distinct entries, constant step.

    Computed by ``apply_sequentially`` itself (a table of ones, targets of zero), so that the
    compiled update multiplies by exactly the factors torch does, vectorized or not.

    Returns:
        ``[n]`` float64.
    """
    table = torch.ones(n, dtype=torch.float64)
    apply_sequentially(table, torch.arange(n), torch.zeros(n, dtype=torch.float64), alpha)
    return table.numpy().copy()


def kernel_of(agent: Any) -> str | None:
    """Which compiled loop is ``agent``'s rule: "central", "decentral", or None.

    A learner class names its kernel in ``compiled_kernel`` (``CentralQ``: "central",
    ``DecentralQ``: "decentral"; read by attribute, so this module imports no learner). A
    subclass that updates or acts otherwise than the class that named the kernel keeps the
    torch loop: the compiled one would train it as that class.
    """
    cls = type(agent)
    owner = next((c for c in cls.__mro__ if vars(c).get("compiled_kernel")), None)
    if owner is None:
        return None
    own = ("update", "_greedy", "set_progress", "_scaled_rewards")
    if all(getattr(cls, m, None) is getattr(owner, m, None) for m in own):
        return str(vars(owner)["compiled_kernel"])
    return None


def compiled_loop_problems(agent: Any, sim: Any) -> list[str]:
    """Why ``agent`` cannot train on ``sim`` through the compiled loop (empty: it can)."""
    from deepnoma import compiled

    problems = []
    if kernel_of(agent) is None:
        problems.append(f"{type(agent).__name__} has no compiled loop")
    if not compiled.available():
        problems.append("numba is not installed")
    if sim.device.type != "cpu":
        problems.append(f"the env is on {sim.device} (the compiled loop runs on the CPU)")
    if sim.seeding != "per_copy":
        problems.append("train.env_seeding=shared (the compiled loop draws per-copy streams)")
    if getattr(agent.policy, "streams", None) != "counter":
        problems.append("the learner explores with torch generators, not counter streams")
    if not sim.users_part.static or sim.extra_words:
        problems.append("the user model is dynamic or the channel fades")
    if sim.general_gains:
        problems.append("the gains are not a falling function of distance alone")
    if sim.replay is not None:
        problems.append("the env replays user draws")
    if sim.n_uavs > _MAX_UAVS:
        problems.append(f"{sim.n_uavs} UAVs (the compiled loop equals torch's up to {_MAX_UAVS})")
    if getattr(agent, "scale_reward", False) and not agent.visits.dense:
        problems.append("eq. (21)'s joint counts are sparse (too many joint states)")
    return problems


def _unsigned(t: torch.Tensor) -> np.ndarray:
    """An int64 tensor's bits as uint64 (a copy)."""
    return t.cpu().numpy().astype(np.int64).view(np.uint64).copy()


class CompiledQLoop:
    """A Q-table learner's sequential loop, compiled (``central_q``, ``decentral_q``...).

    Args:
        env: The training env, one copy per member (per-copy streams).
        agent: The learner (``CentralQ`` or ``DecentralQ``/``IndependentQ``) in sequential
            mode.
        steps: T, slots per batch.
        frames: Env steps each member has taken so far.
    """

    learns = True

    def __init__(self, env: Any, agent: Any, steps: int, frames: int = 0) -> None:
        from deepnoma.compiled.world import world_arrays

        self.env, self.agent, self.steps, self.frames = env, agent, steps, frames
        self.metrics: list[dict[str, float]] = []
        before = [g.get_state() for g in agent.generators()]
        agent.policy(env.reset().clone())  # the collector's probe (undone below), as torch's
        for generator, state in zip(agent.generators(), before, strict=True):
            generator.set_state(state)
        self.world = world_arrays(env.sim)
        cfg = agent.cfg
        self._schedule = 0 if cfg.alpha_schedule == "constant" else 1
        self._central = kernel_of(agent) == "central"
        n = 1 if self._central else agent.n_uavs
        self._keep = keep_factors(cfg.alpha, n)
        self._gamma = np.array([cfg.gamma], dtype=agent.q.numpy().dtype)
        k = agent.n_members
        rows = agent.q.view(-1, agent.q.shape[-1]).shape[0]
        self._forbidden = agent.rows.forbidden[: rows // k].numpy()
        self._env_keys = _unsigned(env.sim.streams.stream_keys)
        self._explore_keys = np.concatenate([_unsigned(s.key) for s in agent.policy.generators])
        self._no_counts = np.zeros(0, dtype=np.int64)
        self._seen: np.ndarray | None = None
        self._out: tuple[dict[str, np.ndarray], TensorDict] | None = None

    def reset(self) -> None:
        """Start from the env's current state (after a restore: its restored episodes)."""
        self.env.reset()
        self._seen = None

    def __iter__(self) -> CompiledQLoop:
        return self

    def shutdown(self) -> None:
        """Nothing to release (the collector's interface)."""

    def _epsilons(self, t: int) -> np.ndarray:
        """Epsilon of each of the next ``t`` slots (``epsilon_at`` of each slot's env step).

        Constant once the schedule has ended; a linear schedule's values in one array
        expression (the same float64 operations as ``epsilon_at``'s, on frame counts below
        2^53, which convert exactly); an exponential one slot by slot.
        """
        schedule = self.agent.cfg.epsilon
        if self.frames >= schedule.decay_frames:
            return np.full(t, epsilon_at(schedule, self.frames))
        if schedule.kind == "linear":
            frames = np.arange(self.frames, self.frames + t, dtype=np.float64)
            frac = np.minimum(1.0, np.maximum(0.0, frames) / float(schedule.decay_frames))
            return schedule.start + (schedule.end - schedule.start) * frac
        return np.array([epsilon_at(schedule, self.frames + i) for i in range(t)])

    def _outputs(self, k: int, t: int) -> tuple[dict[str, np.ndarray], TensorDict]:
        """The per-slot outputs and the batch that shows them, made once (refilled in place)."""
        if self._out is None:
            out = {
                "reward": np.empty((k, t), dtype=np.float32),
                "sum_rate": np.empty((k, t), dtype=np.float32),
                "collision": np.empty((k, t), dtype=np.bool_),
                "done": np.empty((k, t), dtype=np.bool_),
                "td": np.empty((k, t), dtype=np.float64),
                "scaled": np.empty((k, t), dtype=np.float64),
                "seen": np.empty((k, t), dtype=np.float64),
            }
            done = torch.from_numpy(out["done"]).unsqueeze(-1)
            batch = TensorDict(
                {
                    "next": TensorDict(
                        {
                            "reward": torch.from_numpy(out["reward"]).unsqueeze(-1),
                            "done": done,
                            "terminated": torch.zeros_like(done),
                            "truncated": done,
                            "sum_rate": torch.from_numpy(out["sum_rate"]),
                            "collision": torch.from_numpy(out["collision"]),
                        },
                        batch_size=[k, t],
                    )
                },
                batch_size=[k, t],
            )
            self._out = (out, batch)
        return self._out

    def __next__(self) -> TensorDict:
        from deepnoma.compiled.tabular import (
            Copies,
            Counts,
            Outputs,
            QTables,
            Steps,
            central_loop,
            decentral_loop,
        )

        agent, sim, t = self.agent, self.env.sim, self.steps
        k = agent.n_members
        out, batch = self._outputs(k, t)
        # The env's state moves on in copies, handed back below; the learner's own memory
        # in place.
        cells = sim.index.cpu().numpy().astype(np.int64)
        slots = sim.slot.cpu().numpy().astype(np.int64)
        draws = sim.streams.draws.cpu().numpy().astype(np.int64)
        streams = agent.policy.generators
        explore_draws = np.array([int(s.counter) for s in streams], dtype=np.int64)
        updates = np.array(agent.updates, dtype=np.int64)
        cfg = agent.cfg
        copies = Copies(cells, slots, self._env_keys, draws)
        tables = QTables(
            agent.q.view(-1, agent.q.shape[-1]).numpy(),
            self._forbidden,
            agent.rows.max.numpy(),
            agent.rows.argmax.numpy(),
            agent.entry_updates.numpy(),
            updates,
            self._explore_keys,
            explore_draws,
        )
        steps = Steps(
            self._schedule,
            float(cfg.alpha),
            float(cfg.alpha_power),
            float(cfg.alpha_min),
            self._gamma,
            self._keep,
        )
        outputs = Outputs(
            out["reward"],
            out["sum_rate"],
            out["collision"],
            out["done"],
            out["td"],
            out["scaled"],
            out["seen"],
        )
        epsilon = self._epsilons(t)
        if self._central:
            central_loop(epsilon, self.world, copies, tables, steps, outputs)
            self.metrics = [{"td_error_abs": _mean(out["td"][i])} for i in range(k)]
        else:
            scale = bool(agent.scale_reward)
            if self._seen is None:  # distinct joint states counted: kept by the loop after
                self._seen = (
                    (agent.visits.counts.view(k, -1) > 0).sum(1).numpy().astype(np.int64)
                    if scale
                    else np.zeros(k, dtype=np.int64)
                )
            counts = Counts(
                scale,
                agent.visits.counts.numpy() if scale else self._no_counts,
                agent.marginal.view(-1).numpy(),
                self._seen,
            )
            decentral_loop(epsilon, self.world, copies, tables, steps, counts, outputs)
            self.metrics = [
                {
                    "td_error_abs": _mean(out["td"][i]),
                    "scaled_reward": _mean(out["scaled"][i]),
                    "joint_states_seen": _mean(out["seen"][i]),
                }
                for i in range(k)
            ]
        sim.index = torch.from_numpy(cells)
        sim.slot = torch.from_numpy(slots)
        sim.streams.set_draws(torch.from_numpy(draws))
        agent.updates = updates.tolist()
        for stream, count in zip(streams, explore_draws.tolist(), strict=True):
            stream.counter.fill_(count)
        agent.set_progress(self.frames + t - 1)  # the schedules where the last slot left them
        self.frames += t
        return batch


def _mean(values: np.ndarray) -> float:
    """The torch loop's mean of per-slot metrics: Python's sum of the floats, over T."""
    items = values.tolist()
    return sum(items) / len(items)
