"""The paper's test: every method starts at the test cells and runs greedily on common draws.

Policies here depend on UAV positions only, so a method's trajectory is the same in every
realization; the rewards differ by the users drawn, which are the same for every method
(common random numbers, ``draw_user_sequence`` with ``eval.seed``, for every user model: users
never react to the UAVs). A policy that reads the demand map may move differently in each
realization; ``TestResult.cells`` then shows realization 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from tensordict.nn import TensorDictModuleBase

from deepnoma.agents.finished_run import policy_joint_actions
from deepnoma.config.schema import EvalConfig, ScenarioConfig
from deepnoma.envs import UavNomaEnv, draw_user_sequence

__all__ = ["TestResult", "common_draws", "policy_joint_actions", "run_test", "static_result"]


@dataclass(frozen=True)
class TestResult:
    """Per-slot outcome of one method on the test scenario over R user-draw realizations.

    Attributes:
        reward: ``[R, T]`` eq. (7) reward of each slot (the sum-rate, or -50 on a collision).
        cells: ``[T + 1, N, 2]`` 1-based cells, slot 0 being the start.
        collisions: ``[T]`` True where the UAVs share a cell.
        steady_slots: How many final slots make the steady state.
    """

    reward: np.ndarray
    cells: np.ndarray
    collisions: np.ndarray
    steady_slots: int

    @property
    def expected(self) -> np.ndarray:
        """``[T]`` expected reward per slot (mean over realizations)."""
        return self.reward.mean(0)

    @property
    def std_error(self) -> np.ndarray:
        """``[T]`` standard error of ``expected``."""
        r = self.reward.shape[0]
        return self.reward.std(0, ddof=1) / np.sqrt(r) if r > 1 else np.zeros(self.reward.shape[1])

    @property
    def steady_state(self) -> float:
        """Mean expected reward over the last ``steady_slots`` slots."""
        return float(self.expected[-self.steady_slots :].mean())

    @property
    def steady_state_std_error(self) -> float:
        """Standard error of ``steady_state`` over realizations."""
        per_draw = self.reward[:, -self.steady_slots :].mean(1)
        n = per_draw.shape[0]
        return float(per_draw.std(ddof=1) / np.sqrt(n)) if n > 1 else 0.0


def common_draws(scenario: ScenarioConfig, cfg: EvalConfig) -> torch.Tensor:
    """``[T, R, C]`` bool user draws shared by every method of an evaluation."""
    return draw_user_sequence(scenario, cfg.slots, batch_size=cfg.draws, seed=cfg.seed)


def run_test(
    policy: TensorDictModuleBase,
    scenario: ScenarioConfig,
    cfg: EvalConfig,
    draws: torch.Tensor | None = None,
    start_cells: list[list[int]] | None = None,
) -> TestResult:
    """Run ``policy`` greedily from the test start for ``cfg.slots`` slots on common draws.

    Args:
        policy: Writes ``("agents", "action")`` from the env's observation keys.
        scenario: The scenario (its ``test_start`` is the start unless ``start_cells`` is set).
        cfg: Test length, number of realizations and draw seed.
        draws: ``[T, R, C]`` draws from ``common_draws`` (made from ``cfg`` when None).
        start_cells: Start cells overriding ``scenario.test_start``.

    Returns:
        The ``TestResult``.

    Raises:
        ValueError: Without start cells; or, for a ``probability`` demand map of a dynamic
            user model, if ``draws`` are not ``common_draws(scenario, cfg)`` (the map must
            show the probabilities the replayed users were drawn with).
    """
    draws = common_draws(scenario, cfg) if draws is None else draws
    probability = None
    if scenario.observation.demand == "probability" and not scenario.users.is_static:
        same, probability = draw_user_sequence(
            scenario, cfg.slots, batch_size=cfg.draws, seed=cfg.seed, with_probability=True
        )
        if not torch.equal(same, draws.to(same.device)):
            raise ValueError(
                "the probability demand map of a dynamic user model needs the test's own "
                "draws: pass draws=common_draws(scenario, cfg) or None"
            )
    start = start_cells if start_cells is not None else scenario.test_start
    if start is None:
        raise ValueError("the test needs start cells: set scenario.test_start")
    test_scenario = scenario.model_copy(update={"episode_length": cfg.slots})
    env = UavNomaEnv(test_scenario, batch_size=draws.shape[1], start_cells=start)
    env.replay_users(draws, probability)
    with torch.no_grad():
        td = env.rollout(cfg.slots, policy, break_when_any_done=False)
    cells = torch.cat(
        [td["agents", "info", "position"][:1, :1], td["next", "agents", "info", "position"][:1]], 1
    )
    return TestResult(
        reward=td["next", "reward"][..., 0].double().numpy(),
        cells=cells[0].numpy(),
        collisions=td["next", "collision"][0].numpy(),
        steady_slots=cfg.steady_slots,
    )


def static_result(
    reward: torch.Tensor, cells: np.ndarray, slots: int, steady_slots: int
) -> TestResult:
    """A ``TestResult`` for a method that sits at fixed ``cells`` ``[N, 2]`` from slot 0.

    Args:
        reward: ``[T, R]`` per-slot rewards on the common draws.
        cells: ``[N, 2]`` 1-based cells.
        slots: T.
        steady_slots: Slots of the steady state.
    """
    cells = np.asarray(cells)
    collided = len({tuple(c) for c in cells.tolist()}) < len(cells)
    return TestResult(
        reward=reward.double().numpy().T,
        cells=np.broadcast_to(cells, (slots + 1, *cells.shape)).copy(),
        collisions=np.full(slots, collided),
        steady_slots=steady_slots,
    )
