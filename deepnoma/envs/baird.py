"""Baird's counterexample (Sutton & Barto, Example 11.1): off-policy divergence, as an env.

Seven states, two actions. The *dashed* action moves to one of the six upper states with equal
probability; the *solid* action moves to the seventh (lower) state. Every reward is 0 and
``gamma = 0.99``, so ``v_pi = 0`` for any policy. The behaviour policy takes dashed with
probability 6/7 and solid with 1/7, so its next-state distribution is uniform whatever the
state, and so is its stationary distribution ``mu``; the target policy always takes solid.

The value function is linear in eight weights: upper state ``i`` (0-based ``0 .. 5``) has
``v_hat = 2 w_i + w_7``, the lower state ``v_hat = w_6 + 2 w_7`` (the book's ``2w_1 + w_8``
... ``w_7 + 2w_8``). The states' feature vectors are linearly independent (there are more
weights than states), so ``v_pi = 0`` is exactly representable, yet semi-gradient off-policy
TD(0) and semi-gradient DP diverge from ``w = (1, 1, 1, 1, 1, 1, 10, 1)`` (the book's Figure 11.2),
while the gradient-TD methods (TDC, GTD2) drive the projected Bellman error towards zero
(Figure 11.5).

``BairdCounterexample`` is a batched env of ``B`` independent copies with its own
``torch.Generator`` (Gymnasium-style ``reset`` / ``step``); ``behaviour_actions`` draws the
behaviour policy's actions from a generator of the caller's; ``baird_mdp`` gives the exact
matrices for ``deepnoma.approx.objectives``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

__all__ = [
    "BEHAVIOUR_DASHED",
    "DASHED",
    "GAMMA",
    "INITIAL_WEIGHTS",
    "LOWER",
    "N_FEATURES",
    "N_STATES",
    "SOLID",
    "BairdCounterexample",
    "BairdMatrices",
    "baird_features",
    "baird_mdp",
    "behaviour_actions",
    "behaviour_probability",
    "importance_ratio",
    "target_probability",
]

DASHED, SOLID = 0, 1
"""The two actions."""
N_STATES = 7
N_FEATURES = 8
LOWER = 6
"""The lower state (the book's state 7), where solid always leads."""
GAMMA = 0.99
BEHAVIOUR_DASHED = 6.0 / 7.0
"""The behaviour policy's probability of dashed (in every state)."""
INITIAL_WEIGHTS = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 10.0, 1.0)
"""The book's starting weights for Figures 11.2 and 11.5."""


def baird_features() -> torch.Tensor:
    """The feature matrix ``X [7, 8]`` float64.

    Upper state ``i`` has ``2 e_i + e_7``, the lower state ``e_6 + 2 e_7`` (0-based features).
    """
    x = torch.zeros(N_STATES, N_FEATURES, dtype=torch.float64)
    for i in range(LOWER):
        x[i, i], x[i, 7] = 2.0, 1.0
    x[LOWER, 6], x[LOWER, 7] = 1.0, 2.0
    return x


def target_probability(action: torch.Tensor) -> torch.Tensor:
    """``pi(a | s)`` of the target policy (always solid), float64, shaped as ``action``."""
    return (torch.as_tensor(action) == SOLID).to(torch.float64)


def behaviour_probability(action: torch.Tensor) -> torch.Tensor:
    """``b(a | s)``: 6/7 for dashed, 1/7 for solid, float64, shaped as ``action``."""
    a = torch.as_tensor(action)
    dashed = torch.tensor(BEHAVIOUR_DASHED, dtype=torch.float64)
    solid = torch.tensor(1.0 / 7.0, dtype=torch.float64)  # so that rho = 1 / (1/7) is 7 exactly
    return torch.where(a == DASHED, dashed, solid)


def importance_ratio(action: torch.Tensor) -> torch.Tensor:
    """``rho = pi(a | s) / b(a | s)``: 7 for solid, 0 for dashed (eq. 11.1)."""
    return target_probability(action) / behaviour_probability(action)


def behaviour_actions(shape: tuple[int, ...], generator: torch.Generator) -> torch.Tensor:
    """Behaviour-policy actions ``[*shape]`` int64: dashed with probability 6/7."""
    u = torch.rand(shape, generator=generator, dtype=torch.float64)
    return torch.where(u < BEHAVIOUR_DASHED, DASHED, SOLID).to(torch.long)


@dataclass(frozen=True)
class BairdMatrices:
    """The exact model of Baird's counterexample.

    Attributes:
        features: ``[7, 8]`` ``X``.
        target_transition: ``[7, 7]`` ``P_pi`` of the target policy (every row to the lower
            state).
        behaviour_transition: ``[7, 7]`` ``P_b`` (every row uniform).
        reward: ``[7]`` expected reward of a step (zeros), for either policy.
        mu: ``[7]`` the behaviour policy's stationary distribution (uniform).
        gamma: 0.99.
        initial_weights: ``[8]`` the book's start ``(1, 1, 1, 1, 1, 1, 10, 1)``.
    """

    features: torch.Tensor
    target_transition: torch.Tensor
    behaviour_transition: torch.Tensor
    reward: torch.Tensor
    mu: torch.Tensor
    gamma: float
    initial_weights: torch.Tensor


def baird_mdp() -> BairdMatrices:
    """The matrices of Baird's counterexample for ``deepnoma.approx.objectives``."""
    target = torch.zeros(N_STATES, N_STATES, dtype=torch.float64)
    target[:, LOWER] = 1.0
    behaviour = torch.full((N_STATES, N_STATES), 1.0 / N_STATES, dtype=torch.float64)
    return BairdMatrices(
        features=baird_features(),
        target_transition=target,
        behaviour_transition=behaviour,
        reward=torch.zeros(N_STATES, dtype=torch.float64),
        mu=torch.full((N_STATES,), 1.0 / N_STATES, dtype=torch.float64),
        gamma=GAMMA,
        initial_weights=torch.tensor(INITIAL_WEIGHTS, dtype=torch.float64),
    )


class BairdCounterexample:
    """``B`` independent copies of Baird's counterexample, a continuing task.

    ``reset`` draws each copy's state uniformly (the behaviour policy's stationary
    distribution, so the data follow ``mu`` from the first step); ``step`` moves by the actions
    and draws the dashed destinations from the env's own generator (one draw per copy and step,
    whatever the actions, so the stream does not depend on them).

    Args:
        batch_size: Copies B.
        seed: Seed of the env's generator.
    """

    n_states = N_STATES
    n_actions = 2
    gamma = GAMMA

    def __init__(self, batch_size: int = 1, seed: int = 0) -> None:
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.batch_size = batch_size
        self.generator = torch.Generator().manual_seed(int(seed))
        self.state = torch.zeros(batch_size, dtype=torch.long)

    def reset(self, seed: int | None = None) -> tuple[torch.Tensor, dict[str, Any]]:
        """Start every copy in a uniformly drawn state (reseeding first if ``seed`` is given).

        Returns:
            ``(state [B] int64, info {})``.
        """
        if seed is not None:
            self.generator.manual_seed(int(seed))
        self.state = torch.randint(N_STATES, (self.batch_size,), generator=self.generator)
        return self.state.clone(), {}

    def step(
        self, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, dict[str, Any]]:
        """Take ``[B]`` actions (``DASHED`` or ``SOLID``).

        Returns:
            ``(next_state [B], reward [B] float64 (zeros), terminated [B], truncated [B],
            info {})``; the task never ends.

        Raises:
            ValueError: If the actions are not ``[B]`` integers in ``{0, 1}``.
        """
        a = torch.as_tensor(action)
        if a.shape != (self.batch_size,) or a.dtype.is_floating_point or a.dtype == torch.bool:
            raise ValueError(f"action must be [{self.batch_size}] integers, got {a!r}")
        if bool(((a != DASHED) & (a != SOLID)).any()):
            raise ValueError("actions must be 0 (dashed) or 1 (solid)")
        upper = torch.randint(LOWER, (self.batch_size,), generator=self.generator)
        self.state = torch.where(a.long() == DASHED, upper, LOWER)
        zeros = torch.zeros(self.batch_size, dtype=torch.bool)
        reward = torch.zeros(self.batch_size, dtype=torch.float64)
        return self.state.clone(), reward, zeros, zeros.clone(), {}
