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
