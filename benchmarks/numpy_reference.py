"""A plain single-env numpy loop of a deepnoma scenario: the baseline of the benchmarks.

This is what a researcher would write without deepnoma: one copy, Python-level stepping,
numpy arrays. It re-implements the reward on purpose (the benchmark measures the cost of that
kind of code); ``tests/test_benchmarks.py`` checks that it agrees with ``deepnoma.physics``.
"""

from __future__ import annotations

import numpy as np

from deepnoma.config import ScenarioConfig

MOVES = np.array([[-1, 0], [0, 1], [1, 0], [0, -1], [0, 0]])


class NumpyUavNoma:
    """One copy of the scenario in numpy; positions are 1-based ``[N, 2]``."""

    def __init__(self, scenario: ScenarioConfig, seed: int = 0) -> None:
        self.s = scenario
        self.rng = np.random.default_rng(seed)
        pmap = scenario.probability_map().numpy()
        xs, ys = np.nonzero(pmap > 0)
        self.user_xy = np.stack([xs + 1, ys + 1], -1)
        self.user_p = pmap[xs, ys]
        c = scenario.channel
        self.snr = 10 ** ((c.tx_power_dbm - c.noise_dbm) / 10)
        self.moves = MOVES[: scenario.n_actions]
        self.reset()

    def reset(self) -> np.ndarray:
        g = self.s.grid
        flat = self.rng.choice(g.nx * g.ny, self.s.n_uavs, replace=False)
        self.pos = np.stack([flat // g.ny + 1, flat % g.ny + 1], -1)
        self.t = 0
        return self.pos

    def action_mask(self) -> np.ndarray:
        nxt = self.pos[:, None, :] + self.moves[None]
        g = self.s.grid
        return (
            (nxt[..., 0] >= 1) & (nxt[..., 0] <= g.nx) & (nxt[..., 1] >= 1) & (nxt[..., 1] <= g.ny)
        )

    def reward(self, pos: np.ndarray, present: np.ndarray) -> float:
        c = self.s.channel
        d2 = ((pos[:, None, :] - self.user_xy[None]) ** 2).sum(-1) * c.cell_size_m**2
        h = (d2 + c.altitude_m**2) ** (-c.path_loss_exponent / 2)
        serving = h.argmax(0)
        total = np.zeros(len(pos))
        np.add.at(total, serving[present], h[serving[present], np.nonzero(present)[0]])
        flat = pos[:, 0] * 100_000 + pos[:, 1]
        if len(np.unique(flat)) < len(flat):
            return c.collision_penalty
        return float(np.log2(1 + self.snr * total).sum())

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool]:
        ok = self.action_mask()[np.arange(len(action)), action]
        self.pos = self.pos + self.moves[action] * ok[:, None]
        present = self.rng.random(len(self.user_p)) < self.user_p
        self.t += 1
        return self.pos, self.reward(self.pos, present), self.t >= self.s.episode_length


def masked_random_steps(env: NumpyUavNoma, steps: int, seed: int = 0) -> float:
    """Run ``steps`` masked-random steps (auto-reset); returns the mean reward."""
    rng = np.random.default_rng(seed)
    total = 0.0
    for _ in range(steps):
        mask = env.action_mask()
        action = (rng.random(mask.shape) + mask).argmax(-1)
        _, r, done = env.step(action)
        total += r
        if done:
            env.reset()
    return total / steps


class NumpyBatchedQ:
    """Centralized joint Q-learning over B copies in lock-step, in plain numpy.

    The learner a researcher would write straight from the equations, without torch or TorchRL:
    B episodes stepped together as arrays, epsilon-greedy over the allowed joint moves, and one
    vectorized update per slot, ``Q[s, a] += alpha * (r + gamma * max_a' Q[s', a'] - Q[s, a])``
    over the B transitions, where repeated pairs in a slot overwrite each other (simpler than
    deepnoma's sequential-equivalent update). The reward is ``NumpyUavNoma``'s, vectorized over
    the copies. The baseline of ``benchmarks/numpy_learner.py``.
    """

    def __init__(
        self,
        scenario: ScenarioConfig,
        batch_size: int,
        alpha: float = 0.3,
        gamma: float = 0.9,
        init_q: float = 485.0,
        epsilon: float = 0.1,
        seed: int = 0,
    ) -> None:
        self.ref = NumpyUavNoma(scenario, seed)
        self.s, self.b = scenario, batch_size
        self.rng = np.random.default_rng(seed)
        g, n, a = scenario.grid, scenario.n_uavs, scenario.n_actions
        self.n_cells, self.n_uavs, self.n_actions = g.nx * g.ny, n, a
        self.q = np.full((self.n_cells**n, a**n), init_q)
        self.alpha, self.gamma, self.epsilon = alpha, gamma, epsilon
        self.radix = self.n_cells ** np.arange(n - 1, -1, -1)
        self.digits = a ** np.arange(n - 1, -1, -1)
        self.reset()

    def reset(self) -> None:
        g = self.s.grid
        keys = self.rng.random((self.b, self.n_cells))
        flat = np.argsort(keys, axis=1)[:, : self.n_uavs]  # distinct cells per copy
        self.pos = np.stack([flat // g.ny + 1, flat % g.ny + 1], -1)  # [B, N, 2]
        self.t = 0

    def cells(self) -> np.ndarray:
        """``[B, N]`` 0-based flat cells of the UAVs."""
        return (self.pos[..., 0] - 1) * self.s.grid.ny + self.pos[..., 1] - 1

    def state(self) -> np.ndarray:
        return (self.cells() * self.radix).sum(-1)

    def mask(self) -> np.ndarray:
        """``[B, A^N]`` allowed joint moves."""
        g = self.s.grid
        nxt = self.pos[:, :, None, :] + self.ref.moves[None, None]
        ok = (nxt[..., 0] >= 1) & (nxt[..., 0] <= g.nx) & (nxt[..., 1] >= 1) & (nxt[..., 1] <= g.ny)
        out = ok[:, 0]
        for i in range(1, self.n_uavs):
            out = (out[:, :, None] & ok[:, i, None, :]).reshape(self.b, -1)
        return out

    def rewards(self, present: np.ndarray) -> np.ndarray:
        """``[B]`` eq. (7) for users ``[B, C]``: ``NumpyUavNoma.reward`` over the copies."""
        c = self.s.channel
        diff = self.pos[:, :, None, :] - self.ref.user_xy[None, None]
        d2 = (diff**2).sum(-1) * c.cell_size_m**2  # [B, N, C]
        h = (d2 + c.altitude_m**2) ** (-c.path_loss_exponent / 2)
        serving = h.argmax(1)  # [B, C]
        served = np.take_along_axis(h, serving[:, None], 1)[:, 0] * present
        total = np.zeros((self.b, self.n_uavs))
        for i in range(self.n_uavs):
            total[:, i] = (served * (serving == i)).sum(-1)
        rate = np.log2(1 + self.ref.snr * total).sum(-1)
        cell = np.sort(self.cells(), axis=1)
        shared = (cell[:, 1:] == cell[:, :-1]).any(-1)
        return np.where(shared, c.collision_penalty, rate)

    def train(self, frames: int) -> float:
        """Train for ``frames`` env steps (B per slot); returns the mean reward seen."""
        total, steps = 0.0, max(1, frames // self.b)
        for _ in range(steps):
            s, allowed = self.state(), self.mask()
            greedy = np.where(allowed, self.q[s], -np.inf).argmax(-1)
            rand = (self.rng.random(allowed.shape) + allowed).argmax(-1)
            a = np.where(self.rng.random(self.b) < self.epsilon, rand, greedy)
            moves = (a[:, None] // self.digits) % self.n_actions  # [B, N], all allowed
            self.pos = self.pos + self.ref.moves[moves]
            present = self.rng.random((self.b, len(self.ref.user_p))) < self.ref.user_p
            r = self.rewards(present)
            self.t += 1
            s2, allowed2 = self.state(), self.mask()
            target = r + self.gamma * np.where(allowed2, self.q[s2], -np.inf).max(-1)
            self.q[s, a] += self.alpha * (target - self.q[s, a])
            total += r.mean()
            if self.t >= self.s.episode_length:
                self.reset()
        return total / steps


class NumpySequentialQ:
    """The paper's centralized Q-learning on one env copy, as a plain numpy/Python loop.

    What a reader of the paper would write first: Python ints for the state, tables made once
    (next cells, allowed moves, the allowed joint actions of every joint state, and each
    placement's serving UAV and gain of every user cell), and per slot one presence draw per
    candidate cell, a masked sum per UAV, N logarithms and one scalar update
    ``Q[s, a] += alpha * (r + gamma * max_a' Q[s', a'] - Q[s, a])``. The baseline of
    ``benchmarks/one_copy.py``.
    """

    def __init__(
        self,
        scenario: ScenarioConfig,
        alpha: float = 0.3,
        gamma: float = 0.9,
        init_q: float = 485.0,
        epsilon: float = 0.1,
        seed: int = 0,
    ) -> None:
        ref = NumpyUavNoma(scenario, seed)
        self.rng = np.random.default_rng(seed)
        g, n, a = scenario.grid, scenario.n_uavs, scenario.n_actions
        self.g, self.n, self.a = g.nx * g.ny, n, a
        self.length = scenario.episode_length
        self.alpha, self.gamma, self.epsilon = alpha, gamma, epsilon
        cells = np.stack(np.meshgrid(np.arange(g.nx), np.arange(g.ny), indexing="ij"), -1)
        cells = cells.reshape(-1, 2)  # flat (x - 1) * ny + (y - 1)
        nxt = cells[:, None, :] + MOVES[:a][None]
        ok = (nxt[..., 0] >= 0) & (nxt[..., 0] < g.nx) & (nxt[..., 1] >= 0) & (nxt[..., 1] < g.ny)
        self.next_cell = np.where(ok, nxt[..., 0] * g.ny + nxt[..., 1], np.arange(self.g)[:, None])
        self.ok = ok
        joint = np.array(np.meshgrid(*[np.arange(a)] * n, indexing="ij")).reshape(n, -1).T
        states = np.array(np.meshgrid(*[np.arange(self.g)] * n, indexing="ij")).reshape(n, -1).T
        self.joint_moves = joint  # [A^N, N]
        self.allowed = np.all(ok[states[:, :, None], joint.T[None]], axis=1)  # [G^N, A^N]
        c = scenario.channel
        user = ref.user_xy - 1  # [C, 2] 0-based
        d2 = ((cells[:, None, :] - user[None]) ** 2).sum(-1) * c.cell_size_m**2
        h = (d2 + c.altitude_m**2) ** (-c.path_loss_exponent / 2)  # [G, C]
        hs = h[states]  # [G^N, N, C]
        self.serving = hs.argmax(1)  # [G^N, C]
        self.gain = np.take_along_axis(hs, self.serving[:, None, :], 1)[:, 0]
        self.p = ref.user_p
        self.snr = ref.snr
        self.penalty = c.collision_penalty
        self.q = np.full((self.g**n, a**n), init_q)
        self.radix = self.g ** np.arange(n - 1, -1, -1)
        self.reset()

    def reset(self) -> None:
        self.cells = [int(x) for x in self.rng.choice(self.g, self.n, replace=False)]
        self.t = 0

    def train(self, steps: int) -> float:
        """Run ``steps`` slots with an update after each; returns the mean reward."""
        total = 0.0
        q, allowed, rng = self.q, self.allowed, self.rng
        for _ in range(steps):
            s = sum(c * int(r) for c, r in zip(self.cells, self.radix, strict=True))
            if rng.random() < self.epsilon:
                options = np.flatnonzero(allowed[s])
                j = int(options[rng.integers(len(options))])
            else:
                row = np.where(allowed[s], q[s], -np.inf)
                j = int(row.argmax())
            moves = self.joint_moves[j]
            self.cells = [int(self.next_cell[c, m]) for c, m in zip(self.cells, moves, strict=True)]
            s2 = sum(c * int(r) for c, r in zip(self.cells, self.radix, strict=True))
            if len(set(self.cells)) < self.n:
                r = self.penalty
            else:
                present = rng.random(len(self.p)) < self.p
                served = np.bincount(
                    self.serving[s2][present], self.gain[s2][present], minlength=self.n
                )
                r = float(np.log2(1.0 + self.snr * served).sum())
            best = np.where(allowed[s2], q[s2], -np.inf).max()
            q[s, j] += self.alpha * (r + self.gamma * best - q[s, j])
            total += r
            self.t += 1
            if self.t >= self.length:
                self.reset()
        return total / steps
